"""Base height above the lowest foot from joint angles and the IMU orientation (forward
kinematics on the robot's own model): what the daemon knows of its height without odometry."""
from __future__ import annotations

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import load_spec
from pimd.errors import ConfigError
from pimd.robot_config import RobotConfig


class BaseHeight:
    def __init__(self, robot: RobotConfig, hardware: tuple[str, ...]):
        self.model = load_spec(robot.model_path).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        adr = []
        for j in hardware:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            if jid < 0:
                raise ConfigError(f"{robot.model_path}: model has no joint '{j}'")
            adr.append(m.jnt_qposadr[jid])
        self.qadr = np.array(adr)
        feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot.model.foot_bodies]
        # Box soles only: their 8 corners bound the foot from below.
        self.geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in feet
                               and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX])
        if len(self.geoms) == 0:
            raise ConfigError(f"{robot.model_path}: no box sole geoms on the foot bodies {robot.model.foot_bodies}")
        self.half = m.geom_size[self.geoms].copy()  # (g, 3) box half sizes

    def __call__(self, q: np.ndarray, quat_wxyz: np.ndarray) -> float:
        d = self.data
        d.qpos[3:7] = quat_wxyz
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, d)
        # lowest corner of a box: centre z minus |world z of each box axis| . half sizes
        z = d.geom_xpos[self.geoms, 2] - (np.abs(d.geom_xmat[self.geoms, 6:9]) * self.half).sum(axis=1)
        return float(d.qpos[2] - z.min())
