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
