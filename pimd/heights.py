"""Sources of the policy's terrain heights. Each sample comes with its age and valid fraction,
which safety watches."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pimd.contract import HeightGrid
from pimd.observation import yaw_of
from pimd.terrain import Terrain
from pimd.tick_kernels import encode_heights


@dataclass
class HeightSample:
    z: np.ndarray  # (n,) terrain z in the world/map frame at the grid points
    base_z: float  # base z in the same frame
    age_s: float
    valid_fraction: float
    pose_jump_m: float = 0.0  # odometry correction larger than the motion explains, since the last sample
    # share of the samples on ground the map assumes but its sensor has not seen: the start-up
    # footprint under a standing robot (counted in valid_fraction too)
    assumed_fraction: float = 0.0
    # the odometry's base velocity, m/s, x and y in the base's heading frame (None: a source without one)
    velocity_xy: tuple[float, float] | None = None


class HeightEncoder:
    """`HeightGrid.encode` with the same float64 arithmetic in the same order, compiled: this runs
    every control tick. Returns a new float32 array (the policy and the recorder keep it) and sets
    `finite` (False also for a wrong number of heights: then all NaN)."""

    def __init__(self, grid: HeightGrid):
        self.n, self.offset, self.clip, self.scale = grid.size, float(grid.offset), float(grid.clip), float(grid.scale)
        self.finite = True  # the last call's heights (and base z) are all finite

    def __call__(self, terrain_z: np.ndarray, base_z: float) -> np.ndarray:
        out = np.empty(self.n, dtype=np.float32)
        z = terrain_z if terrain_z.dtype in _HEIGHT_DTYPES else np.asarray(terrain_z, dtype=np.float64)
        self.finite = encode_heights(z, float(base_z), self.offset, self.clip, self.scale, out)
        return out


_HEIGHT_DTYPES = (np.dtype(np.float64), np.dtype(np.float32))


class GroundTruthHeights:
    """Exact terrain heights around the emulated robot's true pose (emulation option)."""

    def __init__(self, terrain: Terrain, grid: HeightGrid, pose: Callable[[], tuple[np.ndarray, np.ndarray]]):
        self.terrain = terrain
        self.points = grid.points()
        self.pose = pose
        # (3, n) rows px, py, 1: one (2, 3) @ (3, n) product yaws and places the whole grid
        self._grid = np.vstack([self.points.T, np.ones(len(self.points))])
        self._floor = np.zeros(len(self.points))
        self._floor.flags.writeable = False  # every flat-terrain sample shares it

    def stats(self) -> dict:
        return {"source": "ground-truth"}

    def sample(self) -> HeightSample:
        pos, quat = self.pose()
        if not self.terrain.boxes:  # the bare floor: z = 0 wherever the grid lies
            return HeightSample(z=self._floor, base_z=float(pos[2]), age_s=0.0, valid_fraction=1.0)
        yaw = yaw_of(quat)
        c, s = math.cos(yaw), math.sin(yaw)
        x0, y0 = float(pos[0]), float(pos[1])
        x, y = np.array(((c, -s, x0), (s, c, y0))) @ self._grid
        return HeightSample(z=self.terrain.heights_at(x, y), base_z=float(pos[2]), age_s=0.0, valid_fraction=1.0)
