"""The MuJoCo robot that stands in for the real one: motors' PD law, torque limits and rated
speeds at the physics rate, IMU with noise, a virtual hoist, and ground truth for tests.

Both emulator faces use it: the in-process driver (lockstep) and the wire emulators."""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from pimd.drivers.base import COMMAND_VALUE_MAX, CommandRows, ImuState, JointCommand, RobotState
from pimd.drivers.mujoco_world import build_world, qpos_addresses, spawn_qpos
from pimd.errors import ConfigError
from pimd.robot_config import RobotConfig
from pimd.terrain import Terrain

GRAVITY = 9.81


@dataclass(frozen=True)
class EmulatorConfig:
    physics_dt: float = 0.002
    decimation: int = 10  # physics steps per control tick (50 Hz at 0.002 s)
    gyro_noise: float = 0.005  # rad/s, std
    acc_noise: float = 0.05  # m/s^2, std
    joint_pos_noise: float = 0.0005  # rad, std
    joint_vel_noise: float = 0.01  # rad/s, std
    hoist: bool = True
    hoist_stiffness: float = 8000.0  # N/m
    hoist_damping: float = 800.0  # N*s/m
    hoist_upright_stiffness: float = 1500.0  # N*m/rad: the harness keeps the base upright
    hoist_upright_damping: float = 150.0  # N*m*s/rad
    hoist_hold_s: float = 0.5  # pose held this long before lowering starts
    hoist_lower_speed: float = 0.15  # m/s
    hoist_pose_tol: float = 0.05  # rad
    seed: int = 0
    spawn_xy: tuple[float, float] = (0.0, 0.0)  # m: where the robot hangs, in the terrain's frame
    spawn_yaw: float = 0.0  # rad, about +z from facing +x
    friction: float | None = None  # sliding friction of every geom, robot and terrain; None: the models' own


class Hoist:
    """An elastic band from an overhead anchor to the base: it can only pull. Holds the robot
    through passive and stand-up, lowers once the joints hold the pose the motors are told to hold
    (the stand-up's end: the config's default pose, or the policy's own), then lets go."""

    def __init__(self, cfg: EmulatorConfig, anchor: np.ndarray, weight: float):
        self.cfg = cfg
        self.anchor = anchor.copy()
        self.anchor[2] += weight / cfg.hoist_stiffness  # hangs at the spawn height
        self.attached = cfg.hoist
        self.lowering = False
        self._held = 0.0
        self._slack = 0.0

    def wrench(self, pos: np.ndarray, vel: np.ndarray, rot: np.ndarray, omega_world: np.ndarray) -> np.ndarray:
        """(force, torque) on the base in the world frame."""
        c = self.cfg
        f = np.zeros(6)
        if not self.attached:
            return f
        f[2] = max(0.0, c.hoist_stiffness * (self.anchor[2] - pos[2]) - c.hoist_damping * vel[2])
        f[:2] = 0.1 * c.hoist_stiffness * (self.anchor[:2] - pos[:2]) - 0.2 * c.hoist_damping * vel[:2]
        # a harness above the centre of mass: restoring torque about the tilt axis (z_base x z_world)
        zb = rot[:, 2]
        f[3:] = c.hoist_upright_stiffness * np.array([zb[1], -zb[0], 0.0]) - c.hoist_upright_damping * omega_world
        return f

    def update(self, dt: float, pose_error: float, band_force: float) -> None:
        if not self.attached:
            return
        if not self.lowering:
            self._held = self._held + dt if pose_error < self.cfg.hoist_pose_tol else 0.0
            self.lowering = self._held >= self.cfg.hoist_hold_s
            return
        self.anchor[2] -= self.cfg.hoist_lower_speed * dt
        self._slack = self._slack + dt if band_force <= 1.0 else 0.0
        if self._slack >= 0.3:
            self.attached = False


