"""The perception hot loops as compiled kernels (numba): the elevation map's per-frame passes
over a frame's points and the cells they hit, the foot anchor's look-up under a sole, and the
sampler's per-tick raster look-up.

Each replaces a run of numpy calls on the same arrays (a map update made ~100, most of them
on 20k-element arrays, several with a 3-wide inner loop that numpy runs row by row) with one
pass. The arithmetic is the numpy formulation's, in the same dtypes and order: per-cell sums
are accumulated in point order from 0.0, as np.bincount does; minima and maxima follow
np.minimum / np.maximum / np.fmin / np.fmax on NaN; there is no fast-math and no fused
multiply-add, so results are bit-identical (tests/perception/test_map_kernels.py keeps the
numpy formulation and pins every kernel to it). Matrix products stay in numpy: OpenBLAS
fuses their multiply-adds, a compiled loop would round differently.

Divisions whose divisor can be zero (under a degenerate config) use np.true_divide: numba's `/`
raises ZeroDivisionError there, numpy gives inf / nan. Signatures are explicit, so all compiles
at import (or loads from numba's cache); inputs are read-only types (writable and read-only
arrays both match), outputs writable; cell indices are flat (row-major, i * n + j)."""
from __future__ import annotations

import numba
import numpy as np

from pimd.tick_kernels import _compile

_T = numba.types
_R8, _RI, _RB = (_T.Array(t, 1, "A", readonly=True) for t in (_T.float64, _T.int64, _T.boolean))
_R8x2 = _T.Array(_T.float64, 2, "A", readonly=True)
_F8, _F8x2 = _T.float64[::1], _T.float64[:, ::1]
_I, _F = _T.intp, _T.float64


@numba.njit(inline="always")
def _minimum(a, b):
    """np.minimum: NaN in either gives NaN; on a tie the first."""
    return a if (a <= b or a != a) else b


@numba.njit(inline="always")
def _maximum(a, b):
    return a if (a >= b or a != a) else b


@numba.njit(inline="always")
def _fmin(a, b):
    """np.fmin: NaN only where both are NaN."""
    return a if (a <= b or b != b) else b


@numba.njit(inline="always")
def _fmax(a, b):
    return a if (a >= b or b != b) else b


# --- elevation map: points -------------------------------------------------------------
@_compile(_T.Tuple((_F8x2, _T.int64[::1], _I, _I))(_R8x2, _R8, _F, _F, _F, _I, _F, _F, _F, _F, _F))
def select_points(pts, sensor, ox, oy, res, n, min_range, min_xy2, max_dz, noise_const, noise_per):
    """The points the map fuses: finite range (NaN or inf in no coordinate), range >= min_range,
    squared horizontal distance >= min_xy2, z - sensor z <= max_dz, inside the n x n cells from
    (ox, oy). Returns (rows x, y, z, u, v, point variance, sized for all points and filled up to
    the kept count; flat cells; kept count; non-finite count). u, v: the point in its cell (cell
    units), variance (noise_const + noise_per * range)^2."""
    m = pts.shape[0]
    out = np.empty((6, m))
    cell = np.empty(m, dtype=np.int64)
    sx, sy, sz = sensor[0], sensor[1], sensor[2]
    k = bad = 0
    for p in range(m):
        x, y, z = pts[p, 0], pts[p, 1], pts[p, 2]
        rx, ry, rz = x - sx, y - sy, z - sz
        rng = np.sqrt((rx * rx + rz * rz) + ry * ry)  # np.einsum("ij,ij->i")'s order: its two-wide lanes
        if not np.isfinite(rng):
            bad += 1
            continue
        fx = (x - ox) / res  # res > 0: the map's cell count is length / res
        fy = (y - oy) / res
        ix, iy = np.floor(fx), np.floor(fy)
        if not (rng >= min_range and rx * rx + ry * ry >= min_xy2 and rz <= max_dz
                and ix >= 0 and ix < n and iy >= 0 and iy < n):
            continue
        out[0, k], out[1, k], out[2, k] = x, y, z
        out[3, k], out[4, k] = fx - ix, fy - iy
        s = noise_const + noise_per * rng
        out[5, k] = s * s
        cell[k] = int(ix) * n + int(iy)
        k += 1
    return out, cell, k, bad


