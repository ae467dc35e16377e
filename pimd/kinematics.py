"""Base height above the lowest foot from joint angles and the IMU orientation (forward
kinematics on the robot's own model): what the daemon knows of its height without odometry."""
from __future__ import annotations

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import load_spec, qpos_addresses
from pimd.errors import ConfigError
from pimd.robot_config import RobotConfig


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
        # Per tick: the sole boxes' world z rows (xmat[6:9]) and centre z as flat indices into
        # views on MjData's buffers; the rest is a few floats per box.
        self._bind_views()
        self._zrow_idx = (self.geoms[:, None] * 9 + np.arange(6, 9)).reshape(-1)
        self._zc_idx = self.geoms * 3 + 2
        self._boxes = tuple(range(len(self.geoms)))
        self._half = self.half.reshape(-1).tolist()
        span = np.arange(self.qadr[0], self.qadr[0] + len(self.qadr))
        self._qslice = slice(int(span[0]), int(span[-1]) + 1) if np.array_equal(self.qadr, span) else None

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
        qpos[3:7] = quat_wxyz
        if self._qslice is not None:
            qpos[self._qslice] = q
        else:
            qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, self.data)
        # lowest corner of a box: centre z minus |world z of each box axis| . half sizes
        r, zc, h = self._xmat.take(self._zrow_idx).tolist(), self._xpos.take(self._zc_idx).tolist(), self._half
        low = min(zc[k] - (abs(r[3 * k]) * h[3 * k] + abs(r[3 * k + 1]) * h[3 * k + 1] + abs(r[3 * k + 2]) * h[3 * k + 2])
                  for k in self._boxes)
        return float(qpos[2]) - low