class Emulator:
    """MuJoCo model of one robot on one terrain, stepped `decimation` physics steps per tick."""

    def __init__(self, robot: RobotConfig, terrain: Terrain, cfg: EmulatorConfig | None = None, *,
                 model_path: str | Path | None = None, actuated: Sequence[str] | None = None,
                 default_q: Mapping[str, float] | None = None):
        """By default the robot's own model, with its hardware joints actuated in hardware order.
        `model_path` + `actuated` run another model whose motors are other joints (GR-1's closed-
        chain ankles: cranks actuated, ankle pitch/roll passive): commands and state() are then in
        `actuated` order. `default_q` adds/overrides default positions (e.g. the motor angles of the
        default ankle pose): they place the robot at reset and are the hoist's pose target."""
        self.robot = robot
        self.terrain = terrain
        self.cfg = cfg = cfg or EmulatorConfig()
        path = Path(model_path) if model_path is not None else robot.model_path
        self.model = build_world(path, terrain, cfg.physics_dt)
        if cfg.friction is not None:  # MuJoCo takes the larger of two geoms' frictions: set both sides
            self.model.geom_friction[:, 0] = cfg.friction
        self.data = mujoco.MjData(self.model)
        self.rng = np.random.default_rng(cfg.seed)
        m = self.model
        names = tuple(actuated) if actuated is not None else robot.joint_names
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in names]
        missing = [j for j, i in zip(names, jids) if i < 0]
        if missing:
            raise ConfigError(f"{path}: model has no joint '{missing[0]}' (config {robot.source})")
        self.joint_names = names
        self.qadr = np.array([m.jnt_qposadr[i] for i in jids])
        self.vadr = np.array([m.jnt_dofadr[i] for i in jids])
        aids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, j) for j in names]
        unactuated = [j for j, a in zip(names, aids) if a < 0]
        if unactuated:
            raise ConfigError(f"{path}: model has no actuator '{unactuated[0]}'")
        self.act = np.array(aids)
        # joints the config does not list (e.g. ankle motors) are clipped at the model's own limit
        self.effort = np.array([robot.limits[j].effort if j in robot.limits else float(m.actuator_ctrlrange[a, 1])
                                for j, a in zip(names, aids)])
        # rated speed: past it a motor has no drive left in the direction of motion (back-EMF), only braking
        self.speed = np.array([robot.limits[j].velocity if j in robot.limits else np.inf for j in names])
        self.base_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.model.base_body)
        if self.base_id < 0:
            raise ConfigError(f"{path}: model has no body '{robot.model.base_body}' (config {robot.source})")
        self.pose = {**robot.default_pose, **(default_q or {})}
        unposed = [j for j in names if j not in self.pose]
        if unposed:
            raise ConfigError(f"{path}: no default position for actuated joint '{unposed[0]}'")
        self.default_q = np.array([self.pose[j] for j in names])
        self.n = len(names)
        self.cmd = JointCommand.zero_torque(self.n)
        self._held_target: np.ndarray | None = None  # where the commanded pose came to rest (the hoist's check)
        # a command the motors cannot take (NaN, past COMMAND_VALUE_MAX, misshapen) is damping, as the
        # robots' drivers send; checked once per command when the physics takes it, off the loop's tick
        self._rows = CommandRows(self.n)
        self._checked = self.cmd
        self._damping = JointCommand.damping(self.n, robot.stand.damping_kd)
        self.bad_commands = 0
        self.command_rejections: list[str] = []  # why, since the last read: the in-process driver's faults
        self.tau = np.zeros(self.n)
        self.time = 0.0
        self.ticks = 0
        self._lin_vel_prev = np.zeros(3)
        self._acc_world = np.zeros(3)
        self._push = np.zeros(3)
        self._push_ticks = 0
        self._noise_scale = np.concatenate([np.full(3, cfg.gyro_noise), np.full(3, cfg.acc_noise),
                                            np.full(self.n, cfg.joint_pos_noise), np.full(self.n, cfg.joint_vel_noise)])
        self._q_at, self._dq_at = _slice_or_index(self.qadr), _slice_or_index(self.vadr)
        self.on_tick: Callable[[], None] | None = None  # called after each step_tick (the sensors' sample)
        self._bind_views()
        self.reset()

    # state() runs every tick: it reads through views on MjData's buffers (fixed for the MjData's
    # lifetime). A copy (deepcopy, pickle) has a new MjData: its views are bound anew.
    _VIEWS = ("_qpos", "_qvel", "_base_xmat")

    def _bind_views(self) -> None:
        d = self.data
        self._qpos, self._qvel, self._base_xmat = d.qpos, d.qvel, d.xmat[self.base_id]

    def __getstate__(self) -> dict:  # a copy has no listener: its own driver sets one
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS} | {"on_tick": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_views()

    # --- setup -----------------------------------------------------------------
    def reset(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        # hoisted 2 cm above the ground in the default pose
        d.qpos[:] = spawn_qpos(m, self.terrain, self.robot.model.base_body, self.pose, xy=self.cfg.spawn_xy,
                               yaw=self.cfg.spawn_yaw, clearance=0.02)
        mujoco.mj_forward(m, d)
        weight = float(m.body_subtreemass[self.base_id]) * GRAVITY
        self.hoist = Hoist(self.cfg, d.qpos[0:3].copy(), weight)
        self.time = 0.0
        self.ticks = 0

    # --- the motors --------------------------------------------------------------
    def apply(self, cmd: JointCommand) -> None:
        """Latch the command that the motors track until the next one (like the real bus)."""
        self.cmd = cmd

    def _take_command(self) -> None:
        if self._rows(self.cmd) is None:
            self.bad_commands += 1
            self.command_rejections.append(
                f"q, dq, kp, kd, tau_ff must be finite numbers within ±{COMMAND_VALUE_MAX:g} of shape ({self.n},), "
                f"got shapes {self._rows.shapes(self.cmd)}: damping applied")
            self.cmd = self._damping
        self._checked = self.cmd

    def _pd(self) -> None:
        d, c = self.data, self.cmd
        q = d.qpos[self.qadr]
        dq = d.qvel[self.vadr]
        tau = c.kp * (c.q - q) + c.kd * (c.dq - dq) + c.tau_ff
        lo = np.where(dq <= -self.speed, 0.0, -self.effort)
        hi = np.where(dq >= self.speed, 0.0, self.effort)
        np.clip(tau, lo, hi, out=self.tau)
        d.ctrl[self.act] = self.tau

    def step_tick(self) -> None:
        """One control period of physics."""
        self.step(self.cfg.decimation)
        if self.on_tick is not None:
            self.on_tick()

    def step(self, n: int) -> None:
        """`n` physics steps (wire emulators publish state more often than once per tick)."""
        m, d, cfg = self.model, self.data, self.cfg
        if self.cmd is not self._checked:
            self._take_command()
        push = self._push if self._push_ticks > 0 else 0.0
        self._push_ticks = max(0, self._push_ticks - 1)
        for _ in range(n):
            self._pd()
            f = self._hoist_wrench()
            f[:3] += push
            d.xfrc_applied[self.base_id] = f
            mujoco.mj_step(m, d)
        dt = cfg.physics_dt * n
        lin = d.qvel[0:3].copy()
        self._acc_world = (lin - self._lin_vel_prev) / dt
        self._lin_vel_prev = lin
        self.time += dt
        self.ticks += 1
        self.hoist.update(dt, self._held_pose_error(), self._hoist_wrench()[2])

    def _held_pose_error(self) -> float:
        """How far the joints are from the pose the motors hold: inf unless every motor is stiff
        and the target has stayed within the hoist's tolerance of where it was when it stopped
        travelling (the stand-up ramp is over; small moves about a pose still count as holding)."""
        cmd, tol = self.cmd, self.cfg.hoist_pose_tol
        if not (cmd.kp > 0).all():
            self._held_target = None
            return np.inf
        if self._held_target is None or np.max(np.abs(cmd.q - self._held_target)) > tol:
            self._held_target = cmd.q.copy()
            return np.inf
        return float(np.max(np.abs(self.data.qpos[self.qadr] - cmd.q)))

    def _hoist_wrench(self) -> np.ndarray:
        d = self.data
        rot = d.xmat[self.base_id].reshape(3, 3)
        return self.hoist.wrench(d.qpos[0:3], d.qvel[0:3], rot, rot @ d.qvel[3:6])

    def push(self, force_xyz: tuple[float, float, float], ticks: int = 5) -> None:
        """An external shove on the base (N, world frame) for the next `ticks` control periods."""
        self._push = np.asarray(force_xyz, dtype=float)
        self._push_ticks = ticks

    # --- what the sensors see -------------------------------------------------------
    def state(self, stamp: float) -> RobotState:
        n, qpos, qvel = self.n, self._qpos, self._qvel
        # gyro, acc, q, dq in one fresh buffer (the arrays are views on it), plus one noise draw
        sensed = np.empty(6 + 2 * n)
        # free joint: body-frame angular velocity; specific force rot.T @ (a + g), in floats (the
        # same products and sums as the matrix product)
        ax, ay, az = self._acc_world.tolist()
        az += GRAVITY
        r = self._base_xmat.tolist()
        sensed[0:6] = qvel[3:6].tolist() + [r[0] * ax + r[3] * ay + r[6] * az, r[1] * ax + r[4] * ay + r[7] * az,
                                            r[2] * ax + r[5] * ay + r[8] * az]
        sensed[6:6 + n] = qpos[self._q_at]
        sensed[6 + n:] = qvel[self._dq_at]
        noise = self.rng.standard_normal(6 + 2 * n)
        noise *= self._noise_scale
        sensed += noise
        return RobotState(stamp=stamp, q=sensed[6:6 + n], dq=sensed[6 + n:], tau=self.tau.copy(),
                          imu=ImuState(quat=qpos[3:7].copy(), gyro=sensed[0:3], acc=sensed[3:6]), seq=self.ticks)

    # --- ground truth ------------------------------------------------------------
    def joint_positions(self, names: Sequence[str]) -> np.ndarray:
        """Noise-free positions of any model joints by name (e.g. passive ankle pitch/roll)."""
        return self.data.qpos[qpos_addresses(self.model, names, "emulator model")]

    @property
    def base_pos(self) -> np.ndarray:
        return self.data.qpos[0:3].copy()

    @property
    def base_quat(self) -> np.ndarray:
        return self.data.qpos[3:7].copy()

    def base_pose_views(self) -> tuple[np.ndarray, np.ndarray]:
        """Base position and orientation (wxyz) as views on MjData: valid until the next step."""
        q = self._qpos
        return q[0:3], q[3:7]

    @property
    def base_lin_vel_world(self) -> np.ndarray:
        return self.data.qvel[0:3].copy()

    def base_height_above_terrain(self) -> float:
        x, y, z = self.data.qpos[0:3]
        return float(z - self.terrain.height(np.array([x]), np.array([y]))[0])

    def tilt(self) -> float:
        """Angle between the base z axis and the world z axis."""
        rot = self.data.xmat[self.base_id].reshape(3, 3)
        return float(np.arccos(np.clip(rot[2, 2], -1.0, 1.0)))


def _slice_or_index(adr: np.ndarray) -> slice | np.ndarray:
    """A slice where the addresses are consecutive (a view, not a gather), else the index array."""
    if len(adr) and np.array_equal(adr, np.arange(adr[0], adr[0] + len(adr))):
        return slice(int(adr[0]), int(adr[0]) + len(adr))
    return adr.astype(np.intp)
