"""The policy's 96 heights from the elevation map, for the base pose at tick time.

Points: the contract's grid (HeightGrid.points(), x-major) in the gravity- and yaw-aligned
base frame; the map is gravity aligned, so a point's map xy is the base xy plus the grid
offset rotated by the base yaw. The value is the cell's terrain z in the map frame; the
sample also carries the base z in that frame, so `HeightGrid.encode(z, base_z)` gives z
relative to the base link with the contract's offset, scale and clip.

Cells cut by a stair edge (vertical-face points in them) carry the edge line and the levels
on both sides (`edge_split`): a point there takes the level of its side. A point outside the
extent of the points its cell holds takes the neighbouring cell on that side: the cell on a
stair's top edge, seen from above, holds points only up to the edge (the riser below faces
away), and the rest of it belongs to the level beyond. Both are resolved on the producer side
into a raster at sub-cell resolution (`rasterize`), blurred by the edges' placement error, which
the tick reads with one lookup.

Holes are filled on the producer side (`fill_holes`, once per map update, never in the tick)
by a configurable rule: the nearest measured cell (exact Euclidean, within a radius), or the
minimum / maximum of the measured cells in a neighbourhood (falling back to the nearest).
A sample that still finds nothing takes the median of the others, or the nominal ground
(base z + offset) when none has a value. valid_fraction counts the samples whose own cell is
supported: measured, or a hole with a measured cell within the fill neighbourhood (the shadow a
stair edge casts going down: up to half the heights on 15 cm stairs down, which the min rule
gives the lower tread); assumed_fraction counts those of them whose cell holds only the start-up prior (the
ground under a standing robot, which its LiDAR cannot see)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pimd.contract import HeightGrid
from pimd.heights import HeightSample
from pimd.perception.map_kernels import blur_nan, sample_raster
from pimd.perception.snapshot import MapSnapshot, Raster

_BIG = 1 << 20


@dataclass(frozen=True)
class FillConfig:
    # min by default: holes are mostly occlusion shadows (behind stair edges going down), and
    # what a ray could not see lies below the surface that hid it
    rule: Literal["nearest", "min", "max"] = "min"
    radius_m: float = 1.5  # nearest: farthest measured cell used
    neighbourhood_m: float = 0.2  # min / max: half-width of the square neighbourhood
    window_m: float = 2.4  # only the square of this side around the base is filled (the sampler's reach)
    subcells: int = 4  # the raster the sampler reads: each cell split into subcells^2 (0.01 m at 0.04 m cells)
    extent_margin: float = 0.1  # cell units: how far beyond its cell's points a sub-cell still takes that cell
    # The raster is blurred with a Gaussian of this std (0: not at all). Where a stair edge lies
    # is uncertain by about the odometry's centimetre, and under that uncertainty the expected
    # terrain is the step blurred by it: over five sensor seeds of the stairs benchmark the height
    # RMSE falls from a mean of 2.16 to 1.93 cm (the 95th percentile rises from 2.4 to 2.5 cm).
    # Every step is blurred alike: riser lines, tread ends, cell borders.
    blur_sigma_m: float = 0.014
    blur_reach: float = 2.0  # the kernel is cut off this many stds out


@dataclass(frozen=True)
class SamplerConfig:
    max_extrapolation_s: float = 0.1  # pose propagated from its stamp to the tick by at most this
    pose_timeout_s: float = 0.1  # an older pose makes the sample invalid (valid_fraction 0)


def nearest_fill(elev: np.ndarray, measured: np.ndarray, radius_cells: int,
                 rows: slice, cols: slice) -> tuple[np.ndarray, np.ndarray]:
    """Each cell of elev[rows, cols] set to its nearest measured cell's value (exact
    Euclidean distance, seeds anywhere in the map), NaN beyond radius_cells; and that distance
    squared, in cells. Separable: the nearest measured column per row first, then a minimum
    over row offsets."""
    n0, n1 = elev.shape
    j = np.arange(n1)
    last = np.maximum.accumulate(np.where(measured, j, -_BIG), axis=1)
    nxt = np.minimum.accumulate(np.where(measured, j, _BIG)[:, ::-1], axis=1)[:, ::-1]
    col = np.where(j - last <= nxt - j, last, nxt)
    g2 = (np.minimum(np.abs(col - j), _BIG >> 8) ** 2)[:, cols]  # squared row distance
    colw = col[:, cols]
    r0, r1 = rows.start, rows.stop
    best = np.full((r1 - r0, g2.shape[1]), np.iinfo(np.int64).max, dtype=np.int64)
    src_i = np.zeros(best.shape, dtype=np.int64)
    src_j = np.zeros(best.shape, dtype=np.int64)
    i_win = np.arange(r0, r1)[:, None]
    for k in range(-radius_cells, radius_cells + 1):
        a0, a1 = max(r0, -k), min(r1, n0 - k)  # rows i of the window whose row i + k exists
        if a1 <= a0:
            continue
        cand = g2[a0 + k:a1 + k] + k * k
        sub = best[a0 - r0:a1 - r0]
        better = cand < sub
        np.copyto(sub, cand, where=better)
        np.copyto(src_i[a0 - r0:a1 - r0], i_win[a0 - r0:a1 - r0] + k, where=better)
        np.copyto(src_j[a0 - r0:a1 - r0], colw[a0 + k:a1 + k], where=better)
    ok = best <= radius_cells * radius_cells
    out = np.full(best.shape, np.nan, dtype=np.float32)
    out[ok] = elev[src_i[ok], src_j[ok]]
    return out, best


def _box_reduce(a: np.ndarray, w: int, op) -> np.ndarray:
    """op (np.minimum / np.maximum) over the (2w+1)^2 square around each cell, separably."""
    fill = np.inf if op is np.minimum else -np.inf
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (w, w)
        p = np.pad(a, pad, constant_values=fill)
        out = p.take(range(0, a.shape[axis]), axis=axis).copy()
        for k in range(1, 2 * w + 1):
            op(out, p.take(range(k, k + a.shape[axis]), axis=axis), out=out)
        a = out
    return a


def fill_window(shape: tuple[int, int], centre_cell: tuple[int, int], cfg: FillConfig,
                resolution: float) -> tuple[slice, slice]:
    """The rows and columns of the square around centre_cell that is filled (and rasterised)."""
    half = int(math.ceil(cfg.window_m / 2 / resolution))
    (n0, n1), (ci, cj) = shape, centre_cell
    rows = slice(max(0, ci - half), max(min(n0, ci + half), max(0, ci - half)))
    cols = slice(max(0, cj - half), max(min(n1, cj + half), max(0, cj - half)))
    return rows, cols


def raster_capacity(map_cells: int, cfg: FillConfig, resolution: float) -> int:
    """The most sub-cells a raster of such a map holds (shared memory is sized by it)."""
    side = min(map_cells, 2 * int(math.ceil(cfg.window_m / 2 / resolution))) * cfg.subcells
    return side * side


def rasterize(s: MapSnapshot, cfg: FillConfig, window: tuple[slice, slice] | None = None) -> Raster:
    """The sampler's surface: the window (all of the map if None) at cell / subcells, each
    sub-cell holding its cell's height, except
    - past the extent of its cell's points (the cell on a stair's top edge seen from above
      holds points only up to the edge): the neighbour's on that side, when it has one;
    - in a cell cut by a stair edge: the level of its side of the edge line;
    then blurred (`FillConfig.blur_sigma_m`: an edge's place is uncertain by the odometry's error).
    Done once per map update, so the tick's sample is one lookup. Most cells are whole: only
    the cut and partly seen ones are worked per sub-cell."""
    n0, n1 = s.elevation.shape
    rows, cols = window if window is not None else (slice(0, n0), slice(0, n1))
    k, m = cfg.subcells, cfg.extent_margin
    res = s.resolution / k
    origin = s.origin + np.array([rows.start, cols.start]) * s.resolution
    elev = np.asarray(s.elevation, dtype=np.float64)
    z = np.repeat(np.repeat(elev[rows, cols], k, axis=0), k, axis=1)
    # the raster's second channel: 0 an unsupported hole, 1 measured or supported, 2 assumed
    kind = np.asarray(s.measured if s.supported is None else s.supported, dtype=np.float64)
    if s.assumed is not None:
        kind = kind + s.assumed
    src = np.repeat(np.repeat(kind[rows, cols], k, axis=0), k, axis=1)
    f = (np.arange(k) + 0.5) / k  # sub-cell centres in cell units
    sub = np.arange(k)
    if s.edge_nx is not None:  # cut cells: each sub-cell takes the level of its side
        pi, pj = np.nonzero(np.isfinite(s.edge_nx[rows, cols]))
        if len(pi):
            ri = np.broadcast_to(pi[:, None, None] * k + sub[None, :, None], (len(pi), k, k)).ravel()
            rj = np.broadcast_to(pj[:, None, None] * k + sub[None, None, :], (len(pi), k, k)).ravel()
            _edge_side(s, z, ri, rj, ri // k + rows.start, rj // k + cols.start, origin, res)
    if s.bound_u0 is not None:
        u0, u1, v0, v1 = (np.asarray(b, dtype=np.float64)[rows, cols]
                          for b in (s.bound_u0, s.bound_u1, s.bound_v0, s.bound_v1))
        with np.errstate(invalid="ignore"):
            partial = (u0 - m > f[0]) | (u1 + m < f[-1]) | (v0 - m > f[0]) | (v1 + m < f[-1])
        pi, pj = np.nonzero(partial)
        if len(pi):
            a, b = f[None, :, None], f[None, None, :]
            di = ((a > u1[pi, pj][:, None, None] + m).astype(np.intp) - (a < u0[pi, pj][:, None, None] - m))
            dj = ((b > v1[pi, pj][:, None, None] + m).astype(np.intp) - (b < v0[pi, pj][:, None, None] - m))
            shape = (len(pi), k, k)
            di, dj = np.broadcast_to(di, shape), np.broadcast_to(dj, shape)
            gi = np.clip(rows.start + pi[:, None, None] + di, 0, n0 - 1)
            gj = np.clip(cols.start + pj[:, None, None] + dj, 0, n1 - 1)
            ok = ((di != 0) | (dj != 0)) & np.isfinite(elev[gi, gj])
            ri = np.broadcast_to(pi[:, None, None] * k + sub[None, :, None], shape)[ok]
            rj = np.broadcast_to(pj[:, None, None] * k + sub[None, None, :], shape)[ok]
            gi, gj = gi[ok], gj[ok]
            z[ri, rj] = elev[gi, gj]
            src[ri, rj] = kind[gi, gj]
            if s.edge_nx is not None:
                cut = np.isfinite(s.edge_nx[gi, gj])
                if cut.any():
                    _edge_side(s, z, ri[cut], rj[cut], gi[cut], gj[cut], origin, res)
    if cfg.blur_sigma_m > 0:
        sig = cfg.blur_sigma_m / res
        r = max(0, math.ceil(cfg.blur_reach * sig))
        z = blur_nan(z, np.exp(-0.5 * (np.arange(-r, r + 1) / sig) ** 2))
    cells = np.empty((z.size, 2))
    cells[:, 0] = z.ravel()
    cells[:, 1] = src.ravel()
    return Raster(cells, z.shape, origin, res)


def _edge_side(s: MapSnapshot, z: np.ndarray, ri: np.ndarray, rj: np.ndarray, si: np.ndarray, sj: np.ndarray,
               origin: np.ndarray, res: float) -> None:
    """Sub-cells (ri, rj) of the raster take the level of their side of cell (si, sj)'s edge."""
    x = origin[0] + (ri + 0.5) * res
    y = origin[1] + (rj + 0.5) * res
    side = x * s.edge_nx[si, sj] + y * s.edge_ny[si, sj] - s.edge_d[si, sj]
    z[ri, rj] = np.where(side > 0, s.edge_hi[si, sj], s.edge_lo[si, sj])


