"""Robot-centred elevation map in the gravity-aligned map frame (the method of Miki et al.
2022 on the CPU): per-cell 1-D Kalman fusion of height and variance, distance-dependent point
noise, a Mahalanobis outlier gate, variance growth with time, shifts by whole cells as the
robot moves, drift compensation, ground-point filtering. The passes over a frame's points and
the cells they hit are compiled kernels (pimd.perception.map_kernels): one loop each where a
run of numpy reductions per cell was, with the same arithmetic; the medians stay numpy calls.

Layers (n x n, row = x index, column = y index, cell (i, j) centred at
origin + (i + 0.5, j + 0.5) * resolution): elevation, variance, valid, last update time, the
extent of the fused points inside each cell (`bounds`: where in the cell the surface was
seen; a cell on a stair's top edge seen from above holds points only up to the edge), and
`prior`: the cells whose height is a seeded assumption no point has confirmed yet."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from pimd.perception.map_kernels import (cell_measurements, extend_bounds, face_points, face_residuals, fade_faces,
                                         fuse_cells, select_points, shift_cells)


@dataclass(frozen=True)
class ElevationMapConfig:
    length_m: float = 4.0
    resolution_m: float = 0.04
    noise_const_m: float = 0.01  # point std = noise_const + noise_per_m * range
    noise_per_m: float = 0.005
    mahalanobis: float = 2.5  # outlier gate on the innovation
    outlier_variance: float = 0.0025  # added to a cell per frame whose measurement was gated out
    time_variance: float = 2e-4  # m^2 per second on every cell, while the sensor moves:
    # farther than still_distance_m over the last still_window_s. Standing, even stepping in place,
    # the map keeps what the sensor cannot see (the ground under the robot), instead of losing it
    # after (max_variance - variance) / time_variance seconds (40 s for the start-up footprint).
    still_distance_m: float = 0.1
    still_window_s: float = 2.0
    max_variance: float = 0.01  # above: the cell is invalid
    min_variance: float = 2.5e-5  # floor, so cells keep following the data
    vertical_spread_m: float = 0.06  # a cell whose points in one frame span more holds a vertical face
    vertical_band_m: float = 0.03  # ... whose points farther than this from its lowest and highest are dropped
    face_decay: float = 0.8  # per frame in view, of the face points remembered per cell
    face_min_points: float = 3.0  # a cell holds a vertical face (a stair edge) with this many
    min_range_m: float = 0.3  # from the sensor
    min_xy_distance_m: float = 0.3  # horizontal distance from the sensor (the robot's own body)
    ground_below_sensor_m: float = 0.5  # ground points only: at least this far below the sensor
    drift_min_cells: int = 100  # drift compensation needs this many confident inlier cells
    drift_cell_variance: float = 0.001  # confident cells
    drift_gate_m: float = 0.05  # per-cell |z - h| used for the drift estimate
    # bound per frame: KISS-ICP's z drift is a fraction of a mm per frame, while the frame's median
    # moves by up to 2 cm when new surfaces come into view (measured with exact poses stepping onto
    # the platform), which a looser bound passes into the whole map
    drift_max_m: float = 0.002
    drift_min_motion_m: float = 0.02  # only while the sensor moves (odometry drifts with motion)
    shift_min_points: int = 50  # horizontal drift: this frame's face points in cells of remembered faces
    shift_max_points: int = 2000  # ... of which at most about this many are used
    # where a cell's points end this frame on its side away from the sensor and the next cell
    # there got none (a tread ending in view: a top edge seen from the lower side), range noise
    # has scattered the last points beyond the end: that side of the extent is pulled back
    # toward the sensor by this many point stds (the horizontal part of the ray)
    extent_noise_std: float = 0.7

    @property
    def cells(self) -> int:
        return int(round(self.length_m / self.resolution_m))


@dataclass
class MapUpdateStats:
    points_in: int = 0
    points_used: int = 0
    cells_updated: int = 0
    outlier_cells: int = 0
    drift_m: float = 0.0
    nonfinite_points: int = 0
    face_points: int = 0
    # horizontal offset of this frame's vertical faces from the map's (median over the points,
    # x and y; 0 where too few): the odometry's horizontal drift, seen at stair risers
    shift_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    shift_points: int = 0


@dataclass
class ElevationMap:
    cfg: ElevationMapConfig = field(default_factory=ElevationMapConfig)

    def __post_init__(self) -> None:
        n = self.cfg.cells
        self.n = n
        self.res = self.cfg.resolution_m
        self.elevation = np.zeros((n, n), dtype=np.float64)
        self.variance = np.full((n, n), np.inf)
        self.time = np.full((n, n), -np.inf)
        # vertical-face points per cell (decayed count and xy sums): where in the cell the edge is
        self.face_n = np.zeros((n, n))
        self.face_x = np.zeros((n, n))
        self.face_y = np.zeros((n, n))
        # fused points' extent in cell units (0..1): u0, u1 along x, v0, v1 along y; NaN: none
        self.bounds = np.full((4, n, n), np.nan)
        self.prior = np.zeros((n, n))  # 1.0: seeded, not measured since (float: it shifts like the other layers)
        self.centre = np.zeros(2, dtype=np.int64)  # world cell index of the map centre
        self.t_last: float | None = None
        self._track: deque[tuple[float, np.ndarray]] = deque()  # (t, sensor) over the last still_window_s
        self.drift_total_m = 0.0
        self._drift_from: np.ndarray | None = None  # sensor position at the last compensation
        self.frames = 0

    # --- geometry -----------------------------------------------------------------
    @property
    def origin(self) -> np.ndarray:
        """Map-frame xy of the corner of cell (0, 0)."""
        return (self.centre - self.n // 2) * self.res

    @property
    def valid(self) -> np.ndarray:
        return self.variance <= self.cfg.max_variance

    @property
    def assumed(self) -> np.ndarray:
        """Valid cells that hold only a seeded prior: no measurement has confirmed them."""
        return (self.prior > 0.5) & self.valid

    def move_to(self, xy: np.ndarray) -> None:
        """Re-centre on xy by whole cells; cells that leave the map are forgotten."""
        c = np.floor(np.asarray(xy, dtype=float) / self.res).astype(np.int64)
        d = c - self.centre
        if not d.any():
            return
        self.centre = c
        if (np.abs(d) >= self.n).any():  # every cell left: all forgotten, as shifting would
            self.variance[:] = np.inf
            self.time[:] = -np.inf
            self.face_n[:] = self.face_x[:] = self.face_y[:] = 0.0
            self.bounds[:] = np.nan
            self.prior[:] = 0.0
            return
        # each layer moved in place (slicing into a kept-clear copy costs three passes)
        n, a, b = self.n, int(d[0]), int(d[1])
        for layer, empty in ((self.elevation, 0.0), (self.variance, np.inf), (self.time, -np.inf), (self.face_n, 0.0),
                             (self.face_x, 0.0), (self.face_y, 0.0), (self.bounds, np.nan), (self.prior, 0.0)):
            shift_cells(layer.reshape(-1, n * n), n, a, b, empty)

    def seed(self, xy_min: np.ndarray, xy_max: np.ndarray, z: float, variance: float, t: float) -> None:
        """Give the invalid cells inside the rectangle the height z with `variance` (a prior)."""
        n = self.n
        lo = np.clip(np.floor((np.asarray(xy_min) - self.origin) / self.res).astype(int), 0, n)
        hi = np.clip(np.ceil((np.asarray(xy_max) - self.origin) / self.res).astype(int), 0, n)
        region = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
        unseen = ~self.valid[region]
        self.elevation[region][unseen] = z
        self.variance[region][unseen] = variance
        self.time[region][unseen] = t
        self.prior[region][unseen] = 1.0

    # --- update --------------------------------------------------------------------
    def age(self, t: float, sensor: np.ndarray) -> None:
        """Variance grows with time while the sensor moves; cells beyond max_variance become invalid."""
        c, track = self.cfg, self._track
        track.append((t, np.array(sensor, dtype=np.float64)))
        while len(track) > 1 and track[1][0] <= t - c.still_window_s:
            track.popleft()
        moving = float(np.linalg.norm(track[-1][1] - track[0][1])) >= c.still_distance_m
        if moving and self.t_last is not None and t > self.t_last:
            self.variance += c.time_variance * (t - self.t_last)
        self.t_last = t if self.t_last is None else max(self.t_last, t)

    def update(self, points_m: np.ndarray, sensor_m: np.ndarray, t: float) -> MapUpdateStats:
        """Fuse one frame of points (map frame, n x 3) seen from sensor_m at time t (s)."""
        c = self.cfg
        st = MapUpdateStats(points_in=len(points_m))
        sensor = np.asarray(sensor_m, dtype=np.float64).reshape(3)
        self.age(t, sensor)
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        o = self.origin
        buf, cell, kept, st.nonfinite_points = select_points(
            pts, sensor, o[0], o[1], self.res, self.n, c.min_range_m, c.min_xy_distance_m ** 2,
            -c.ground_below_sensor_m, c.noise_const_m, c.noise_per_m)
        if kept == 0:
            return st
        x, y, z, u, v, vp = buf[:, :kept]
        cell = cell[:kept]
        nn = self.n * self.n
        # points on vertical faces (stair risers) are not the cell's surface: a cell whose points
        # span more than vertical_spread keeps only those near its lowest and highest (the treads)
        face, st.face_points = face_points(z, cell, nn, c.vertical_spread_m, c.vertical_band_m)
        if st.face_points:
            self._face_shift(cell, x, y, face, st)
        # the face memory of cells in view fades; out of view it stays
        fade_faces(cell, x, y, face, st.face_points, c.face_decay, self.face_n.ravel(), self.face_x.ravel(),
                   self.face_y.ravel())
        st.points_used = kept - st.face_points
        elev, var = self.elevation.ravel(), self.variance.ravel()

        # this frame's measurement per cell: weighted mean; its variance is the mean's plus the
        # spread of the cell's points (a cell across a stair edge measures a mix, uncertainly)
        idx, zm, vm, has_points = cell_measurements(cell, z, vp, face, nn)

        # drift: the median over confident cells of (measurement - map), loosely gated
        h, vc = elev[idx], var[idx]
        moved = self._drift_from is None or np.linalg.norm(sensor - self._drift_from) >= c.drift_min_motion_m
        if moved:
            conf = (vc <= c.drift_cell_variance) & (np.abs(zm - h) <= c.drift_gate_m)
            if np.count_nonzero(conf) >= c.drift_min_cells:
                st.drift_m = float(np.clip(np.median(zm[conf] - h[conf]), -c.drift_max_m, c.drift_max_m))
                elev += st.drift_m
                h = h + st.drift_m
                self.drift_total_m += st.drift_m
                self._drift_from = sensor.copy()

        # outlier gate per cell on the innovation; a gated cell grows uncertain instead, so a
        # lasting change is taken over once it exceeds max_variance. Invalid cells (too
        # uncertain, never seen) restart from the measurement.
        fused, fresh, st.outlier_cells = fuse_cells(idx, zm, vm, h, vc, elev, var, self.time.ravel(), t,
                                                    c.max_variance, c.mahalanobis ** 2, c.outlier_variance,
                                                    c.min_variance)
        self._extend_bounds(cell, u, v, face, fused, fresh, has_points, sensor)
        self.prior.ravel()[fused] = 0.0
        st.cells_updated = len(fused)
        self.frames += 1
        return st

    def _extend_bounds(self, cell: np.ndarray, u: np.ndarray, v: np.ndarray, face: np.ndarray, fused: np.ndarray,
                       fresh: np.ndarray, has_points: np.ndarray, sensor_m: np.ndarray) -> None:
        """The fused cells' point extent grows by this frame's points (off faces); restarted
        cells take it anew. Per cell, not per point: the far side's pull-back
        (extent_noise_std) uses the ray to the cell's centre, and only where the next cell on
        that side got no points and is not valid (a shadow; inside a surface the points run on
        into it)."""
        c, n = self.cfg, self.n
        s = (sensor_m[:2] - self.origin) / self.res  # the sensor in cell units
        si, sj = (int(np.clip(np.floor(w), 0, n - 1)) for w in s)
        extend_bounds(cell, u, v, face, fused, fresh, has_points, self.elevation.ravel(), self.variance.ravel(),
                      self.bounds.reshape(4, n * n), s[0], s[1], sensor_m[2], si, sj, n, c.max_variance,
                      self.res ** 2, c.extent_noise_std, c.noise_const_m, c.noise_per_m)

    def _face_shift(self, cell: np.ndarray, x: np.ndarray, y: np.ndarray, face: np.ndarray,
                    st: MapUpdateStats) -> None:
        """This frame's face points against the faces the map remembers (pooled 3 x 3, as in
        faces()): a riser seen now a few cm from where earlier frames put it is odometry drift
        (the risers the robot walks onto are in the blind zone by then: their cells keep the
        earlier frames' placement). Along a face the residuals scatter symmetrically."""
        step = max(1, st.face_points // self.cfg.shift_max_points)  # a median of a few thousand is plenty
        res = face_residuals(cell, x, y, face, step, self.face_n.ravel(), self.face_x.ravel(), self.face_y.ravel(),
                             self.n, 3 * self.cfg.face_min_points)
        st.shift_points = len(res)
        if st.shift_points < self.cfg.shift_min_points:
            return
        st.shift_xy = np.median(res, axis=0)

    def faces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells holding a vertical face, and the mean xy of its points there (NaN elsewhere)."""
        mask = self.face_n >= self.cfg.face_min_points
        # pooled over the 3 x 3 cells around: range noise spreads a riser's points over a few
        # cells, and each cell alone would pull the mean toward its own centre
        n_, x_, y_ = (_sum3x3(a) for a in (self.face_n, self.face_x, self.face_y))
        with np.errstate(invalid="ignore", divide="ignore"):
            fx = np.where(mask, x_ / n_, np.nan)
            fy = np.where(mask, y_ / n_, np.nan)
        return mask, fx, fy

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        return np.floor((np.asarray(xy) - self.origin) / self.res).astype(np.int64)


def _sum3x3(a: np.ndarray) -> np.ndarray:
    """Sum over each cell's 3 x 3 neighbourhood (zero beyond the map); in place of np.pad and
    nine slices, which cost three times as much."""
    rows = a.copy()
    rows[..., 1:, :] += a[..., :-1, :]
    rows[..., :-1, :] += a[..., 1:, :]
    out = rows.copy()
    out[..., 1:] += rows[..., :-1]
    out[..., :-1] += rows[..., 1:]
    return out
