"""Where the LiDAR is on the robot: its pose in the base frame through the measured joint
angles (forward kinematics of the robot config's MuJoCo model). The mount body may sit behind
joints (GR-1: waist and head; H1: torso) that move during stand-up and walking, so a fixed
extrinsic at the default pose would put the base in the wrong place."""
from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from pimd.errors import ConfigError
from pimd.perception.geometry import inv_pose, pose, rot_rpy
from pimd.robot_config import RobotConfig


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def geom_corners(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """The 8 corners of geom g's bounding box in the world (after mj_kinematics), (8, 3)."""
    c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
    return data.geom_xpos[g] + (c + _CORNERS * h) @ data.geom_xmat[g].reshape(3, 3).T


def sole_geom(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> int:
    """The foot body's geom that reaches lowest at the pose in data: its sole."""
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body]
    if not geoms:
        raise ConfigError(f"model body {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)}: no geoms (no sole)")
    return min(geoms, key=lambda g: geom_corners(model, data, g)[:, 2].min())


class MountKinematics:
    """`base_from_sensor(q)`: the sensor pose in the base frame (4x4) for the joint positions
    `q` in the order of `joint_names` (the driver's; default the robot config's; None: the
    default pose). A few microseconds. `soles()` after it: where the feet's soles are in
    the base frame for the same q (for anchoring the map on the feet)."""

    def __init__(self, robot: RobotConfig, joint_names: Sequence[str] | None = None):
        if robot.lidar is None:
            raise ConfigError(f"{robot.source}: robot config has no 'lidar' mount")
        self.model = mujoco.MjModel.from_xml_path(str(robot.model_path))
        self.data = mujoco.MjData(self.model)
        self.base = self._body(robot, robot.model.base_body)
        self.mount_body = self._body(robot, robot.lidar.body)
        self.mount = pose(rot_rpy(*robot.lidar.rpy), np.asarray(robot.lidar.pos, dtype=float))
        # the config's joints that the model has (indices into q, qpos addresses)
        names = tuple(joint_names) if joint_names is not None else robot.joint_names
        unknown = [n for n in names if n not in robot.default_pose]
        if unknown:
            raise ConfigError(f"{robot.source}: joint '{unknown[0]}' is not one of the robot config's joints")
        idx, adr = [], []
        for i, name in enumerate(names):
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid >= 0:
                idx.append(i)
                adr.append(self.model.jnt_qposadr[jid])
        self.n_joints = len(names)
        self._idx, self._adr = np.array(idx, dtype=np.intp), np.array(adr, dtype=np.intp)
        self.default_q = np.array([robot.default_pose[n] for n in names], dtype=float)
        self.feet = [self._body(robot, f) for f in robot.model.foot_bodies]
        self.data.qpos[self._adr] = self.default_q[self._idx]
        mujoco.mj_kinematics(self.model, self.data)
        self.sole_geoms = [sole_geom(self.model, self.data, f) for f in self.feet]

    def _body(self, robot: RobotConfig, name: str) -> int:
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise ConfigError(f"{robot.model_path}: model has no body '{name}' (config {robot.source})")
        return bid

    def base_from_sensor(self, q: np.ndarray | None = None) -> np.ndarray:
        q = self.default_q if q is None else np.asarray(q, dtype=float)
        if q.shape != (self.n_joints,):
            raise ValueError(f"joint positions: expected {self.n_joints} values, got shape {q.shape}")
        self.data.qpos[self._adr] = q[self._idx]
        mujoco.mj_kinematics(self.model, self.data)
        d = self.data
        t_wb = pose(d.xmat[self.base].reshape(3, 3), d.xpos[self.base])
        t_wm = pose(d.xmat[self.mount_body].reshape(3, 3), d.xpos[self.mount_body])
        return inv_pose(t_wb) @ t_wm @ self.mount

    def soles(self) -> np.ndarray:
        """(n_feet, 3): each sole's centre under the foot (its box's mean x, y and lowest z) in
        the base frame, for the q of the last base_from_sensor() call."""
        d = self.data
        r_wb, p_wb = d.xmat[self.base].reshape(3, 3), d.xpos[self.base]
        out = np.empty((len(self.sole_geoms), 3))
        for i, g in enumerate(self.sole_geoms):
            c = (geom_corners(self.model, d, g) - p_wb) @ r_wb  # base frame
            out[i] = c[:, 0].mean(), c[:, 1].mean(), c[:, 2].min()
        return out
