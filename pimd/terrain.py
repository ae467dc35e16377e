"""Terrains built from boxes: exact collision shapes for MuJoCo and analytic heights.

Every course starts at the origin with the robot facing +x; the first obstacle is
`start` metres ahead (START, 2 m, by default) and everything spans `width` metres in y. All
boxes stand on the floor plane (z = 0), so a gap's bottom is the floor. Courses that
begin raised (stairs_down, gap) put the robot on a slab: `Terrain.height(0, 0)` is the
ground under the spawn point.

Each course has a goal line x = `Terrain.goal_x` (pimd-eval: a trial succeeds when the base
crosses it): GOAL_BEYOND past the last edge the robot has to get over (the last riser up onto
the landing, the last step down, the platform's far edge, the gap's far side, the top of the
slope); on flat ground FLAT_GOAL ahead of the spawn point.
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pimd.errors import ConfigError

Vec3 = tuple[float, float, float]
BACK = 1.5  # m of raised ground behind the spawn point on courses that begin raised
# m from the spawn point to the first obstacle: a perceptive robot's LiDAR first sees the floor about 1.3 m out, and
# started closer to a riser its first heights rest on the flat start-up prior (bench/perception.py --start-x:
# 0.5 cm RMSE on those ticks from 2 m, 2.7 cm from 1.2 m)
START = 2.0
FLAT_GOAL = 8.0  # m ahead of the spawn point: the flat course's goal line
GOAL_BEYOND = 0.5  # m past a course's last edge: the base over the ground beyond it, both feet off the edge


@dataclass(frozen=True)
class Box:
    """Axis-aligned box, optionally pitched: `pitch` rotates it about +y (right hand),
    so a negative pitch raises its +x end (an upward slope)."""

    center: Vec3
    half_size: Vec3
    pitch: float = 0.0

    def __post_init__(self) -> None:
        if len(self.center) != 3 or len(self.half_size) != 3:
            raise ConfigError(f"Box: center and half_size need 3 values, got {self.center}, {self.half_size}")
        if not all(math.isfinite(v) for v in (*self.center, *self.half_size, self.pitch)):
            raise ConfigError(f"Box: non-finite value in {self}")
        if min(self.half_size) <= 0:
            raise ConfigError(f"Box: half_size must be positive, got {self.half_size}")

    def quat(self) -> tuple[float, float, float, float]:
        """MuJoCo quaternion (w, x, y, z) of the box frame."""
        return (math.cos(self.pitch / 2), 0.0, math.sin(self.pitch / 2), 0.0)

    def xz_corners(self) -> np.ndarray:
        """(4, 2) corners of the box's x-z cross-section, in order around it."""
        hx, _, hz = self.half_size
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        local = np.array([(hx, hz), (-hx, hz), (-hx, -hz), (hx, -hz)])
        x = self.center[0] + c * local[:, 0] + s * local[:, 1]
        z = self.center[2] - s * local[:, 0] + c * local[:, 1]
        return np.stack([x, z], axis=1)


