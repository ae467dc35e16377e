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


@dataclass
class HeightSample:
    z: np.ndarray  # (n,) terrain z in the world/map frame at the grid points
    base_z: float  # base z in the same frame
    age_s: float
    valid_fraction: float
    pose_jump_m: float = 0.0  # odometry correction larger than the motion explains, since the last sample


class HeightEncoder:
    """`HeightGrid.encode` with the same float64 arithmetic in the same order, in a reused scratch
    buffer with the bounds as arrays (cheaper ufunc calls): this runs every control tick."""

    def __init__(self, grid: HeightGrid):
        n = grid.size
        self.offset = grid.offset
        self._rel = np.empty(n)
        self._low, self._high = np.full(n, -grid.clip), np.full(n, grid.clip)
        self._scale = np.full(n, grid.scale)

    def __call__(self, terrain_z: np.ndarray, base_z: float) -> np.ndarray:
        rel = np.subtract(terrain_z, np.float64(base_z), out=self._rel)  # a float64 scalar: in float64 for float32 z too
        rel -= self.offset
        np.maximum(rel, self._low, out=rel)
        np.minimum(rel, self._high, out=rel)
        return np.multiply(rel, self._scale, out=np.empty(rel.shape[0], dtype=np.float32))


class GroundTruthHeights:
    """Exact terrain heights around the emulated robot's true pose (emulation option)."""

    def __init__(self, terrain: Terrain, grid: HeightGrid, pose: Callable[[], tuple[np.ndarray, np.ndarray]]):
        self.terrain = terrain
        self.points = grid.points()
        self.pose = pose
        # (3, n) rows px, py, 1: one (2, 3) @ (3, n) product yaws and places the whole grid
        self._grid = np.vstack([self.points.T, np.ones(len(self.points))])

    def sample(self) -> HeightSample:
        pos, quat = self.pose()
        if not self.terrain.boxes:  # the bare floor: z = 0 wherever the grid lies
            return HeightSample(z=np.zeros(len(self.points)), base_z=float(pos[2]), age_s=0.0, valid_fraction=1.0)
        yaw = yaw_of(quat)
        c, s = math.cos(yaw), math.sin(yaw)
        x0, y0 = float(pos[0]), float(pos[1])
        x, y = np.array(((c, -s, x0), (s, c, y0))) @ self._grid
        return HeightSample(z=self.terrain.heights_at(x, y), base_z=float(pos[2]), age_s=0.0, valid_fraction=1.0)
