"""Terrain tiles for the curriculum and the height map the policy's heights are read from.

One compiled world holds a grid of 8 m tiles: columns are terrain kinds, rows difficulty levels
(legged_gym's layout). Every tile is built of static boxes around its centre, so whatever
direction a command sends the robot it meets the feature: pyramid slopes up and down, pyramid
stairs up (a pit to climb out of) and down, a raised ring platform, and a gap ring. Heights come
from a raster filled from the same boxes (top surface, exact up to the cell size)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from pimd.errors import ConfigError
from pimd.tick_kernels import _compile

_T = numba.types

KINDS = ("flat", "slope_up", "slope_down", "stairs_up", "stairs_down", "platform", "gap")


@dataclass(frozen=True)
class TileBox:
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0  # about z, applied after pitch
    pitch: float = 0.0  # about y: a positive pitch lowers the box's +x end

    def rotation(self) -> np.ndarray:
        cy, sy, cp, sp = math.cos(self.yaw), math.sin(self.yaw), math.cos(self.pitch), math.sin(self.pitch)
        rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        return rz @ ry


@dataclass(frozen=True)
class TileParams:
    """Difficulty d in [0, 1] maps linearly onto each kind's feature size."""

    size: float = 8.0
    centre_half: float = 1.0  # flat area around the spawn point
    slope_deg: tuple[float, float] = (0.0, 25.0)
    stair_rise: tuple[float, float] = (0.05, 0.23)  # 15 cm at d = 0.55
    stair_tread: float = 0.30
    platform_height: tuple[float, float] = (0.05, 0.40)
    gap_width: tuple[float, float] = (0.10, 0.60)
    gap_depth: float = 0.6

    def at(self, pair: tuple[float, float], d: float) -> float:
        return pair[0] + (pair[1] - pair[0]) * d


def _ring(inner: float, outer: float, z0: float, z1: float, cx: float, cy: float) -> list[TileBox]:
    """A square ring |x|, |y| in [inner, outer] between heights z0 and z1, as four boxes."""
    w, hz, zc = (outer - inner) / 2, (z1 - z0) / 2, (z0 + z1) / 2
    m = (inner + outer) / 2
    return [TileBox((cx + m, cy, zc), (w, outer, hz)), TileBox((cx - m, cy, zc), (w, outer, hz)),
            TileBox((cx, cy + m, zc), (inner, w, hz)), TileBox((cx, cy - m, zc), (inner, w, hz))]


def _slope_faces(a: float, half: float, angle: float, up: bool, cx: float, cy: float) -> list[TileBox]:
    """Four planar faces from the centre square (half-size a) out to the tile edge: rising
    outward (up: the robot starts in a pit) or falling from a plateau of the same height."""
    t, thick = math.tan(angle), 0.1
    run = half - a
    height = run * t
    xm = a + run / 2
    z_mid = height / 2
    pitch = -angle if up else angle
    n = (math.sin(pitch), 0.0, math.cos(pitch))  # top normal of the +x face
    hx = run / (2 * math.cos(angle)) + 0.05
    boxes = []
    for k in range(4):
        yaw = k * math.pi / 2
        c, s = math.cos(yaw), math.sin(yaw)
        px, pz = xm - thick * n[0], z_mid - thick * n[2]
        boxes.append(TileBox((cx + c * px, cy + s * px, pz), (hx, half, thick), yaw=yaw, pitch=pitch))
    if not up:
        boxes.append(TileBox((cx, cy, height / 2), (a, a, height / 2)))
    return boxes


def tile_boxes(kind: str, d: float, p: TileParams, cx: float, cy: float) -> tuple[list[TileBox], float]:
    """Boxes of one tile centred at (cx, cy) and the ground height at its centre."""
    half, a = p.size / 2, p.centre_half
    if kind == "flat":
        return [], 0.0
    if kind in ("slope_up", "slope_down"):
        angle = math.radians(p.at(p.slope_deg, d))
        if angle < 1e-3:
            return [], 0.0
        up = kind == "slope_up"
        return _slope_faces(a, half, angle, up, cx, cy), 0.0 if up else (half - a) * math.tan(angle)
    if kind == "stairs_up":
        rise, n = p.at(p.stair_rise, d), int((half - a) / p.stair_tread)
        boxes = []
        for k in range(1, n + 1):
            boxes += _ring(a + (k - 1) * p.stair_tread, a + k * p.stair_tread, 0.0, k * rise, cx, cy)
        return boxes, 0.0
    if kind == "stairs_down":
        rise, n = p.at(p.stair_rise, d), int((half - a) / p.stair_tread)
        boxes = []
        for k in range(n):
            h = a + (n - 1 - k) * p.stair_tread
            boxes.append(TileBox((cx, cy, (k + 1) * rise / 2), (h, h, (k + 1) * rise / 2)))
        return boxes, n * rise
    if kind == "platform":
        return _ring(a + 0.2, a + 1.4, 0.0, p.at(p.platform_height, d), cx, cy), 0.0
    if kind == "gap":
        w, z = p.at(p.gap_width, d), p.gap_depth
        return [TileBox((cx, cy, z / 2), (a, a, z / 2))] + _ring(a + w, half, 0.0, z, cx, cy), z
    raise ConfigError(f"unknown terrain kind '{kind}' (known: {', '.join(KINDS)})")


