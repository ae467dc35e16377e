"""A robot moved kinematically along a scripted path (root qpos set each tick, no physics), for
perception checks against exact ground truth: it looks like an Emulator to the simulated
Mid-360 (.model, .data, .time, base pose). Its feet stand on the terrain: the base follows the
ground under the soles (smoothed over the stride) at a stance height, and each leg's knee bends
(hip and ankle pitch by half of it the other way, the sole stays parallel to the pelvis) so that
its sole touches the highest terrain under it. A robot whose feet float or sink would make a
map anchored on the feet (perception's foot anchor) meaningless; `joint_positions()` is what a
driver would measure."""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import build_world, qpos_addresses
from pimd.perception.mount import geom_corners, sole_geom
from pimd.robot_config import RobotConfig
from pimd.terrain import Box, Terrain


@dataclass(frozen=True)
class WalkPath:
    """Straight along +x at `speed` after standing `stand_s`, up to `goal_x`, with a walking
    sway (lateral, vertical, roll, pitch) and a slow heading oscillation; the base keeps
    its nominal height less `stance_drop` over the ground under the soles averaged over +-0.15 m (the legs take up
    the rest). The stance is lower than the nominal height: the knees need room to bend and
    stretch by the half step that the averaging leaves on stairs."""

    speed: float = 0.5
    stand_s: float = 1.0
    goal_x: float = 7.2
    start_x: float = 0.0
    sway: bool = True
    yaw_amp: float = 0.1
    stance_drop: float = 0.08  # m below the robot's nominal base height (H1: 0.92 m over the averaged ground)


class ScriptedRobot:
    def __init__(self, robot: RobotConfig, terrain: Terrain, path: WalkPath = WalkPath(),
                 model: mujoco.MjModel | None = None):
        self.model = model if model is not None else build_world(robot.model_path, terrain)
        self.data = mujoco.MjData(self.model)
        self.terrain = terrain
        self.path = path
        self.height = robot.nominal_base_height - path.stance_drop
        self.joint_names = robot.joint_names
        self._adr = qpos_addresses(self.model, robot.joint_names, f"{robot.model_path}: model")
        for name, q in robot.default_pose.items():
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid >= 0:
                self.data.qpos[self.model.jnt_qposadr[jid]] = q
        self.default_qpos = self.data.qpos.copy()
        self.data.qpos[0:3], self.data.qpos[3:7] = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)
        mujoco.mj_kinematics(self.model, self.data)
        self.legs = [_Leg(self.model, self.data, robot, foot) for foot in robot.model.foot_bodies]
        # the soles' reach along the walking direction relative to the base, at the default pose
        ext = [(leg.sole_x_range(self.data)) for leg in self.legs]
        self._sole_dx = np.linspace(min(e[0] for e in ext), max(e[1] for e in ext), 8)
        self.time = 0.0
        self.set_time(0.0)

    def _sole_ground(self, x: np.ndarray) -> np.ndarray:
        """The highest terrain under the soles (y = 0) for base x positions."""
        return np.max([self.terrain.height(x + dx, np.zeros_like(x)) for dx in self._sole_dx], axis=0)

    def _support(self, x: float) -> float:
        """The ground the base keeps its stance height over: the sole ground averaged over
        +-0.15 m, held within the legs' reach of the ground right under the soles (a cone of
        slope 1 around it, so the base climbs a high step's edge early instead of jumping)."""
        ds = np.linspace(-0.5, 0.5, 41)
        g = self._sole_ground(x + ds)
        mean = float(np.mean(g[np.abs(ds) <= 0.15 + 1e-9]))
        lo = float(np.max(g - _REACH_UP - np.abs(ds)))
        hi = float(np.min(g + _REACH_DOWN + np.abs(ds)))
        return min(max(mean, lo), hi)

    def pose_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        p = self.path
        walk = max(0.0, t - p.stand_s)
        x = min(p.start_x + p.speed * walk, p.goal_x)
        s = 1.0 if p.sway and p.start_x < x < p.goal_x else 0.0
        support = self._support(x)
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
        d = self.data
        d.qpos[:] = self.default_qpos
        d.qpos[0:3], d.qpos[3:7] = self.pose_at(t)
        mujoco.mj_kinematics(self.model, d)
        # each sole keeps its default-pose x and is brought down (or up) onto the highest terrain
        # under it: Newton steps on (hip pitch, knee) of both legs at once, the ankle pitch taking
        # up their sum so that the sole stays parallel to the pelvis
        target = []
        for leg in self.legs:
            c = leg.sole_corners(d)
            xs = np.linspace(c[:, 0].min(), c[:, 0].max(), 6)
            ground = float(np.max(self.terrain.height(xs, np.full_like(xs, c[:, 1].mean()))))
            target.append((c[:, 0].mean(), ground))
        target = np.array(target)
        dq = np.zeros((len(self.legs), 2))
        for _ in range(6):
            f = self._soles(dq) - target
            if np.abs(f).max() < 1e-4:
                break
            jac = np.empty((len(self.legs), 2, 2))
            for k in (0, 1):
                step = dq.copy()
                step[:, k] += 1e-3
                jac[:, :, k] = (self._soles(step) - target - f) / 1e-3
            dq = dq - np.linalg.solve(jac, f[:, :, None])[:, :, 0]
            dq = np.clip(dq, [leg.dq_min for leg in self.legs], [leg.dq_max for leg in self.legs])
        self._soles(dq)

    def _soles(self, dq: np.ndarray) -> np.ndarray:
        """Each sole's mean x and lowest z with (hip pitch, knee) offsets dq from the default."""
        for leg, v in zip(self.legs, dq):
            leg.bend(self.data, self.default_qpos, v)
        mujoco.mj_kinematics(self.model, self.data)
        out = np.empty((len(self.legs), 2))
        for i, leg in enumerate(self.legs):
            c = leg.sole_corners(self.data)
            out[i] = c[:, 0].mean(), c[:, 2].min()
        return out

    def joint_positions(self) -> np.ndarray:
        """The joint positions in the robot config's order (what a driver would measure)."""
        return self.data.qpos[self._adr].copy()

    @property
    def base_pos(self) -> np.ndarray:
        return self.data.qpos[0:3].copy()

    @property
    def base_quat(self) -> np.ndarray:
        return self.data.qpos[3:7].copy()


