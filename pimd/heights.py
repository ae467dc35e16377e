"""Sources of the policy's terrain heights. Each sample comes with its age and valid fraction,
which safety watches."""
from __future__ import annotations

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

    def sample(self) -> HeightSample:
        pos, quat = self.pose()
        yaw = yaw_of(quat)
        c, s = np.cos(yaw), np.sin(yaw)
        px, py = self.points[:, 0], self.points[:, 1]
        x = pos[0] + c * px - s * py
        y = pos[1] + s * px + c * py
        return HeightSample(z=self.terrain.height(x, y), base_z=float(pos[2]), age_s=0.0, valid_fraction=1.0)
