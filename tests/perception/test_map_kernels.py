"""The compiled perception kernels (pimd.perception.map_kernels) against the numpy formulation
they replaced, kept here verbatim as the reference: maps, stats, samples and anchor heights
must be bit-identical (compared as raw float bits: NaN payloads and signed zeros included)
on random scenes with stair faces, drift, outliers, map moves, non-finite and out-of-map points,
empty frames and degenerate configs."""
import math

import numpy as np
import pytest

from pimd.contract import HeightGrid
from pimd.heights import HeightSample
from pimd.perception import map_kernels as mk
from pimd.perception.elevation_map import ElevationMap, ElevationMapConfig, MapUpdateStats, _sum3x3
from pimd.perception.foot_anchor import FootAnchor
from pimd.perception.sampler import HeightSampler, rasterize
from pimd.perception.snapshot import MapSnapshot, Raster


# --- the numpy formulation (pimd/perception/elevation_map.py, foot_anchor.py, sampler.py before the kernels) ---
class NumpyMap(ElevationMap):
    def move_to(self, xy: np.ndarray) -> None:
        c = np.floor(np.asarray(xy, dtype=float) / self.res).astype(np.int64)
        d = c - self.centre
        if not d.any():
            return
        self.centre = c
        if (np.abs(d) >= self.n).any():  # not a kernel: the map's own reset (all layers forgotten)
            self.variance[:] = np.inf
            self.time[:] = -np.inf
            self.face_n[:] = self.face_x[:] = self.face_y[:] = 0.0
            self.bounds[:] = np.nan
            self.prior[:] = 0.0
            return
        n, (a, b) = self.n, (int(d[0]), int(d[1]))
        src = (slice(max(a, 0), n + min(a, 0)), slice(max(b, 0), n + min(b, 0)))
        dst = (slice(max(-a, 0), n + min(-a, 0)), slice(max(-b, 0), n + min(-b, 0)))
        for layer, empty in ((self.elevation, 0.0), (self.variance, np.inf), (self.time, -np.inf),
                             (self.face_n, 0.0), (self.face_x, 0.0), (self.face_y, 0.0), (self.bounds, np.nan)):
            kept = layer[(..., *src)].copy()
            layer.fill(empty)
            layer[(..., *dst)] = kept

    def update(self, points_m: np.ndarray, sensor_m: np.ndarray, t: float) -> MapUpdateStats:
        """Fuse one frame of points (map frame, n x 3) seen from sensor_m at time t (s)."""
        c = self.cfg
        st = MapUpdateStats(points_in=len(points_m))
        self.age(t, sensor_m)
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        rel = pts - sensor_m
        rng = np.sqrt(np.einsum("ij,ij->i", rel, rel))
        finite = np.isfinite(rng)  # NaN or inf in any coordinate
        st.nonfinite_points = int(len(pts) - np.count_nonzero(finite))
        o = self.origin
        ix = np.floor((pts[:, 0] - o[0]) / self.res)
        iy = np.floor((pts[:, 1] - o[1]) / self.res)
        with np.errstate(invalid="ignore"):
            keep = (finite & (rng >= c.min_range_m) & (rel[:, 0] ** 2 + rel[:, 1] ** 2 >= c.min_xy_distance_m ** 2)
                    & (rel[:, 2] <= -c.ground_below_sensor_m) & (ix >= 0) & (ix < self.n) & (iy >= 0) & (iy < self.n))
        if not keep.any():
            return st
        z = pts[keep, 2]
        xy = pts[keep, :2]
        uv = np.stack([(xy[:, 0] - o[0]) / self.res - ix[keep], (xy[:, 1] - o[1]) / self.res - iy[keep]], axis=1)
        cell = (ix[keep] * self.n + iy[keep]).astype(np.int64)
        vp = (c.noise_const_m + c.noise_per_m * rng[keep]) ** 2
        nn = self.n * self.n
        # points on vertical faces (stair risers) are not the cell's surface: a cell whose points
        # span more than vertical_spread keeps only those near its lowest and highest (the treads)
        lo = np.full(nn, np.inf)
        hi = np.full(nn, -np.inf)
        np.minimum.at(lo, cell, z)
        np.maximum.at(hi, cell, z)
        lo_p, hi_p = lo[cell], hi[cell]
        face = ((hi_p - lo_p > c.vertical_spread_m) & (z > lo_p + c.vertical_band_m) & (z < hi_p - c.vertical_band_m))
        if face.any():
            self._face_shift(cell[face], xy[face], st)
        seen = np.zeros(nn, dtype=bool)  # the face memory of cells in view fades; out of view it stays
        seen[cell] = True
        for layer in (self.face_n, self.face_x, self.face_y):
            layer.ravel()[seen] *= c.face_decay
        if face.any():
            st.face_points = int(np.count_nonzero(face))
            fc = cell[face]
            self.face_n.ravel()[:] += np.bincount(fc, minlength=nn)
            self.face_x.ravel()[:] += np.bincount(fc, xy[face, 0], nn)
            self.face_y.ravel()[:] += np.bincount(fc, xy[face, 1], nn)
            z, cell, vp, uv = z[~face], cell[~face], vp[~face], uv[~face]
        st.points_used = len(z)
        elev, var = self.elevation.ravel(), self.variance.ravel()

        # this frame's measurement per cell: weighted mean; its variance is the mean's plus the
        # spread of the cell's points (a cell across a stair edge measures a mix, uncertainly)
        w = 1.0 / vp
        wsum = np.bincount(cell, w, nn)
        upd = upd_mask = wsum > 0
        ws = wsum[upd]
        zm = np.bincount(cell, w * z, nn)[upd] / ws
        spread = np.maximum(np.bincount(cell, w * z * z, nn)[upd] / ws - zm * zm, 0.0)
        vm = 1.0 / ws + spread

        # drift: the median over confident cells of (measurement - map), loosely gated
        h, vc = elev[upd], var[upd]
        moved = self._drift_from is None or np.linalg.norm(sensor_m - self._drift_from) >= c.drift_min_motion_m
        if moved:
            conf = (vc <= c.drift_cell_variance) & (np.abs(zm - h) <= c.drift_gate_m)
            if np.count_nonzero(conf) >= c.drift_min_cells:
                st.drift_m = float(np.clip(np.median(zm[conf] - h[conf]), -c.drift_max_m, c.drift_max_m))
                elev += st.drift_m
                h = h + st.drift_m
                self.drift_total_m += st.drift_m
                self._drift_from = np.array(sensor_m, dtype=float)

        # outlier gate per cell on the innovation; a gated cell grows uncertain instead, so a
        # lasting change is taken over once it exceeds max_variance
        fresh = vc > c.max_variance  # invalid cells (too uncertain, never seen) restart from the measurement
        with np.errstate(invalid="ignore"):
            outlier = ~fresh & ((zm - h) ** 2 > c.mahalanobis ** 2 * (vc + vm))
        st.outlier_cells = int(np.count_nonzero(outlier))
        idx = np.flatnonzero(upd)
        var[idx[outlier]] += c.outlier_variance
        ok = ~outlier
        idx, zm, vm, vc, h, fresh = idx[ok], zm[ok], vm[ok], vc[ok], h[ok], fresh[ok]
        vk = np.where(fresh, 1.0, vc)
        gain = np.where(fresh, 1.0, vk / (vk + vm))
        elev[idx] = h + gain * (zm - h)
        var[idx] = np.maximum(np.where(fresh, vm, vk * vm / (vk + vm)), c.min_variance)
        self._extend_bounds(cell, uv, idx, fresh, upd_mask, sensor_m)
        upd = idx
        self.time.ravel()[upd] = t
        st.cells_updated = len(upd)
        self.frames += 1
        return st

    def _extend_bounds(self, cell: np.ndarray, uv: np.ndarray, fused: np.ndarray, fresh: np.ndarray,
                       has_points: np.ndarray, sensor_m: np.ndarray) -> None:
        """The fused cells' point extent grows by this frame's points; restarted cells take it
        anew. Per cell, not per point: the far side's pull-back (extent_noise_std) uses the ray
        to the cell's centre, and only where the next cell on that side got no points (inside a
        surface the points run on into it)."""
        n, nn = self.n, self.n * self.n
        lo = np.full((2, nn), np.inf)
        hi = np.full((2, nn), -np.inf)
        for k in (0, 1):
            np.minimum.at(lo[k], cell, uv[:, k])
            np.maximum.at(hi[k], cell, uv[:, k])
        new = np.stack([lo[0, fused], hi[0, fused], lo[1, fused], hi[1, fused]])
        c = self.cfg
        if c.extent_noise_std > 0.0:
            # cells whose next cell away from the sensor (along x, along y) got no points and
            # holds none from before (a shadow): few
            s = (sensor_m[:2] - self.origin) / self.res  # the sensor in cell units
            si, sj = (int(np.clip(np.floor(v), 0, n - 1)) for v in s)
            has = (has_points | (self.variance.ravel() <= c.max_variance)).reshape(n, n)  # or valid: not an end
            open_ = np.ones((2, n, n), dtype=bool)
            open_[0, si:-1] = ~has[si + 1:]
            open_[0, 1:si] = ~has[:si - 1]
            open_[1, :, sj:-1] = ~has[:, sj + 1:]
            open_[1, :, 1:sj] = ~has[:, :sj - 1]
            ox, oy = open_[0].ravel()[fused], open_[1].ravel()[fused]
            sel = np.flatnonzero(ox | oy)
            f = fused[sel]
            i, j = f // n, f % n
            d = np.stack([i + 0.5 - s[0], j + 0.5 - s[1]])
            rng = np.sqrt((d[0] * d[0] + d[1] * d[1]) * self.res ** 2 + (self.elevation.ravel()[f] - sensor_m[2]) ** 2)
            back = c.extent_noise_std * (c.noise_const_m + c.noise_per_m * rng) / rng  # per cell unit of ray
            for k, o in enumerate((ox[sel], oy[sel])):
                pull = np.where(o, back * np.abs(d[k]), 0.0)
                far = d[k] > 0  # the far side is u1 (v1) beyond the sensor along the axis, else u0 (v0)
                e0, e1 = new[2 * k, sel], new[2 * k + 1, sel]
                e1 = np.where(far, np.maximum(e1 - pull, 0.0), e1)
                e0 = np.where(far, np.minimum(e0, e1), np.minimum(e0 + pull, 1.0))
                new[2 * k, sel], new[2 * k + 1, sel] = e0, np.where(far, e1, np.maximum(e1, e0))
        b = self.bounds.reshape(4, nn)
        for r in range(4):
            old = b[r, fused]
            merged = np.fmin(old, new[r]) if r % 2 == 0 else np.fmax(old, new[r])
            b[r, fused] = np.where(fresh | np.isnan(old), new[r], merged)

    def _face_shift(self, cell: np.ndarray, xy: np.ndarray, st: MapUpdateStats) -> None:
        """This frame's face points against the faces the map remembers (pooled 3 x 3, as in
        faces()): a riser seen now a few cm from where earlier frames put it is odometry drift
        (the risers the robot walks onto are in the blind zone by then: their cells keep the
        earlier frames' placement). Along a face the residuals scatter symmetrically."""
        step = max(1, len(cell) // self.cfg.shift_max_points)  # a median of a few thousand is plenty
        cell, xy = cell[::step], xy[::step]
        n_, x_, y_ = (_sum3x3(a).ravel()[cell] for a in (self.face_n, self.face_x, self.face_y))
        ok = n_ >= 3 * self.cfg.face_min_points
        st.shift_points = int(np.count_nonzero(ok))
        if st.shift_points < self.cfg.shift_min_points:
            return
        n_ = n_[ok]
        st.shift_xy = np.median(np.stack([xy[ok, 0] - x_[ok] / n_, xy[ok, 1] - y_[ok] / n_], axis=1), axis=0)


class NumpyAnchor(FootAnchor):
    def ground_under(self, m: ElevationMap, xy: np.ndarray) -> float | None:
        c = self.cfg
        rel = (xy - m.origin) / m.res
        i0, j0 = (max(0, min(m.n, int(v))) for v in np.floor(rel - self._half / m.res))
        i1, j1 = (max(0, min(m.n, int(v) + 1)) for v in np.floor(rel + self._half / m.res))
        ok = m.variance[i0:i1, j0:j1] <= c.cell_variance
        h = m.elevation[i0:i1, j0:j1][ok]
        if len(h) < c.min_cells:
            return None
        return float(np.partition(h, len(h) // 2)[len(h) // 2])


class NumpySampler(HeightSampler):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._off = np.zeros(2)
        self._strides = np.array([0, 1], dtype=np.intp)

    def sample(self, s: MapSnapshot | None, now: float) -> HeightSample:
        # a tick-time path: one lookup per point in the raster, few numpy calls on 96 values
        c = self.cfg
        if s is None or not math.isfinite(s.pose_t):
            return HeightSample(z=self.nominal.copy(), base_z=-self.grid.offset, age_s=math.inf, valid_fraction=0.0)
        dt = min(max(now - s.pose_t, 0.0), c.max_extrapolation_s)
        r, w, v, p = s.r_mb, s.omega_b, s.v_m, s.p_mb
        # yaw after propagating with the gyro: d(yaw)/dt = z row of R applied to omega
        yaw = math.atan2(r[1, 0], r[0, 0]) + float(r[2, 0] * w[0] + r[2, 1] * w[1] + r[2, 2] * w[2]) * dt
        px, py, pz = float(p[0] + v[0] * dt), float(p[1] + v[1] * dt), float(p[2] + v[2] * dt)
        cy, sy = math.cos(yaw), math.sin(yaw)
        ras = s.raster if s.raster is not None else rasterize(s, self.fill)
        inv = 1.0 / ras.resolution
        # raster coordinates of the points, straight from the rotation: (pts R^T + pos - origin) / res
        rot, off = self._rot, self._off
        rot[0, 0] = rot[1, 1] = cy * inv
        rot[0, 1], rot[1, 0] = sy * inv, -sy * inv
        off[0], off[1] = (px - ras.origin[0]) * inv, (py - ras.origin[1]) * inv
        cij = self.pts @ rot
        cij += off
        ij = np.floor(cij).astype(np.intp)
        n0, n1 = ras.shape
        strides = self._strides
        strides[0] = n1
        if 0 <= ij.min() and ij[:, 0].max() < n0 and ij[:, 1].max() < n1:
            cell = ras.cells[ij @ strides]
            z = cell[:, 0].copy()
            measured = cell[:, 1] > 0.5
        else:  # part of the grid off the raster (a fresh map, a far jump)
            inside = (ij[:, 0] >= 0) & (ij[:, 0] < n0) & (ij[:, 1] >= 0) & (ij[:, 1] < n1)
            cell = ras.cells[np.where(inside, ij @ strides, 0)] if len(ras.cells) else np.full((self.n, 2), np.nan)
            z = np.where(inside, cell[:, 0], np.nan)
            measured = inside & (cell[:, 1] > 0.5)
        hole = z != z
        if np.count_nonzero(hole):
            known = z[~hole]  # the median of the others (np.median costs ten times this on 96 values)
            z[hole] = np.partition(known, len(known) // 2)[len(known) // 2] if len(known) else pz + self.grid.offset
        age = now - min(s.map_t, s.pose_t)
        valid = np.count_nonzero(measured) / self.n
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
        return HeightSample(z=z, base_z=pz, age_s=age, valid_fraction=float(valid), pose_jump_m=jump)


# --- comparison ------------------------------------------------------------------------------
def same_bits(a, b) -> bool:
    a, b = np.atleast_1d(a), np.atleast_1d(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind == "f":
        return bool(np.array_equal(a.view(np.uint8), b.view(np.uint8)))
    return bool(np.array_equal(a, b))


LAYERS = ("elevation", "variance", "time", "face_n", "face_x", "face_y", "bounds", "centre")


def assert_same_map(new: ElevationMap, ref: ElevationMap) -> None:
    for k in LAYERS:
        assert same_bits(getattr(new, k), getattr(ref, k)), k
    assert same_bits(new.drift_total_m, ref.drift_total_m) and new.frames == ref.frames and new.t_last == ref.t_last
    assert (new._drift_from is None) == (ref._drift_from is None)
    if ref._drift_from is not None:
        assert same_bits(new._drift_from, ref._drift_from)


def assert_same_stats(new: MapUpdateStats, ref: MapUpdateStats) -> None:
    for k, v in vars(ref).items():
        w = getattr(new, k)
        assert same_bits(w, v) if isinstance(v, (float, np.ndarray)) else w == v, k


def twin(cfg: ElevationMapConfig | None = None) -> tuple[ElevationMap, NumpyMap]:
    cfg = cfg or ElevationMapConfig()
    return ElevationMap(cfg), NumpyMap(cfg)


def fuse(new: ElevationMap, ref: NumpyMap, pts: np.ndarray, sensor: np.ndarray, t: float) -> MapUpdateStats:
    st = new.update(pts, sensor, t)
    with np.errstate(all="ignore"):  # degenerate configs divide by zero in numpy too
        st_ref = ref.update(pts.copy(), sensor.copy(), t)
    assert_same_stats(st, st_ref)
    assert_same_map(new, ref)
    return st


def stairs(rng: np.random.Generator, n: int, sensor: np.ndarray, lift: float = 0.0) -> np.ndarray:
    """A floor, a 0.3 m step at x = 0.5 + a riser's points, around the sensor, with noise."""
    r = np.sqrt(rng.uniform(0.2 ** 2, 2.3 ** 2, n))
    a = rng.uniform(0, 2 * np.pi, n)
    x, y = sensor[0] + r * np.cos(a), sensor[1] + r * np.sin(a)
    z = np.where(x < 0.5, 0.0, 0.3) + lift + rng.normal(0, 0.01, n)
    riser = rng.random(n) < 0.08
    x[riser] = 0.5 + rng.normal(0, 0.01, riser.sum())
    z[riser] = rng.uniform(0.0, 0.3, riser.sum()) + lift
    return np.stack([x, y, z], axis=1)


@pytest.mark.parametrize("seed", range(4))
def test_map_updates_on_moving_stairs_are_bit_identical(seed):
    rng = np.random.default_rng(seed)
    new, ref = twin(ElevationMapConfig(shift_max_points=200 if seed % 2 else 2000))
    sensor = np.array([-0.3, 0.1, 1.4])
    faces = drifts = outliers = shifts = 0
    for k in range(14):
        sensor = sensor + [0.05 * rng.random(), 0.02 * rng.normal(), 0.005 * rng.normal()]
        xy = sensor[:2] + rng.normal(0, 0.03, 2)
        new.move_to(xy)
        ref.move_to(xy)
        pts = stairs(rng, 12000, sensor, lift=0.03 if k >= 8 else 0.0)  # odometry z drift from frame 8
        if k == 10:  # something appears on the floor: outliers
            box = (np.abs(pts[:, 0] + 0.5) < 0.2) & (np.abs(pts[:, 1] - 0.5) < 0.2)
            pts[box, 2] += 0.4
        if k % 3 == 1:  # non-finite coordinates, points off the map and near the sensor
            bad = rng.choice([np.nan, np.inf, -np.inf, 1e200], 50)
            pts[rng.integers(0, len(pts), 50), rng.integers(0, 3, 50)] = bad
            pts[:20, :2] += 5.0
            pts[20:40] = sensor + rng.normal(0, 0.1, (20, 3))
        st = fuse(new, ref, pts, sensor, 0.1 * k)
        faces += st.face_points > 0
        drifts += st.drift_m != 0.0
        outliers += st.outlier_cells > 0
        shifts += st.shift_points >= new.cfg.shift_min_points
    assert faces and drifts and outliers and shifts  # every branch ran


def test_empty_and_fully_filtered_frames_are_bit_identical():
    new, ref = twin()
    sensor = np.array([0.0, 0.0, 1.5])
    rng = np.random.default_rng(7)
    for k, pts in enumerate((np.zeros((0, 3)), np.full((10, 3), np.nan), sensor + rng.normal(0, 0.1, (100, 3)),
                             stairs(rng, 5000, sensor), np.zeros((0, 3)), stairs(rng, 3, sensor))):
        st = fuse(new, ref, pts, sensor, 0.1 * k)
    assert st.points_in == 3


@pytest.mark.parametrize("cfg", [ElevationMapConfig(noise_const_m=0.0, noise_per_m=0.0),  # zero point variance
                                 ElevationMapConfig(face_min_points=0.0),  # faces of no points: 0 / 0
                                 ElevationMapConfig(extent_noise_std=0.0, min_variance=0.0),
                                 ElevationMapConfig(vertical_spread_m=0.0, vertical_band_m=0.0),
                                 ElevationMapConfig(length_m=0.4, min_xy_distance_m=0.0, min_range_m=0.0)])
def test_degenerate_configs_give_the_same_nan_and_inf(cfg):
    new, ref = twin(cfg)
    rng = np.random.default_rng(3)
    sensor = np.array([0.02, -0.01, 1.2])
    for k in range(4):
        fuse(new, ref, stairs(rng, 6000, sensor), sensor, 0.1 * k)


def test_point_selection_edges():
    """Points on cell borders, at exactly min_range and min_xy_distance, at the map's edges."""
    cfg = ElevationMapConfig(min_range_m=1.0, min_xy_distance_m=0.5, ground_below_sensor_m=0.5)
    new, ref = twin(cfg)
    sensor = np.array([0.0, 0.0, 0.5])
    o, res, n = new.origin, new.res, new.n
    g = np.arange(n + 1) * res
    borders = np.stack([o[0] + g, o[1] + g[::-1], np.zeros(n + 1)], axis=1)  # the last one is off the map
    ring = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.3, 0.4, -0.3], [0.0, 0.0, -0.5], [0.6, 0.8, 0.0]])
    edges = np.array([[o[0], o[1], 0.0], [o[0] + n * res, o[1], 0.0], [o[0] - 1e-12, o[1], 0.0]])
    fuse(new, ref, np.concatenate([borders, ring, edges]), sensor, 0.0)


def test_range_follows_numpy_einsum():
    """select_points' range sums the squares in np.einsum's order; einsum's own is pinned here."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 5, 17, 1000):
        for scale in (1e-3, 1.0, 1e3):
            pts = rng.normal(0, scale, (n, 3))
            sensor = rng.normal(0, scale, 3)
            rel = pts - sensor
            want = np.sqrt(np.einsum("ij,ij->i", rel, rel))
            # everything kept: range as point variance with noise_per 1 (variance = range^2)
            out, cell, kept, bad = mk.select_points(pts, sensor, -1e9, -1e9, 1e9, 10, 0.0, 0.0, np.inf, 0.0, 1.0)
            assert kept == n and bad == 0
            assert same_bits(out[5, :kept], want * want)


@pytest.mark.parametrize("d", [(1, 0), (0, 1), (-1, 0), (0, -1), (3, -2), (-7, 5), (99, -99), (-99, 0), (100, 0),
                               (0, -250)])
def test_map_moves_are_bit_identical(d):
    new, ref = twin()
    rng = np.random.default_rng(1)
    for k in LAYERS[:-1]:  # layers of distinct values, signed zeros and non-finite ones included
        layer = getattr(ref, k)
        layer[...] = rng.normal(size=layer.shape)
        layer.reshape(-1)[:5] = [np.nan, -0.0, 0.0, np.inf, -np.inf]
        getattr(new, k)[...] = layer
    xy = (np.array(d) + 0.5) * new.res
    new.move_to(xy)
    ref.move_to(xy)
    assert_same_map(new, ref)


def test_translate_is_numpy_broadcast_add():
    rng = np.random.default_rng(2)
    for n in (0, 1, 20000):
        p = rng.normal(0, 10, (n, 3))
        t = rng.normal(0, 10, 3)
        want = p + t
        mk.translate(p, t)
        assert same_bits(p, want)


def test_face_residuals_sum3x3_matches_numpy_at_every_cell():
    rng = np.random.default_rng(4)
    n = 7
    layers = [rng.normal(size=(n, n)) for _ in range(3)]
    layers[0] = np.abs(layers[0]) * 4
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    cell = (i * n + j).ravel().astype(np.int64)
    x, y = rng.normal(size=n * n), rng.normal(size=n * n)
    face = np.ones(n * n, dtype=bool)
    got = mk.face_residuals(cell, x, y, face, 1, *(a.ravel() for a in layers), n, -np.inf)
    s = [_sum3x3(a).ravel() for a in layers]
    assert same_bits(got, np.stack([x - s[1] / s[0], y - s[2] / s[0]], axis=1))


@pytest.mark.parametrize("seed", range(3))
def test_anchor_heights_are_bit_identical(seed):
    rng = np.random.default_rng(seed)
    m = ElevationMap()
    m.elevation[...] = rng.normal(0, 0.1, m.elevation.shape)
    m.variance[...] = rng.choice([0.001, 0.003, 0.02, np.inf, np.nan], m.variance.shape)
    m.elevation[rng.random(m.elevation.shape) < 0.05] = np.nan
    new, ref = FootAnchor(), NumpyAnchor()
    # around the map (corners and beyond it) and on cell borders
    xys = np.concatenate([rng.uniform(-2.3, 2.3, (300, 2)), np.array([[-2.0, -2.0], [1.96, 1.96], [0.0, 0.0],
                                                                      [0.06, -0.03], [5.0, 0.0]])])
    found = 0
    for xy in xys:
        a, b = new.ground_under(m, xy), ref.ground_under(m, xy)
        assert (a is None and b is None) or same_bits(a, b)
        found += a is not None
    assert 0 < found < len(xys)
    with pytest.raises(ValueError):
        new.ground_under(m, np.array([np.nan, 0.0]))


def raster(rng: np.random.Generator, rows: int, cols: int) -> Raster:
    cells = np.empty((rows * cols, 2))
    cells[:, 0] = rng.normal(0, 0.2, rows * cols)
    cells[:, 1] = rng.random(rows * cols) < 0.8
    cells[rng.random(rows * cols) < 0.1, 0] = np.nan
    return Raster(cells, (rows, cols), np.array([-1.2, -1.2]) + rng.normal(0, 0.05, 2), 0.01)


def snapshot(rng: np.random.Generator, ras: Raster | None, pose_scale: float = 0.3) -> MapSnapshot:
    s = MapSnapshot.empty(8, 0.3)
    yaw = rng.uniform(-np.pi, np.pi)
    s.r_mb = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    s.p_mb = rng.normal(0, pose_scale, 3)
    s.omega_b, s.v_m = rng.normal(0, 0.5, 3), rng.normal(0, 0.5, 3)
    s.pose_t, s.map_t = 1.0, 0.95
    s.raster = ras
    return s


def same_sample(new: HeightSampler, ref: NumpySampler, s: MapSnapshot, now: float) -> None:
    a = new.sample(s, now)
    with np.errstate(invalid="ignore"):  # numpy casts a non-finite pose's NaN raster coordinates
        b = ref.sample(s, now)
    assert same_bits(a.z, b.z)
    for k in ("base_z", "age_s", "valid_fraction", "pose_jump_m"):
        assert same_bits(float(getattr(a, k)), float(getattr(b, k))), k


def test_samples_are_bit_identical():
    grid = HeightGrid(nx=12, ny=8, length_x=1.2, length_y=0.8, offset=0.5, clip=1.0, scale=5.0)
    rng = np.random.default_rng(5)
    new, ref = HeightSampler(grid), NumpySampler(grid)
    cases = [raster(rng, 240, 240)] * 30 + [raster(rng, 40, 300)] * 10  # the second: the grid partly off it
    cases += [Raster(np.zeros((0, 2)), (0, 0), np.zeros(2), 0.01)]  # empty
    allnan = raster(rng, 240, 240)
    allnan.cells[:, 0] = np.nan
    cases += [allnan] * 3
    now = 1.0
    for ras in cases:
        s = snapshot(rng, ras, pose_scale=0.3 if ras.shape[0] != 40 else 1.0)
        now += rng.uniform(0.0, 0.03)
        same_sample(new, ref, s, now)
    s = snapshot(rng, None)  # rasterised on the fly from the layers
    s.elevation = rng.normal(0, 0.1, (8, 8)).astype(np.float32)
    s.measured = rng.random((8, 8)) < 0.7
    s.origin = np.array([-1.2, -1.2])
    same_sample(new, ref, s, now + 0.01)
    for bad in (np.nan, np.inf):  # a pose that is not finite: every point off the raster
        s = snapshot(rng, cases[0])
        s.p_mb = np.array([bad, 0.0, 0.3])
        same_sample(new, ref, s, now + 0.02)


def test_a_raster_shorter_than_its_shape_gives_holes_not_a_fault():
    """A torn shared-memory read can pair a shape with fewer cells: the numpy look-up raised
    IndexError there; the kernel reads nothing past the cells and makes those points holes."""
    z = np.empty(3)
    cells = np.array([[0.1, 1.0], [0.2, 1.0]])
    cij = np.array([[0.5, 0.5], [0.5, 1.5], [1.5, 0.5]])
    measured, assumed = mk.sample_raster(cij, 0.0, 0.0, cells, 2, 2, -9.0, z)
    assert (measured, assumed) == (2, 0) and list(z) == [0.1, 0.2, 0.2]  # the hole: the upper median of the others


def test_sample_raster_counts_assumed_cells_among_the_measured():
    z = np.empty(4)
    cells = np.array([[0.1, 1.0], [0.2, 2.0], [0.3, 0.0], [0.4, 2.0]])  # measured, assumed, hole (filled), assumed
    cij = np.array([[0.5, 0.5], [0.5, 1.5], [1.5, 0.5], [1.5, 1.5]])
    assert mk.sample_raster(cij, 0.0, 0.0, cells, 2, 2, -9.0, z) == (3, 2)


def blur_reference(z: np.ndarray, taps: np.ndarray) -> np.ndarray:
    """The raster blur in numpy, in the kernel's order of sums: along x over the offsets in
    ascending order, then along y; NaN cells out of the sums, the weights renormalised."""
    n0, n1 = z.shape
    r = len(taps) // 2
    ok = ~np.isnan(z)
    v, okf = np.where(ok, z, 0.0), ok.astype(np.float64)
    sx, wx = np.zeros((n0, n1)), np.zeros((n0, n1))
    for i in range(n0):
        for k in range(max(0, i - r), min(n0, i + r + 1)):
            sx[i] += taps[k - i + r] * v[k]
            wx[i] += taps[k - i + r] * okf[k]
    s, w = np.zeros((n0, n1)), np.zeros((n0, n1))
    for d in range(-r, r + 1):
        lo, hi = max(0, -d), min(n1, n1 - d)
        if hi > lo:
            s[:, lo:hi] += taps[d + r] * sx[:, lo + d:hi + d]
            w[:, lo:hi] += taps[d + r] * wx[:, lo + d:hi + d]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, s / w, np.nan)


@pytest.mark.parametrize("shape", [(240, 240), (40, 300), (3, 2), (1, 1), (0, 0), (5, 0)])
def test_raster_blur_is_bit_identical(shape):
    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    taps = np.exp(-0.5 * (np.arange(-4, 5) / 1.4) ** 2)
    z = rng.normal(0, 0.2, shape)
    z[rng.random(shape) < 0.1] = np.nan
    z[rng.random(shape) < 0.01] = np.inf  # not NaN: taken as a value, as in numpy
    with np.errstate(invalid="ignore"):
        assert same_bits(mk.blur_nan(z, taps), blur_reference(z, taps))
    allnan = np.full(shape, np.nan)
    assert same_bits(mk.blur_nan(allnan, taps), blur_reference(allnan, taps))


def test_raster_blur_refuses_an_even_kernel():
    for taps in (np.zeros(0), np.ones(4)):
        with pytest.raises(ValueError, match="odd number of taps"):
            mk.blur_nan(np.zeros((3, 3)), taps)
