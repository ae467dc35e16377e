"""A robot moved kinematically along a scripted path (root qpos set each tick, joints at the
default pose, no physics), for perception checks against exact ground truth: it looks like an
Emulator to the simulated Mid-360 (.model, .data, .time, base pose)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import build_world
from pimd.robot_config import RobotConfig
from pimd.terrain import Box, Terrain


@dataclass(frozen=True)
class WalkPath:
    """Straight along +x at `speed` after standing `stand_s`, up to `goal_x`, with a walking
    sway (lateral, vertical, roll, pitch) and a slow heading oscillation; the base keeps its
    nominal height over the terrain averaged over a foot length."""

    speed: float = 0.5
    stand_s: float = 1.0
    goal_x: float = 7.2
    start_x: float = 0.0
    sway: bool = True
    yaw_amp: float = 0.1


class ScriptedRobot:
    def __init__(self, robot: RobotConfig, terrain: Terrain, path: WalkPath = WalkPath(),
                 model: mujoco.MjModel | None = None):
        self.model = model if model is not None else build_world(robot.model_path, terrain)
        self.data = mujoco.MjData(self.model)
        self.terrain = terrain
        self.path = path
        self.height = robot.nominal_base_height
        for name, q in robot.default_pose.items():
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid >= 0:
                self.data.qpos[self.model.jnt_qposadr[jid]] = q
        self.time = 0.0
        self.set_time(0.0)

    def pose_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        p = self.path
        walk = max(0.0, t - p.stand_s)
        x = min(p.start_x + p.speed * walk, p.goal_x)
        s = 1.0 if p.sway and p.start_x < x < p.goal_x else 0.0
        xs = x + np.linspace(-0.15, 0.15, 13)
        support = float(np.mean(self.terrain.height(xs, np.zeros_like(xs))))
        y = 0.04 * math.sin(2 * math.pi * 0.9 * walk) * s
        z = support + self.height + 0.01 * math.sin(2 * math.pi * 1.8 * walk) * s
        roll = 0.03 * math.sin(2 * math.pi * 0.9 * walk) * s
        pitch = 0.02 * math.sin(2 * math.pi * 1.8 * walk) * s
        yaw = p.yaw_amp * math.sin(2 * math.pi * 0.1 * walk)
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        quat = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
        return np.array([x, y, z]), quat

    def set_time(self, t: float) -> None:
        self.time = t
        self.data.qpos[0:3], self.data.qpos[3:7] = self.pose_at(t)
        mujoco.mj_kinematics(self.model, self.data)

    @property
    def base_pos(self) -> np.ndarray:
        return self.data.qpos[0:3].copy()

    @property
    def base_quat(self) -> np.ndarray:
        return self.data.qpos[3:7].copy()


def hall(terrain: Terrain, half_width: float = 2.6, x0: float = -5.0, x1: float = 15.0, height: float = 3.0) -> Terrain:
    """The terrain inside a hall of walls: LiDAR odometry needs structure that a bare floor
    plane and a few boxes do not give (KISS-ICP cannot see motion along them)."""
    t = 0.1
    xc, hx = (x0 + x1) / 2, (x1 - x0) / 2
    walls = (Box((xc, half_width, height / 2), (hx, t, height / 2)), Box((xc, -half_width, height / 2), (hx, t, height / 2)),
             Box((x1 + t, 0.0, height / 2), (t, half_width + t, height / 2)),
             Box((x0 - t, 0.0, height / 2), (t, half_width + t, height / 2)))
    return Terrain(f"{terrain.name}_hall", terrain.boxes + walls)