@numba.njit(inline="always")
def _cell(x, y, data, x0, y0, res):
    nx, ny = data.shape
    fi = np.floor((x - x0) / res)
    fj = np.floor((y - y0) / res)
    inside = 0 <= fi < nx and 0 <= fj < ny  # compared as floats: NaN and huge values fall outside
    return data[int(fi), int(fj)] if inside else np.float32(0.0)


@_compile(_T.void(_T.float64[::1], _T.float64[::1], _T.Array(_T.float32, 2, "C", readonly=True),
                  _T.float64, _T.float64, _T.float64, _T.float32[::1]))
def _lookup(x, y, data, x0, y0, res, z):
    """z[p] = data[floor((x - x0) / res), floor((y - y0) / res)], 0 off the raster: the env reads
    ~60k points a step, and numpy's ten passes over them cost about 6x this one (0.40 vs 0.06-0.07 ms
    for 12,288 points)."""
    for p in range(x.shape[0]):
        z[p] = _cell(x[p], y[p], data, x0, y0, res)


_F64 = _T.float64[::1]  # contiguous float64 vectors


@_compile(_T.void(_F64, _F64, _F64, _F64, _F64, _F64, _F64, _F64, _F64,
                  _T.Array(_T.float32, 2, "C", readonly=True), _T.float64, _T.float64, _T.float64, _T.float32[:, ::1]))
def _lookup_grid(bx, by, c, s, px, py, ox, oy, r, data, x0, y0, res, z):
    """z[n, p]: the height at grid point p shifted by (ox[n], oy[n]) and turned by yaw (c, s) about base n,
    the max over that point and its 4 neighbours at radius r[n] when r[n] > 0 (numpy's arithmetic and
    order, so the same floats): the env's height sampling in one pass, not ~20 numpy passes."""
    for n in range(bx.shape[0]):
        for p in range(px.shape[0]):
            qx, qy = px[p] + ox[n], py[p] + oy[n]
            x = bx[n] + c[n] * qx - s[n] * qy
            y = by[n] + s[n] * qx + c[n] * qy
            h = _cell(x, y, data, x0, y0, res)
            if r[n] > 0:
                h = max(h, _cell(x + r[n], y, data, x0, y0, res), _cell(x - r[n], y, data, x0, y0, res),
                        _cell(x, y + r[n], data, x0, y0, res), _cell(x, y - r[n], data, x0, y0, res))
            z[n, p] = h


