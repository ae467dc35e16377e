"""Base height above the lowest foot from joint angles and the IMU orientation (forward
kinematics on the robot's own model): what the daemon knows of its height without odometry."""
from __future__ import annotations

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import load_spec, qpos_addresses
from pimd.errors import ConfigError
from pimd.robot_config import RobotConfig
from pimd.tick_kernels import load_qpos, lowest_box_corner


class BaseHeight:
    def __init__(self, robot: RobotConfig, hardware: tuple[str, ...]):
        self.model = load_spec(robot.model_path).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qadr = qpos_addresses(m, hardware, f"{robot.model_path}: model")
        feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot.model.foot_bodies]
        # Box soles only: their 8 corners bound the foot from below.
        self.geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in feet
                               and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX], dtype=np.intp)
        if len(self.geoms) == 0:
            raise ConfigError(f"{robot.model_path}: no box sole geoms on the foot bodies {robot.model.foot_bodies}")
        self.half = m.geom_size[self.geoms].copy()  # (g, 3) box half sizes
        self._half = self.half.reshape(-1)
        self._bind_views()

    # views on MjData's buffers, fixed for the MjData's lifetime: a copy binds its own
    _VIEWS = ("_qpos", "_xmat", "_xpos")

    def _bind_views(self) -> None:
        d = self.data
        self._qpos, self._xmat, self._xpos = d.qpos, d.geom_xmat.reshape(-1), d.geom_xpos.reshape(-1)

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_views()

    def __call__(self, q: np.ndarray, quat_wxyz: np.ndarray) -> float:
        qpos = self._qpos
        load_qpos(qpos, quat_wxyz, q, self.qadr)
        mujoco.mj_kinematics(self.model, self.data)
        return float(qpos[2]) - lowest_box_corner(self._xmat, self._xpos, self.geoms, self._half)