@_compile(_T.Tuple((_T.boolean[::1], _I))(_R8, _RI, _I, _F, _F))
def face_points(z, cell, cells, spread, band):
    """Points on vertical faces: in a cell whose points span more than `spread`, those farther
    than `band` from its lowest and its highest. Returns (mask, count)."""
    lo = np.full(cells, np.inf)
    hi = np.full(cells, -np.inf)
    for p in range(z.shape[0]):
        c = cell[p]
        lo[c] = _minimum(lo[c], z[p])
        hi[c] = _maximum(hi[c], z[p])
    face = np.empty(z.shape[0], dtype=np.bool_)
    count = 0
    for p in range(z.shape[0]):
        c = cell[p]
        face[p] = hi[c] - lo[c] > spread and z[p] > lo[c] + band and z[p] < hi[c] - band
        count += face[p]
    return face, count


@numba.njit(inline="always")
def _rows3(a, i, j, n):
    r = a[i * n + j]
    if i > 0:
        r += a[(i - 1) * n + j]
    if i < n - 1:
        r += a[(i + 1) * n + j]
    return r


@numba.njit(inline="always")
def _sum3x3_at(a, i, j, n):
    """The 3 x 3 sum around (i, j) of the flat n x n layer a, zero beyond the map, in the order
    of elevation_map._sum3x3 (rows first: centre, above, below; then columns likewise)."""
    s = _rows3(a, i, j, n)
    if j > 0:
        s += _rows3(a, i, j - 1, n)
    if j < n - 1:
        s += _rows3(a, i, j + 1, n)
    return s