class HeightMap:
    """Terrain top surface on a raster (nearest cell); 0 (the floor) outside it."""

    def __init__(self, origin: tuple[float, float], resolution: float, data: np.ndarray):
        self.x0, self.y0 = origin
        self.res = resolution
        self.data = np.ascontiguousarray(data, dtype=np.float32)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """float32 heights at points x, y (arrays of one shape)."""
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if x.shape != y.shape:
            raise ValueError(f"height lookup: x has shape {x.shape}, y {y.shape}")
        z = np.empty(x.shape, dtype=np.float32)
        _lookup(np.ascontiguousarray(x).reshape(-1), np.ascontiguousarray(y).reshape(-1), self.data, self.x0, self.y0,
                float(self.res), z.reshape(-1))
        return z

    def around(self, base_xy: np.ndarray, yaw: np.ndarray, points: np.ndarray, offset: np.ndarray | None = None,
               radius: np.ndarray | None = None) -> np.ndarray:
        """(N, P) float32 heights at `points` (P, 2) in each base's yaw frame, shifted by `offset` (N, 2),
        each the max over the point and its 4 neighbours at `radius` (N,) where that is > 0."""
        n = len(yaw)
        zeros = np.zeros(n)
        off = zeros[:, None].repeat(2, 1) if offset is None else np.asarray(offset, dtype=np.float64)
        f = np.ascontiguousarray
        z = np.empty((n, len(points)), dtype=np.float32)
        _lookup_grid(f(base_xy[:, 0], dtype=np.float64), f(base_xy[:, 1], dtype=np.float64), np.cos(yaw), np.sin(yaw),
                     f(points[:, 0], dtype=np.float64), f(points[:, 1], dtype=np.float64), f(off[:, 0]), f(off[:, 1]),
                     zeros if radius is None else f(radius, dtype=np.float64), self.data, self.x0, self.y0,
                     float(self.res), z)
        return z

    def fill(self, box: TileBox) -> None:
        """Raise the raster to the box's top surface where a vertical ray hits it."""
        r = box.rotation()
        h = np.asarray(box.half)
        c = np.asarray(box.center)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h @ r.T + c
        nx, ny = self.data.shape
        i0 = max(int(math.floor((corners[:, 0].min() - self.x0) / self.res)), 0)
        i1 = min(int(math.ceil((corners[:, 0].max() - self.x0) / self.res)), nx)
        j0 = max(int(math.floor((corners[:, 1].min() - self.y0) / self.res)), 0)
        j1 = min(int(math.ceil((corners[:, 1].max() - self.y0) / self.res)), ny)
        if i0 >= i1 or j0 >= j1:
            return
        view = self.data[i0:i1, j0:j1]
        if box.pitch == 0.0 and box.yaw == 0.0:  # axis-aligned: the cells whose centres it covers
            xs = self.x0 + (np.arange(i0, i1) + 0.5) * self.res
            ys = self.y0 + (np.arange(j0, j1) + 0.5) * self.res
            mx = np.abs(xs - c[0]) <= h[0]
            my = np.abs(ys - c[1]) <= h[1]
            top = np.float32(c[2] + h[2])
            sub = view[np.ix_(mx, my)]
            view[np.ix_(mx, my)] = np.maximum(sub, top)
            return
        xs = self.x0 + (np.arange(i0, i1) + 0.5) * self.res
        ys = self.y0 + (np.arange(j0, j1) + 0.5) * self.res
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        ztop = c[2] + np.abs(corners[:, 2] - c[2]).max() + 1.0
        o = np.stack([gx - c[0], gy - c[1], np.full_like(gx, ztop - c[2])], axis=-1) @ r  # box frame
        dl = np.array([0.0, 0.0, -1.0]) @ r
        tmin = np.full(gx.shape, -np.inf)
        tmax = np.full(gx.shape, np.inf)
        for i in range(3):
            if abs(dl[i]) < 1e-12:
                outside = np.abs(o[..., i]) > h[i]
                tmin = np.where(outside, np.inf, tmin)
                continue
            t1, t2 = (-h[i] - o[..., i]) / dl[i], (h[i] - o[..., i]) / dl[i]
            tmin = np.maximum(tmin, np.minimum(t1, t2))
            tmax = np.minimum(tmax, np.maximum(t1, t2))
        hit = (tmin <= tmax) & np.isfinite(tmin)
        z = np.where(hit, ztop - tmin, -np.inf).astype(np.float32)
        np.maximum(view, z, out=view)


@dataclass
class TerrainWorld:
    """The tiles of one training world, their boxes, spawn heights and the height map."""

    mode: str  # "flat" | "curriculum"
    kinds: tuple[str, ...]
    levels: int
    params: TileParams
    boxes: list[TileBox]
    centre_height: np.ndarray  # (levels, kinds) ground z at each tile's centre
    heightmap: HeightMap

    def tile_centre(self, level: np.ndarray, kind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.mode == "flat":
            return np.zeros(np.shape(level)), np.zeros(np.shape(level))
        s = self.params.size
        return (np.asarray(kind) + 0.5) * s, (np.asarray(level) + 0.5) * s


def build_terrain_world(mode: str, levels: int = 10, kinds: tuple[str, ...] = KINDS,
                        params: TileParams | None = None, resolution: float = 0.02) -> TerrainWorld:
    p = params or TileParams()
    if mode == "flat":
        return TerrainWorld("flat", ("flat",), 1, p, [], np.zeros((1, 1)), HeightMap((0.0, 0.0), 1.0, np.zeros((1, 1))))
    if mode != "curriculum":
        raise ConfigError(f"unknown terrain mode '{mode}' (known: flat, curriculum)")
    if levels < 1:
        raise ConfigError(f"terrain levels must be at least 1, got {levels}")
    for k in kinds:
        if k not in KINDS:
            raise ConfigError(f"unknown terrain kind '{k}' (known: {', '.join(KINDS)})")
    nx, ny = int(round(len(kinds) * p.size / resolution)), int(round(levels * p.size / resolution))
    hm = HeightMap((0.0, 0.0), resolution, np.zeros((nx, ny), dtype=np.float32))
    boxes: list[TileBox] = []
    centre = np.zeros((levels, len(kinds)))
    for lv in range(levels):
        d = lv / max(levels - 1, 1)
        for ki, kind in enumerate(kinds):
            cx, cy = (ki + 0.5) * p.size, (lv + 0.5) * p.size
            bs, z = tile_boxes(kind, d, p, cx, cy)
            boxes += bs
            centre[lv, ki] = z
            for b in bs:
                hm.fill(b)
    return TerrainWorld("curriculum", tuple(kinds), levels, p, boxes, centre, hm)
