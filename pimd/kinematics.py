"""Base height above the lowest foot from joint angles and the IMU orientation (forward
kinematics on the robot's own model): what the daemon knows of its height without odometry; and
the base velocity the stance foot implies, against which the LiDAR odometry's is checked.

A foot is whatever collision geoms its body has (boxes, capsules, spheres, cylinders, meshes:
a vendor's foot needs no box sole), each reduced to support points with a radius: the lowest
point of the geom is the lowest of those points' spheres, exactly for all but the cylinder
(its rims as RIM_POINTS points each: within 0.5 % of its radius)."""
from __future__ import annotations

import math

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import load_spec, qpos_addresses
from pimd.errors import ConfigError
from pimd.observation import yaw_of
from pimd.robot_config import RobotConfig
from pimd.tick_kernels import load_qpos, lowest_point

_G = mujoco.mjtGeom
RIM_POINTS = 64


def support_points(model: mujoco.MjModel, g: int) -> tuple[np.ndarray, float]:
    """Points (k, 3) in geom g's frame and a radius: the geom is the hull of those points' balls."""
    t, s = int(model.geom_type[g]), model.geom_size[g]
    if t == _G.mjGEOM_BOX:
        return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * s, 0.0
    if t == _G.mjGEOM_CAPSULE:
        return np.array([[0.0, 0.0, -s[1]], [0.0, 0.0, s[1]]]), float(s[0])
    if t == _G.mjGEOM_SPHERE:
        return np.zeros((1, 3)), float(s[0])
    if t == _G.mjGEOM_CYLINDER:
        a = np.linspace(0.0, 2 * math.pi, RIM_POINTS, endpoint=False)
        rim = np.stack([s[0] * np.cos(a), s[0] * np.sin(a), np.zeros_like(a)], axis=1)
        return np.concatenate([rim - (0, 0, s[1]), rim + (0, 0, s[1])]), 0.0
    if t == _G.mjGEOM_MESH:
        i = model.geom_dataid[g]
        return model.mesh_vert[model.mesh_vertadr[i]:model.mesh_vertadr[i] + model.mesh_vertnum[i]].astype(float), 0.0
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}"
    raise ConfigError(f"foot geom '{name}': type {_G(t).name[7:].lower()} is not a foot shape "
                      "(box, capsule, sphere, cylinder or mesh)")


def foot_geoms(model: mujoco.MjModel, foot_bodies, where: str) -> list[int]:
    """The collision geoms (contype or conaffinity set) on the foot bodies."""
    feet = set(_body_ids(model, foot_bodies, where))
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] in feet
             and (model.geom_contype[g] or model.geom_conaffinity[g])]
    if not geoms:
        raise ConfigError(f"{where}: no collision geoms on the foot bodies {tuple(foot_bodies)}")
    return geoms


def foot_envelope(model: mujoco.MjModel, body: str, where: str) -> tuple[float, float, float, float, float]:
    """(x min, x max, y min, y max, z min) of a foot body's collision geoms, in the body's frame."""
    pts = []
    for g in foot_geoms(model, (body,), where):
        p, r = support_points(model, g)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        at = model.geom_pos[g] + p @ rot.reshape(3, 3).T
        pts += [at - r, at + r]
    lo, hi = np.min(np.concatenate(pts), axis=0), np.max(np.concatenate(pts), axis=0)
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]), float(lo[2])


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
        support = [(g, *support_points(m, g)) for g in foot_geoms(m, robot.model.foot_bodies, f"{robot.model_path}: model")]
        self.point_geom = np.concatenate([np.full(len(p), g, dtype=np.intp) for g, p, _ in support])
        self.points = np.concatenate([p for _, p, _ in support]).reshape(-1)  # (3 k,) in each point's geom frame
        self.radius = np.concatenate([np.full(len(p), r) for _, p, r in support])
        self.feet = np.array(_body_ids(m, robot.model.foot_bodies, f"{robot.model_path}: model"), dtype=np.intp)
        self.base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.model.base_body)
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
        return float(qpos[2]) - lowest_point(self._xmat, self._xpos, self.point_geom, self.points, self.radius)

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


def _body_ids(model: mujoco.MjModel, names, where: str) -> list[int]:
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in names]
    missing = [b for b, i in zip(names, ids) if i < 0]
    if missing:
        raise ConfigError(f"{where} has no foot body '{missing[0]}'")
    return ids


def _off_the_leg_chains(model: mujoco.MjModel, foot_bodies, where: str) -> list[str]:
    """Bodies that hang directly off a base -> foot chain without being on one."""
    chain = set()
    for b in _body_ids(model, foot_bodies, where):
        while b > 0:
            chain.add(b)
            b = model.body_parentid[b]
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, model.nbody)
            if b not in chain and model.body_parentid[b] in chain]
