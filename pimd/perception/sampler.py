"""The policy's 96 heights from the elevation map, for the base pose at tick time.

Points: the contract's grid (HeightGrid.points(), x-major) in the gravity- and yaw-aligned
base frame; the map is gravity aligned, so a point's map xy is the base xy plus the grid
offset rotated by the base yaw. The value is the cell's terrain z in the map frame; the
sample also carries the base z in that frame, so `HeightGrid.encode(z, base_z)` gives z
relative to the base link with the contract's offset, scale and clip.

Cells cut by a stair edge (vertical-face points in them) carry the edge line and the levels
on both sides (`edge_split`): a sample there takes the level of its side. A sample outside
the extent of the points its cell holds takes the neighbouring cell on that side: the cell on
a stair's top edge, seen from above, holds points only up to the edge (the riser below faces
away), and the rest of it belongs to the level beyond.

Holes are filled on the producer side (`fill_holes`, once per map update, never in the tick)
by a configurable rule: the nearest measured cell (exact Euclidean, within a radius), or the
minimum / maximum of the measured cells in a neighbourhood (falling back to the nearest).
A sample that still finds nothing takes the median of the others, or the nominal ground
(base z + offset) when none has a value; valid_fraction counts the samples whose own cell
was measured."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pimd.contract import HeightGrid
from pimd.heights import HeightSample
from pimd.perception.snapshot import D, ELEV, HI, LO, MEAS, NX, NY, U0, U1, V0, V1, MapSnapshot

_BIG = 1 << 20


@dataclass(frozen=True)
class FillConfig:
    # min by default: holes are mostly occlusion shadows (behind stair edges going down), and
    # what a ray could not see lies below the surface that hid it
    rule: Literal["nearest", "min", "max"] = "min"
    radius_m: float = 1.5  # nearest: farthest measured cell used
    neighbourhood_m: float = 0.2  # min / max: half-width of the square neighbourhood
    window_m: float = 2.4  # only the square of this side around the base is filled (the sampler's reach)


@dataclass(frozen=True)
class SamplerConfig:
    max_extrapolation_s: float = 0.1  # pose propagated from its stamp to the tick by at most this
    pose_timeout_s: float = 0.1  # an older pose makes the sample invalid (valid_fraction 0)


def nearest_fill(elev: np.ndarray, measured: np.ndarray, radius_cells: int,
                 rows: slice, cols: slice) -> np.ndarray:
    """Each cell of elev[rows, cols] set to its nearest measured cell's value (exact
    Euclidean distance, seeds anywhere in the map), NaN beyond radius_cells. Separable: the
    nearest measured column per row first, then a minimum over row offsets."""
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
    return out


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


def fill_holes(elevation: np.ndarray, measured: np.ndarray, centre_cell: tuple[int, int], cfg: FillConfig,
               resolution: float) -> np.ndarray:
    """The map as float32 with measured cells as they are and holes filled in the window
    around centre_cell; cells outside the window and holes nothing fills are NaN."""
    n0, n1 = elevation.shape
    half = int(math.ceil(cfg.window_m / 2 / resolution))
    ci, cj = centre_cell
    rows = slice(max(0, ci - half), max(min(n0, ci + half), max(0, ci - half)))
    cols = slice(max(0, cj - half), max(min(n1, cj + half), max(0, cj - half)))
    out = np.full((n0, n1), np.nan, dtype=np.float32)
    if rows.stop <= rows.start or cols.stop <= cols.start or not measured.any():
        return out
    win_e = elevation[rows, cols]
    win_m = measured[rows, cols]
    filled = np.where(win_m, win_e, np.nan).astype(np.float32)
    holes = ~win_m
    if holes.any() and cfg.rule in ("min", "max"):
        op = np.minimum if cfg.rule == "min" else np.maximum
        fill = np.inf if cfg.rule == "min" else -np.inf
        w = max(1, int(round(cfg.neighbourhood_m / resolution)))
        red = _box_reduce(np.where(win_m, win_e, fill), w, op)
        use = holes & np.isfinite(red)
        filled[use] = red[use]
        holes &= ~use
    if holes.any():
        near = nearest_fill(elevation, measured, max(1, int(cfg.radius_m / resolution)), rows, cols)
        filled[holes] = near[holes]
    out[rows, cols] = filled
    return out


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
    """`sample(snapshot, now)` -> HeightSample for the pose propagated to `now`."""

    def __init__(self, grid: HeightGrid, cfg: SamplerConfig | None = None):
        self.grid = grid
        self.cfg = cfg or SamplerConfig()
        self.pts = grid.points()  # (n, 2)
        self.n = len(self.pts)
        self.nominal = np.zeros(self.n)
        self._rot = np.zeros((2, 2))
        self.extent_margin = 0.1  # cell units: how far beyond its cell's points a sample still takes that cell
        self._last: tuple[float, float, float, float] | None = None  # t, x, y, z of the previous sample

    def sample(self, s: MapSnapshot | None, now: float) -> HeightSample:
        # a tick-time path: one gather of the cells' packed records, few numpy calls on 96 rows
        c = self.cfg
        if s is None or not math.isfinite(s.pose_t):
            return HeightSample(z=self.nominal.copy(), base_z=-self.grid.offset, age_s=math.inf, valid_fraction=0.0)
        dt = min(max(now - s.pose_t, 0.0), c.max_extrapolation_s)
        r, w, v, p = s.r_mb, s.omega_b, s.v_m, s.p_mb
        # yaw after propagating with the gyro: d(yaw)/dt = z row of R applied to omega
        yaw = math.atan2(r[1, 0], r[0, 0]) + float(r[2, 0] * w[0] + r[2, 1] * w[1] + r[2, 2] * w[2]) * dt
        px, py, pz = float(p[0] + v[0] * dt), float(p[1] + v[1] * dt), float(p[2] + v[2] * dt)
        cy, sy = math.cos(yaw), math.sin(yaw)
        inv = 1.0 / s.resolution
        # cell coordinates of the points, straight from the rotation: (pts R^T + pos - origin) / res
        self._rot[0, 0] = self._rot[1, 1] = cy * inv
        self._rot[0, 1], self._rot[1, 0] = sy * inv, -sy * inv
        cij = self.pts @ self._rot
        cij += ((px - s.origin[0]) * inv, (py - s.origin[1]) * inv)
        fl = np.floor(cij)
        frac = cij - fl  # where in its cell each point lies (0..1)
        ij = fl.astype(np.intp)
        n = s.elevation.shape[0]
        inside = None if 0 <= ij.min() and ij.max() < n else ((ij >= 0) & (ij < n)).all(axis=1)
        if inside is not None:  # part of the grid off the map (a fresh map, a far jump)
            ij = np.clip(ij, 0, n - 1)
        rec = s.cells if s.cells is not None else s.stack()
        flat = ij @ (n, 1)
        cell = rec[flat]
        # a point beyond the extent of the points its cell holds (the cell on a stair's top edge
        # seen from above holds them only up to the edge) takes the neighbour on that side
        m = self.extent_margin
        with np.errstate(invalid="ignore"):
            di = (frac[:, 0] > cell[:, U1] + m).view(np.int8) - (frac[:, 0] < cell[:, U0] - m).view(np.int8)
            dj = (frac[:, 1] > cell[:, V1] + m).view(np.int8) - (frac[:, 1] < cell[:, V0] - m).view(np.int8)
        step = di.astype(np.intp) * n + dj
        if np.count_nonzero(step):
            other = rec[np.clip(flat + step, 0, n * n - 1)]
            take = (step != 0) & (other[:, ELEV] == other[:, ELEV])  # a neighbour with a height
            cell = np.where(take[:, None], other, cell)
        z = cell[:, ELEV].astype(np.float64)
        measured = cell[:, MEAS] > 0.5
        nx = cell[:, NX]
        if inside is not None:
            z[~inside] = np.nan
            measured &= inside
            nx = np.where(inside, nx, np.nan)
        cut = nx == nx  # not NaN: samples in cells across a stair edge take the level of their side
        if np.count_nonzero(cut):
            e = cell[cut]
            xy = cij[cut] * s.resolution + s.origin
            side = xy[:, 0] * e[:, NX] + xy[:, 1] * e[:, NY] - e[:, D]
            z[cut] = np.where(side > 0, e[:, HI], e[:, LO])
        hole = z != z
        if np.count_nonzero(hole):
            z[hole] = np.median(z[~hole]) if not hole.all() else pz + self.grid.offset
        age = now - min(s.map_t, s.pose_t)
        valid = np.count_nonzero(measured) / self.n
        if now - s.pose_t > c.pose_timeout_s:
            valid = 0.0
        # a jump: the pose moved more than its velocity explains since the previous sample
        # (a LiDAR correction, an odometry failure)
        jump = 0.0
        if self._last is not None and now >= self._last[0]:
            t0, x0, y0, z0 = self._last
            d = now - t0
            jump = math.sqrt((px - x0 - v[0] * d) ** 2 + (py - y0 - v[1] * d) ** 2 + (pz - z0 - v[2] * d) ** 2)
        self._last = (now, px, py, pz)
        return HeightSample(z=z, base_z=pz, age_s=age, valid_fraction=float(valid), pose_jump_m=jump)