@dataclass(frozen=True)
class Terrain:
    name: str
    boxes: tuple[Box, ...]
    goal_x: float | None = None  # the course's goal line (make_terrain sets it; None: a terrain without one)
    # Non-vertical edges of every box's x-z cross-section: x0, z0, x1, z1, |y| half-width, y centre.
    _edges: np.ndarray = field(init=False, repr=False, compare=False)
    # The same as (1, E) rows for the query (x0, z0, x1 - x0, z1 - z0, half-width, y centre): this
    # runs every control tick for the ground-truth heights.
    _rows: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rows = []
        for b in self.boxes:
            pts = b.xz_corners()
            for i in range(4):
                (x0, z0), (x1, z1) = pts[i], pts[(i + 1) % 4]
                if abs(x1 - x0) > 1e-12:
                    rows.append((x0, z0, x1, z1, b.half_size[1], b.center[1]))
        edges = np.array(rows, dtype=float).reshape(-1, 6)
        object.__setattr__(self, "_edges", edges)
        x0, z0, x1, z1, hy, cy = (edges[:, i].reshape(1, -1) for i in range(6))
        object.__setattr__(self, "_rows", (x0, z0, x1 - x0, z1 - z0, hy, cy))

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Top surface z at the points (x, y) (arrays broadcast): the highest box surface
        above the point, 0.0 on the bare floor."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        return self.heights_at(x.reshape(-1), y.reshape(-1)).reshape(x.shape)

    def heights_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """`height` for 1-d float arrays of one length, without the broadcasting."""
        if not self.boxes:
            return np.zeros(x.shape[0])
        # A vertical line through a convex cross-section meets its boundary at the top and
        # bottom; the top is the highest of the edges that span the line.
        x0, z0, dx, dz, hy, cy = self._rows
        t = (x.reshape(-1, 1) - x0) / dx
        z = z0 + t * dz
        inside = (t >= 0) & (t <= 1) & (np.abs(y.reshape(-1, 1) - cy) <= hy)
        # the floor (0) is the lowest a point can be: it stands in for the edges that miss
        return np.where(inside, z, 0.0).max(axis=1, initial=0.0)


def _check(terrain: str, **values: float) -> None:
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"terrain '{terrain}': parameter '{name}' must be a positive number, got {v!r}")


def _slab(x0: float, x1: float, top: float, width: float) -> Box:
    """A box standing on the floor from x0 to x1, `top` high."""
    return Box(((x0 + x1) / 2, 0.0, top / 2), ((x1 - x0) / 2, width / 2, top / 2))


def _flight(x0: float, z0: float, rise: float, tread: float, n: int, up: bool, width: float) -> list[Box]:
    """n treads of a flight starting at x0 from ground height z0 (going up or down by rise)."""
    sign = 1.0 if up else -1.0
    return [_slab(x0 + i * tread, x0 + (i + 1) * tread, z0 + sign * (i + 1) * rise, width) for i in range(n)]


def _ramp(x0: float, height: float, angle_deg: float, top: float, width: float) -> list[Box]:
    """A slope rising at angle_deg from the floor at x0 to `height`, then a flat top."""
    a = math.radians(angle_deg)
    run = height / math.tan(a)
    hz = 0.1
    # Top face passes through (x0, 0) and (x0 + run, height); the slab's lower corners
    # sit right of x0 (below the floor) and inside the top platform.
    cx = x0 + run / 2 + hz * math.sin(a)
    cz = height / 2 - hz * math.cos(a)
    slope = Box((cx, 0.0, cz), (height / math.sin(a) / 2, width / 2, hz), pitch=-a)
    return [slope, _slab(x0 + run, x0 + run + top, height, width)]


def flat() -> list[Box]:
    return []


def stairs_up(rise: float = 0.15, tread: float = 0.30, steps: int = 8, start: float = START,
              landing: float = 2.0, width: float = 3.0) -> list[Box]:
    """`steps` rises; the last one is the landing."""
    _check("stairs_up", rise=rise, tread=tread, steps=steps, start=start, landing=landing, width=width)
    n = int(steps)
    boxes = _flight(start, 0.0, rise, tread, n - 1, True, width)
    x = start + (n - 1) * tread
    return boxes + [_slab(x, x + landing, n * rise, width)]


def stairs_down(rise: float = 0.15, tread: float = 0.30, steps: int = 8, start: float = START,
                width: float = 3.0) -> list[Box]:
    """The robot starts on the top landing; `steps` drops down to the floor."""
    _check("stairs_down", rise=rise, tread=tread, steps=steps, start=start, width=width)
    n = int(steps)
    return [_slab(-BACK, start, n * rise, width)] + _flight(start, n * rise, rise, tread, n - 1, False, width)


