"""Base height above the lowest foot from joint angles and the IMU orientation (forward
kinematics on the robot's own model): what the daemon knows of its height without odometry; and
the base velocity the stance foot implies, against which the LiDAR odometry's is checked."""
from __future__ import annotations

import math

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import load_spec, qpos_addresses
from pimd.errors import ConfigError
from pimd.observation import yaw_of
from pimd.robot_config import RobotConfig
from pimd.tick_kernels import load_qpos, lowest_box_corner


class BaseHeight:
    def __init__(self, robot: RobotConfig, hardware: tuple[str, ...]):
        spec = load_spec(robot.model_path)
        full = spec.compile()
        qpos_addresses(full, hardware, f"{robot.model_path}: model")  # every hardware joint is in the model
        # Only the chains from the base to the feet move the soles: the rest (torso, arms, head)
        # is cut off, which halves mj_kinematics.
        for name in _off_the_leg_chains(full, robot.model.foot_bodies, f"{robot.model_path}: model"):
            spec.delete(spec.body(name))
        self.model = m = spec.compile()
        self.data = mujoco.MjData(m)
        legs = [name for name in (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)
                                  if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE) if name in hardware]
        self.hw_idx = np.array([hardware.index(j) for j in legs], dtype=np.intp)  # legs[k] is hardware[hw_idx[k]]
        self.qadr = qpos_addresses(m, legs, f"{robot.model_path}: model")
        feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot.model.foot_bodies]
        # Box soles only: their 8 corners bound the foot from below.
        self.geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in feet
                               and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX], dtype=np.intp)
        if len(self.geoms) == 0:
            raise ConfigError(f"{robot.model_path}: no box sole geoms on the foot bodies {robot.model.foot_bodies}")
        self.feet = np.array(feet, dtype=np.intp)
        self.base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.model.base_body)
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
        load_qpos(qpos, quat_wxyz, q, self.hw_idx, self.qadr)
        mujoco.mj_kinematics(self.model, self.data)
        return float(qpos[2]) - lowest_box_corner(self._xmat, self._xpos, self.geoms, self._half)


    def foot_offsets(self) -> np.ndarray:
        """(feet, 3): each foot body from the base, in the IMU's world axes, at the last call's pose."""
        xpos = self.data.xpos
        return xpos[self.feet] - xpos[self.base]


class StanceVelocity:
    """The base's horizontal velocity if the stance foot (the lower one) stands still on the ground:
    minus the change of its offset from the base (BaseHeight's kinematics of the measured joints and
    IMU orientation) per tick, in the base's heading frame (x forward, yaw removed), low-passed over
    `tau_s`. `update` once a tick after BaseHeight's call; a tick left out starts it afresh."""

    def __init__(self, height: BaseHeight, period: float, tau_s: float = 0.1):
        self.height, self.period, self.alpha = height, period, min(1.0, period / tau_s)
        self.xy = (0.0, 0.0)
        self._prev: np.ndarray | None = None
        self._tick = -2

    def update(self, quat_wxyz: np.ndarray, tick: int) -> None:
        d = self.height.foot_offsets()
        if tick == self._tick + 1 and self._prev is not None:
            k = int(np.argmin(d[:, 2]))
            vx, vy = (self._prev[k, :2] - d[k, :2]) / self.period
            yaw = yaw_of(quat_wxyz)
            c, s = math.cos(yaw), math.sin(yaw)
            x, y = self.xy
            self.xy = (x + self.alpha * (c * vx + s * vy - x), y + self.alpha * (c * vy - s * vx - y))
        else:
            self.xy = (0.0, 0.0)
        self._prev, self._tick = d.copy(), tick


def _off_the_leg_chains(model: mujoco.MjModel, foot_bodies, where: str) -> list[str]:
    """Bodies that hang directly off a base -> foot chain without being on one."""
    chain = set()
    for foot in foot_bodies:
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, foot)
        if b < 0:
            raise ConfigError(f"{where} has no foot body '{foot}'")
        while b > 0:
            chain.add(b)
            b = model.body_parentid[b]
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, model.nbody)
            if b not in chain and model.body_parentid[b] in chain]