def hall(terrain: Terrain, half_width: float = 2.6, x0: float = -5.0, x1: float = 15.0, height: float = 3.0) -> Terrain:
    """The terrain inside a hall of walls: LiDAR odometry needs structure that a bare floor
    plane and a few boxes do not give (KISS-ICP cannot see motion along them). The far wall
    stands at `x1` or 1 m past the terrain's last box, whichever is farther: a wall through the
    course (the mixed one ends at 16.2 m) would be an obstacle the course does not have."""
    t = 0.1
    if terrain.boxes:
        x1 = max(x1, max(float(b.xz_corners()[:, 0].max()) for b in terrain.boxes) + 1.0)
    xc, hx = (x0 + x1) / 2, (x1 - x0) / 2
    walls = (Box((xc, half_width, height / 2), (hx, t, height / 2)), Box((xc, -half_width, height / 2), (hx, t, height / 2)),
             Box((x1 + t, 0.0, height / 2), (t, half_width + t, height / 2)),
             Box((x0 - t, 0.0, height / 2), (t, half_width + t, height / 2)))
    return Terrain(f"{terrain.name}_hall", terrain.boxes + walls, terrain.goal_x)


# how far below / above the averaged ground the ground under the soles may be: within the
# knee's bend and stretch at the stance height (H1 at 0.92 m: about 0.18 m and 0.12 m)
_REACH_UP, _REACH_DOWN = 0.12, 0.08


class _Leg:
    """One leg's pitch chain (hip pitch, knee, ankle pitch: the hinges between the foot body and
    the base whose names say so) and its sole (the foot's lowest geom). `bend((dh, dk))` adds
    dh to the hip pitch, dk to the knee and -(dh + dk) to the ankle: the sole stays parallel."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot: RobotConfig, foot: str):
        self.foot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, foot)
        self.model = model
        joints: dict[str, int] = {}
        b = self.foot
        while b > 0:
            for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or ""
                for key in ("hip_pitch", "knee", "ankle"):
                    if key in name and key not in joints and (key != "ankle" or "roll" not in name):
                        joints[key] = j
            b = model.body_parentid[b]
        if len(joints) != 3:
            raise ValueError(f"{robot.source}: foot '{foot}': no hip pitch / knee / ankle pitch joints found")
        self.adr = np.array([model.jnt_qposadr[joints[k]] for k in ("hip_pitch", "knee", "ankle")], dtype=np.intp)
        q = data.qpos[self.adr[:2]]
        rng = model.jnt_range[[joints["hip_pitch"], joints["knee"]]]
        self.dq_min, self.dq_max = rng[:, 0] - q, rng[:, 1] - q
        self.geom = sole_geom(model, data, self.foot)

    def bend(self, data: mujoco.MjData, default_qpos: np.ndarray, dq: np.ndarray) -> None:
        data.qpos[self.adr] = default_qpos[self.adr] + (dq[0], dq[1], -dq[0] - dq[1])

    def sole_corners(self, data: mujoco.MjData) -> np.ndarray:
        return geom_corners(self.model, data, self.geom)

    def sole_x_range(self, data: mujoco.MjData) -> tuple[float, float]:
        """The sole's x extent relative to the base (at the pose in data)."""
        c = self.sole_corners(data)
        return float(c[:, 0].min() - data.qpos[0]), float(c[:, 0].max() - data.qpos[0])