def fill_holes(elevation: np.ndarray, measured: np.ndarray, centre_cell: tuple[int, int], cfg: FillConfig,
               resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """The map as float32 with measured cells as they are and holes filled in the window
    around centre_cell (cells outside the window and holes nothing fills are NaN); and which
    cells are `supported`: measured, or a hole with a measured cell within neighbourhood_m (the
    shadow behind a stair edge), as opposed to one filled from farther or not at all."""
    n0, n1 = elevation.shape
    rows, cols = fill_window(elevation.shape, centre_cell, cfg, resolution)
    out = np.full((n0, n1), np.nan, dtype=np.float32)
    supported = measured.copy()
    if rows.stop <= rows.start or cols.stop <= cols.start or not measured.any():
        return out, supported
    win_e = elevation[rows, cols]
    win_m = measured[rows, cols]
    filled = np.where(win_m, win_e, np.nan).astype(np.float32)
    holes = ~win_m
    w = max(1, int(round(cfg.neighbourhood_m / resolution)))
    if holes.any() and cfg.rule in ("min", "max"):
        op = np.minimum if cfg.rule == "min" else np.maximum
        fill = np.inf if cfg.rule == "min" else -np.inf
        red = _box_reduce(np.where(win_m, win_e, fill), w, op)
        use = holes & np.isfinite(red)
        filled[use] = red[use]
        supported[rows, cols] |= use
        holes &= ~use
    if holes.any():
        near, d2 = nearest_fill(elevation, measured, max(1, int(cfg.radius_m / resolution)), rows, cols)
        filled[holes] = near[holes]
        supported[rows, cols] |= holes & (d2 <= w * w)
    out[rows, cols] = filled
    return out, supported


def edge_split(elevation: np.ndarray, face: np.ndarray, fx: np.ndarray, fy: np.ndarray,
               reach_cells: int = 3, min_step_m: float = 0.04) -> tuple[np.ndarray, ...]:
    """For cells cut by a vertical face (a stair edge): the edge line and the levels on both
    sides, as (nx, ny, d, hi, lo) layers (NaN elsewhere). The line passes through the face
    points' mean (fx, fy) with its normal (nx, ny) uphill along the elevation gradient; the
    levels are the cells `reach_cells` away on either side, past the face's spread. The
    face cells' neighbours get the same line: range noise smears points across the edge."""
    out = [np.full(elevation.shape, np.nan, dtype=np.float32) for _ in range(5)]
    i, j = np.nonzero(face)
    if len(i) == 0:
        return tuple(out)
    n0, n1 = elevation.shape
    e = np.nan_to_num(elevation, nan=0.0)
    r = reach_cells

    def at(ii, jj):
        return e[np.clip(ii, 0, n0 - 1), np.clip(jj, 0, n1 - 1)]

    gx = at(i + r, j) - at(i - r, j)
    gy = at(i, j + r) - at(i, j - r)
    g = np.hypot(gx, gy)
    ok = g >= min_step_m
    i, j, gx, gy, g = i[ok], j[ok], gx[ok], gy[ok], g[ok]
    nx, ny = gx / g, gy / g
    oi, oj = np.rint(r * nx).astype(np.intp), np.rint(r * ny).astype(np.intp)
    vals = (nx, ny, fx[i, j] * nx + fy[i, j] * ny, at(i + oi, j + oj), at(i - oi, j - oj))
    # the face cells first, then their neighbours that range noise smeared across the edge
    for di, dj in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
        ti, tj = i + di, j + dj
        inside = (ti >= 0) & (ti < n0) & (tj >= 0) & (tj < n1)
        ti, tj = ti[inside], tj[inside]
        free = np.isnan(out[0][ti, tj])
        for layer, v in zip(out, vals):
            layer[ti[free], tj[free]] = v[inside][free]
    return tuple(out)


class HeightSampler:
    """`sample(snapshot, now)` -> HeightSample for the pose propagated to `now`. A snapshot
    without a raster (tests, inspection) is rasterised on the fly with `fill`."""

    def __init__(self, grid: HeightGrid, cfg: SamplerConfig | None = None, fill: FillConfig | None = None):
        self.grid = grid
        self.cfg = cfg or SamplerConfig()
        self.fill = fill or FillConfig()
        self.pts = grid.points()  # (n, 2)
        self.n = len(self.pts)
        self.nominal = np.zeros(self.n)
        self._rot = np.zeros((2, 2))  # per-call scratch: rotation / resolution
        # t, x, y, z of the previous sample: the pose jump's reference (a caller that drops a
        # sample, a torn read, puts the one before back)
        self.jump_ref: tuple[float, float, float, float] | None = None

    def sample(self, s: MapSnapshot | None, now: float) -> HeightSample:
        # a tick-time path: one lookup per point in the raster, in one compiled call
        c = self.cfg
        if s is None or not math.isfinite(s.pose_t):
            return HeightSample(z=self.nominal.copy(), base_z=-self.grid.offset, age_s=math.inf, valid_fraction=0.0)
        dt = min(max(now - s.pose_t, 0.0), c.max_extrapolation_s)
        # as Python floats (the same float64 arithmetic, without numpy's per-scalar cost)
        (r0, r1, r2), w, v, p = s.r_mb.tolist(), s.omega_b.tolist(), s.v_m.tolist(), s.p_mb.tolist()
        # yaw after propagating with the gyro: d(yaw)/dt = z row of R applied to omega
        yaw = math.atan2(r1[0], r0[0]) + (r2[0] * w[0] + r2[1] * w[1] + r2[2] * w[2]) * dt
        px, py, pz = p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt
        cy, sy = math.cos(yaw), math.sin(yaw)
        ras = s.raster if s.raster is not None else rasterize(s, self.fill)
        inv = 1.0 / ras.resolution
        # raster coordinates of the points, straight from the rotation: (pts R^T + pos - origin) / res
        rot = self._rot
        rot[0, 0] = rot[1, 1] = cy * inv
        rot[0, 1], rot[1, 0] = sy * inv, -sy * inv
        cij = self.pts @ rot  # numpy's product (BLAS fuses its multiply-adds); the rest in one kernel
        n0, n1 = ras.shape
        z = np.empty(self.n)
        ox, oy = ras.origin.tolist()
        supported, assumed = sample_raster(cij, (px - ox) * inv, (py - oy) * inv, ras.cells, n0, n1,
                                           pz + self.grid.offset, z)
        age = now - min(s.map_t, s.pose_t)
        valid = supported / self.n
        if now - s.pose_t > c.pose_timeout_s:
            valid = 0.0
        # a jump: the pose moved more than its velocity explains since the previous sample
        # (a LiDAR correction, an odometry failure)
        jump = 0.0
        if self.jump_ref is not None and now >= self.jump_ref[0]:
            t0, x0, y0, z0 = self.jump_ref
            d = now - t0
            jump = math.sqrt((px - x0 - v[0] * d) ** 2 + (py - y0 - v[1] * d) ** 2 + (pz - z0 - v[2] * d) ** 2)
        self.jump_ref = (now, px, py, pz)
        return HeightSample(z=z, base_z=pz, age_s=age, valid_fraction=float(valid), pose_jump_m=jump,
                            assumed_fraction=assumed / self.n,
                            velocity_xy=(cy * v[0] + sy * v[1], cy * v[1] - sy * v[0]))