def platform(height: float = 0.4, start: float = START, length: float = 2.0, width: float = 3.0) -> list[Box]:
    _check("platform", height=height, start=start, length=length, width=width)
    return [_slab(start, start + length, height, width)]


def gap(gap: float = 0.3, depth: float = 0.4, start: float = START, length: float = 2.0,
        width: float = 3.0) -> list[Box]:
    """The robot starts on a slab `depth` high; a `gap` wide trench down to the floor, then
    a second slab `length` long."""
    _check("gap", gap=gap, depth=depth, start=start, length=length, width=width)
    return [_slab(-BACK, start, depth, width), _slab(start + gap, start + gap + length, depth, width)]


def slope(angle_deg: float = 15.0, height: float = 0.5, start: float = START, top: float = 2.0,
          width: float = 3.0) -> list[Box]:
    _check("slope", angle_deg=angle_deg, height=height, start=start, top=top, width=width)
    if angle_deg >= 60:
        raise ConfigError(f"terrain 'slope': parameter 'angle_deg' must be below 60, got {angle_deg!r}")
    return _ramp(start, height, angle_deg, top, width)


def mixed(rise: float = 0.15, gap: float = 0.3, width: float = 3.0) -> list[Box]:
    """Six steps up to a landing with a gap across it, six steps down, a 0.4 m platform,
    then a 15 degree slope to a 0.5 m top."""
    _check("mixed", rise=rise, gap=gap, width=width)
    n, tread, x = 6, 0.30, START
    boxes = _flight(x, 0.0, rise, tread, n - 1, True, width)
    x += (n - 1) * tread
    top = n * rise
    boxes += [_slab(x, x + 1.5, top, width), _slab(x + 1.5 + gap, x + 3.0 + gap, top, width)]
    x += 3.0 + gap
    boxes += _flight(x, top, rise, tread, n - 1, False, width)
    x += (n - 1) * tread + 1.0
    boxes += platform(0.4, x, 2.0, width)
    x += 3.0
    return boxes + _ramp(x, 0.5, 15.0, 2.0, width)


_BUILDERS: dict[str, Callable[..., list[Box]]] = {
    f.__name__: f for f in (flat, stairs_up, stairs_down, platform, gap, slope, mixed)
}
TERRAIN_NAMES: tuple[str, ...] = tuple(_BUILDERS)


def _x_range(box: Box) -> tuple[float, float]:
    x = box.xz_corners()[:, 0]
    return float(x.min()), float(x.max())


def _onto_last(boxes: list[Box]) -> float:
    """The course ends on its last box (a landing, the far slab, a slope's top): past its near edge."""
    return _x_range(boxes[-1])[0] + GOAL_BEYOND


def _off_last(boxes: list[Box]) -> float:
    """The course ends with stepping off its last box (the last step down, the platform): past its far edge."""
    return _x_range(boxes[-1])[1] + GOAL_BEYOND


_GOALS: dict[str, Callable[[list[Box]], float]] = {
    "flat": lambda boxes: FLAT_GOAL, "stairs_up": _onto_last, "stairs_down": _off_last, "platform": _off_last,
    "gap": _onto_last, "slope": _onto_last, "mixed": _onto_last,
}


def make_terrain(name: str, **params: float) -> Terrain:
    builder = _BUILDERS.get(name)
    if builder is None:
        raise ConfigError(f"unknown terrain '{name}' (known: {', '.join(TERRAIN_NAMES)})")
    known = list(inspect.signature(builder).parameters)
    for key in params:
        if key not in known:
            raise ConfigError(
                f"terrain '{name}': unknown parameter '{key}' (known: {', '.join(known) or 'none'})"
            )
    if "steps" in params and (not isinstance(params["steps"], int) or params["steps"] < 2):
        raise ConfigError(f"terrain '{name}': parameter 'steps' must be an integer >= 2, got {params['steps']!r}")
    boxes = builder(**params)
    return Terrain(name, tuple(boxes), _GOALS[name](boxes))