@_compile(_F8x2(_RI, _R8, _R8, _RB, _I, _R8, _R8, _R8, _I, _F))
def face_residuals(cell, x, y, face, step, face_n, face_x, face_y, n, min_n):
    """Every `step`-th face point (in point order) against the faces remembered around its cell
    (3 x 3 sums of the decayed count and xy sums): (x - sum_x / count, y - sum_y / count) per
    point whose 3 x 3 count is at least min_n, as rows."""
    out = np.empty(((face.shape[0] + step - 1) // step, 2))
    k = q = 0
    for p in range(face.shape[0]):
        if not face[p]:
            continue
        q += 1
        if (q - 1) % step:
            continue
        c = cell[p]
        i, j = c // n, c % n
        cnt = _sum3x3_at(face_n, i, j, n)
        if cnt >= min_n:
            out[k, 0] = x[p] - np.true_divide(_sum3x3_at(face_x, i, j, n), cnt)
            out[k, 1] = y[p] - np.true_divide(_sum3x3_at(face_y, i, j, n), cnt)
            k += 1
    return out[:k]


@_compile(_T.void(_RI, _R8, _R8, _RB, _I, _F, _F8, _F8, _F8))
def fade_faces(cell, x, y, face, face_count, decay, face_n, face_x, face_y):
    """The face memory of every cell holding a point fades by `decay` (once per cell), then this
    frame's face points add to it: count, x and y sums per cell (summed from 0.0 in point order,
    then added to the faded value; with no face point nothing is added)."""
    cells = face_n.shape[0]
    seen = np.zeros(cells, dtype=np.bool_)
    for p in range(cell.shape[0]):
        seen[cell[p]] = True
    for c in range(cells):
        if seen[c]:
            face_n[c] *= decay
            face_x[c] *= decay
            face_y[c] *= decay
    if face_count == 0:
        return
    cnt, sx, sy = np.zeros(cells), np.zeros(cells), np.zeros(cells)
    for p in range(cell.shape[0]):
        if face[p]:
            c = cell[p]
            cnt[c] += 1.0
            sx[c] += x[p]
            sy[c] += y[p]
    for c in range(cells):  # every cell, as numpy adds the whole count layer (a -0.0 becomes +0.0)
        face_n[c] += cnt[c]
        face_x[c] += sx[c]
        face_y[c] += sy[c]


@_compile(_T.Tuple((_T.int64[::1], _F8, _F8, _T.boolean[::1]))(_RI, _R8, _R8, _RB, _I))
def cell_measurements(cell, z, vp, face, cells):
    """This frame's measurement per cell from its points off faces, weights w = 1 / vp: the
    weighted mean zm, and its variance 1 / sum(w) plus the points' weighted spread
    max(sum(w z z) / sum(w) - zm^2, 0). Returns (the cells with points, ascending; zm; that
    variance; the mask of cells with points)."""
    ws, wz, wzz = np.zeros(cells), np.zeros(cells), np.zeros(cells)
    for p in range(cell.shape[0]):
        if face[p]:
            continue
        c = cell[p]
        w = np.true_divide(1.0, vp[p])
        ws[c] += w
        t = w * z[p]
        wz[c] += t
        wzz[c] += t * z[p]
    has = np.empty(cells, dtype=np.bool_)
    m = 0
    for c in range(cells):
        has[c] = ws[c] > 0
        m += has[c]
    idx = np.empty(m, dtype=np.int64)
    zm, vm = np.empty(m), np.empty(m)
    k = 0
    for c in range(cells):
        if has[c]:
            mean = wz[c] / ws[c]  # ws > 0
            spread = wzz[c] / ws[c] - mean * mean
            idx[k], zm[k], vm[k] = c, mean, 1.0 / ws[c] + _maximum(spread, 0.0)
            k += 1
    return idx, zm, vm, has


# --- elevation map: cells ----------------------------------------------------------------
@_compile(_T.Tuple((_T.int64[::1], _T.boolean[::1], _I))(_RI, _R8, _R8, _R8, _R8, _F8, _F8, _F8, _F, _F, _F,
                                                           _F, _F))
def fuse_cells(idx, zm, vm, h, vc, elev, var, stamp, t, max_var, gate2, outlier_var, min_var):
    """The 1-D Kalman step per measured cell (idx, with measurement zm, vm, map height h and
    variance vc): cells past max_var restart from the measurement (fresh); others whose
    innovation (zm - h)^2 exceeds gate2 (vc + vm) are outliers and gain outlier_var; the rest
    fuse. Fused cells get elevation h + gain (zm - h), variance at least min_var and time t.
    Returns (fused cells, ascending; which of them were fresh; outlier count)."""
    m = idx.shape[0]
    fused = np.empty(m, dtype=np.int64)
    fresh = np.empty(m, dtype=np.bool_)
    k = outliers = 0
    for q in range(m):
        c, d, v = idx[q], zm[q] - h[q], vc[q]
        new = v > max_var
        if not new and d * d > gate2 * (v + vm[q]):
            var[c] += outlier_var
            outliers += 1
            continue
        if new:
            elev[c] = h[q] + 1.0 * d  # gain 1 as numpy computes it: h + (zm - h), which may differ from zm
            s = vm[q]
        else:
            elev[c] = h[q] + np.true_divide(v, v + vm[q]) * d
            s = np.true_divide(v * vm[q], v + vm[q])
        var[c] = _maximum(s, min_var)
        stamp[c] = t
        fused[k], fresh[k] = c, new
        k += 1
    return fused[:k], fresh[:k], outliers


@numba.njit(inline="always")
def _pull_back(e0, e1, d, pull):
    """One axis of the extent (e0, e1) with its side away from the sensor (d: cell centre minus
    sensor) pulled back by `pull`: the far side is e1 where d > 0, else e0."""
    if d > 0:
        e1 = _maximum(e1 - pull, 0.0)
        return _minimum(e0, e1), e1
    e0 = _minimum(e0 + pull, 1.0)
    return e0, _maximum(e1, e0)


@numba.njit(inline="always")
def _merged(old, new, restart, low):
    """A bound's next value: `new` on a restart or where there was none (NaN), else the wider
    of both (np.fmin for a lower bound, np.fmax for an upper one)."""
    if restart or old != old:
        return new
    return _fmin(old, new) if low else _fmax(old, new)


@_compile(_T.void(_RI, _R8, _R8, _RB, _RI, _RB, _RB, _R8, _R8, _F8x2, _F, _F, _F, _I, _I, _I, _F, _F, _F, _F,
                  _F))
def extend_bounds(cell, u, v, face, fused, fresh, has_points, elev, var, bounds, s0, s1, sz, si, sj, n, max_var,
                  res2, std, noise_const, noise_per):
    """The fused cells' point extent (bounds rows u0, u1, v0, v1 over flat cells) grows by this
    frame's points off faces; fresh cells and cells without one yet take it anew. With std > 0, a
    side facing away from the sensor (s0, s1 in cell units; its cell si, sj) whose next cell
    there holds nothing (no points now, not valid) is pulled back toward the sensor by std
    point stds, the horizontal part of the ray to the cell centre (range from its elevation
    to the sensor's height sz; res2: the squared cell size)."""
    cells = n * n
    lo_u, hi_u = np.full(cells, np.inf), np.full(cells, -np.inf)
    lo_v, hi_v = np.full(cells, np.inf), np.full(cells, -np.inf)
    for p in range(cell.shape[0]):
        if face[p]:
            continue
        c = cell[p]
        lo_u[c], hi_u[c] = _minimum(lo_u[c], u[p]), _maximum(hi_u[c], u[p])
        lo_v[c], hi_v[c] = _minimum(lo_v[c], v[p]), _maximum(hi_v[c], v[p])
    for q in range(fused.shape[0]):
        c = fused[q]
        u0, u1, v0, v1 = lo_u[c], hi_u[c], lo_v[c], hi_v[c]
        if std > 0.0:
            i = c // n
            j = c - i * n
            # open: the next cell away from the sensor along x (y) got no points and is not
            # valid; the sensor's own row (column) looks on, the map's edge rows are open
            if si <= i < n - 1:
                ox = not (has_points[c + n] or var[c + n] <= max_var)
            elif 1 <= i < si:
                ox = not (has_points[c - n] or var[c - n] <= max_var)
            else:
                ox = True
            if sj <= j < n - 1:
                oy = not (has_points[c + 1] or var[c + 1] <= max_var)
            elif 1 <= j < sj:
                oy = not (has_points[c - 1] or var[c - 1] <= max_var)
            else:
                oy = True
            if ox or oy:
                d0, d1 = i + 0.5 - s0, j + 0.5 - s1
                dz = elev[c] - sz
                rng = np.sqrt((d0 * d0 + d1 * d1) * res2 + dz * dz)
                back = np.true_divide(std * (noise_const + noise_per * rng), rng)  # per cell unit of ray
                u0, u1 = _pull_back(u0, u1, d0, back * abs(d0) if ox else 0.0)
                v0, v1 = _pull_back(v0, v1, d1, back * abs(d1) if oy else 0.0)
        restart = fresh[q]
        bounds[0, c] = _merged(bounds[0, c], u0, restart, True)
        bounds[1, c] = _merged(bounds[1, c], u1, restart, False)
        bounds[2, c] = _merged(bounds[2, c], v0, restart, True)
        bounds[3, c] = _merged(bounds[3, c], v1, restart, False)


@_compile(_T.void(_F8x2, _I, _I, _I, _F))
def shift_cells(layers, n, a, b, empty):
    """Each n x n layer (a row of `layers`, flat) moved in place so that cell (i, j) takes cell
    (i + a, j + b), `empty` where that is off the map (|a|, |b| < n)."""
    size = n * n
    off = a * n + b
    for lay in range(layers.shape[0]):
        g = layers[lay]
        # one move of the whole layer by the flat offset, walked toward the side the data comes
        # from (nothing is read after it was written); then the cells whose source is off the
        # map (rows past the edge, columns wrapped around from the next row) are cleared
        if off >= 0:
            for k in range(size - off):
                g[k] = g[k + off]
        else:
            for k in range(size - 1, -off - 1, -1):
                g[k] = g[k + off]
        r0, r1 = (n - a, n) if a >= 0 else (0, -a)
        for k in range(r0 * n, r1 * n):
            g[k] = empty
        c0, c1 = (n - b, n) if b >= 0 else (0, -b)
        for i in range(n):
            for j in range(c0, c1):
                g[i * n + j] = empty


@_compile(_T.void(_F8x2, _R8))
def translate(points, t):
    """points (n x 3) += t in place (numpy runs a 3-wide broadcast row by row)."""
    t0, t1, t2 = t[0], t[1], t[2]
    for p in range(points.shape[0]):
        points[p, 0] += t0
        points[p, 1] += t1
        points[p, 2] += t2


# --- foot anchor ----------------------------------------------------------------------------
@_compile(_T.Tuple((_I, _F))(_R8x2, _R8x2, _I, _I, _I, _I, _F))
def confident_median(elev, var, i0, i1, j0, j1, max_var):
    """(count, upper median) of elev[i0:i1, j0:j1] where var <= max_var (NaN sorts last, as in
    np.partition); the median is NaN when none is."""
    vals = np.empty(max(0, i1 - i0) * max(0, j1 - j0))
    k = 0
    for i in range(i0, i1):
        for j in range(j0, j1):
            if var[i, j] <= max_var:
                vals[k] = elev[i, j]
                k += 1
    if k == 0:
        return 0, np.nan
    s = np.sort(vals[:k])
    return k, s[k // 2]


# --- sampler --------------------------------------------------------------------------------
@_compile(_F8x2(_R8x2, _R8))
def blur_nan(z, taps):
    """z convolved with the separable kernel taps x taps (odd length, centred), NaN cells left
    out and the weights renormalised (a normalised convolution); NaN cells stay NaN. The sums
    along x (rows) come first, then along y, each over the kernel's offsets in ascending order,
    the inner loops over contiguous row views (indexing the 2-d arrays there does not vectorise)."""
    if taps.shape[0] % 2 == 0:
        raise ValueError("blur_nan: the kernel needs an odd number of taps")
    n0, n1 = z.shape
    r = taps.shape[0] // 2
    sx = np.zeros((n0, n1))
    wx = np.zeros((n0, n1))
    for k in range(n0):  # row k into the rows it reaches, which so receive their rows in ascending order
        zk = z[k]
        for i in range(max(0, k - r), min(n0, k + r + 1)):
            t = taps[k - i + r]
            si, wi = sx[i], wx[i]
            for j in range(n1):
                good = zk[j] == zk[j]
                si[j] += t * zk[j] if good else 0.0
                wi[j] += t if good else 0.0
    out = np.empty((n0, n1))
    s = np.zeros(n1)
    w = np.zeros(n1)
    for i in range(n0):
        s[:] = 0.0
        w[:] = 0.0
        si, wi = sx[i], wx[i]
        for d in range(-r, r + 1):
            t = taps[d + r]
            for j in range(max(0, -d), min(n1, n1 - d)):
                s[j] += t * si[j + d]
                w[j] += t * wi[j + d]
        zi = z[i]
        for j in range(n1):
            out[i, j] = s[j] / w[j] if zi[j] == zi[j] else np.nan
    return out


@_compile(_T.UniTuple(_I, 2)(_R8x2, _F, _F, _R8x2, _I, _I, _F, _F8))
def sample_raster(cij, off0, off1, cells, n0, n1, fallback, z):
    """z[p]: the terrain z of the raster cell floor(cij[p] + off) (cells: rows * columns x (z,
    kind: 0 unsupported hole, 1 measured or supported, 2 assumed), row-major), NaN off the
    raster (or past the cells given); then each NaN takes the upper median of the other values,
    or `fallback` when there are none. Returns how many points fell on supported cells (kind 1
    or 2), and how many of those on assumed ones."""
    m = cij.shape[0]
    supported = assumed = holes = 0
    for p in range(m):
        fi = np.floor(cij[p, 0] + off0)
        fj = np.floor(cij[p, 1] + off1)
        zp = np.nan
        if 0 <= fi < n0 and 0 <= fj < n1:  # compared as floats: NaN and huge values stay outside
            k = int(fi) * n1 + int(fj)
            if k < cells.shape[0]:
                zp = cells[k, 0]
                supported += cells[k, 1] > 0.5
                assumed += cells[k, 1] > 1.5
        z[p] = zp
        holes += zp != zp
    if holes:
        fill = fallback
        if holes < m:
            known = np.empty(m - holes)
            k = 0
            for p in range(m):
                if z[p] == z[p]:
                    known[k] = z[p]
                    k += 1
            known.sort()
            fill = known[k // 2]
        for p in range(m):
            if z[p] != z[p]:
                z[p] = fill
    return supported, assumed
