"""Observation builder (one step in contract order, history, heights) and action -> targets."""
from __future__ import annotations

import math

import numpy as np

from pimd.contract import PolicyContract
from pimd.robot_config import RobotConfig
from pimd.tick_kernels import STEP_TERMS, action_targets, push_step


def yaw_of(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = quat_wxyz.tolist()
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class Observer:
    """Keeps the policy's observation history. Joint inputs come in the order `joint_idx` gathers
    the policy's joints from (the driver's hardware order in the daemon), policy order without it."""

    def __init__(self, contract: PolicyContract, joint_idx: np.ndarray | None = None):
        self.contract = contract
        self.n = contract.n_actions
        self.one_step = contract.one_step_dim
        self.idx = np.arange(self.n, dtype=np.intp) if joint_idx is None else np.asarray(joint_idx, dtype=np.intp)
        self.default = np.asarray(contract.default_joint_pos, dtype=np.float32)
        self.scale = np.concatenate([t.scale_vector() for t in contract.obs_terms])
        self.clip = contract.obs_clip
        self.newest_first = contract.history_order == "newest_first"
        self.H = contract.history_length
        # A ring of H slots stored twice (rows k and k + H): the H rows from `_p` on are always the
        # history in contract order, contiguous, so a push writes two rows and shifts nothing.
        self._ring = np.zeros((2 * self.H, self.one_step), dtype=np.float32)
        self._flat = self._ring.reshape(-1)  # the window as a slice of this: no reshape per push
        self._p = 0
        self.last_action = np.zeros(self.n, dtype=np.float32)
        self._filled = False
        self.finite = True  # the last push's history is all finite
        self._one = np.zeros((1, self.one_step), dtype=np.float32)  # one_step_obs's row
        starts, start = {}, 0
        for t in contract.obs_terms:
            starts[t.name] = start
            start += t.dim
        self._layout = np.concatenate([[starts.get(k, -1) for k in STEP_TERMS], self.idx]).astype(np.intp)  # push_step
        self._clock = np.array([0.0, 1.0])  # sin, cos of the gait phase (phase 0 until set_phase)
        self._omega = 2.0 * math.pi / contract.gait_period if contract.gait_period else 0.0
        default = np.zeros(self.one_step)
        default[:self.n] = self.default
        self._consts = np.stack([self.scale, np.full(self.one_step, -self.clip), np.full(self.one_step, self.clip),
                                 default]).astype(np.float32)

    @property
    def history(self) -> np.ndarray:
        """(H, one_step) in contract order (a view: the next push changes it)."""
        return self._ring[self._p:self._p + self.H]

    def reset(self) -> None:
        self._ring[:] = 0.0
        self._p = 0
        self.last_action[:] = 0.0
        self._filled = False
        self.set_phase(0.0)

    def set_phase(self, t: float) -> None:
        """The gait clock's time, seconds since walk started: the next push sees sin/cos of
        2 pi (t mod period) / period (nothing, for a contract without a clock)."""
        a = self._omega * math.fmod(t, self.contract.gait_period) if self._omega else 0.0
        self._clock[0], self._clock[1] = math.sin(a), math.cos(a)

    def _step(self, ring, k, window, H, fill, command, ang_vel, gravity, q, dq) -> bool:
        return push_step(ring, k, window, H, fill, self._layout, _f4(command), _f8(ang_vel), _f8(gravity), _f8(q),
                         _f8(dq), self.last_action, self._clock, self._consts)

    def one_step_obs(self, command: np.ndarray, ang_vel: np.ndarray, gravity: np.ndarray,
                     q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """This tick's step alone (a view, overwritten by the next call)."""
        self._step(self._one, 0, 0, 1, True, command, ang_vel, gravity, q, dq)
        return self._one[0]

    def push(self, command: np.ndarray, ang_vel: np.ndarray, gravity: np.ndarray,
             q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Add this tick's step; returns the flat history (H*one_step,) in contract order and sets
        `finite`. The first push fills the whole history, so the policy never sees a zero-padded past."""
        H, d = self.H, self.one_step
        if not self._filled:
            self.finite = self._step(self._ring, 0, 0, H, True, command, ang_vel, gravity, q, dq)
            self._p, self._filled = 0, True
            return self._flat[:H * d]
        # newest_first: the newest slot is the window's first, so the window start moves back;
        # newest_last: it moves on, and the slot it leaves becomes the newest at the far end
        if self.newest_first:
            p = self._p = (self._p - 1) % H
            k = p
        else:
            p = self._p = (self._p + 1) % H
            k = (p - 1) % H
        self.finite = self._step(self._ring, k, p, H, False, command, ang_vel, gravity, q, dq)
        return self._flat[p * d:(p + H) * d]



class BatchStep:
    """One observation step for a batch of robots, as numpy over the batch: the Observer's arithmetic
    (push_step's, in its dtypes: commands in float32, q - default in float64 against the float32
    default, stored as float32, then scaled and clipped in float32), so that the trainer's
    observations (its student's and a teacher's) are the daemon's. Joint inputs in policy order."""

    def __init__(self, contract: PolicyContract):
        self.contract = contract
        self.default = np.asarray(contract.default_joint_pos, dtype=np.float32).astype(np.float64)
        self.scale = np.concatenate([t.scale_vector() for t in contract.obs_terms])
        self.clip_value = np.float32(contract.obs_clip)
        self._omega = 2.0 * math.pi / contract.gait_period if contract.gait_period else 0.0

    def clock(self, t: np.ndarray) -> np.ndarray:
        """(N, 2) sin, cos of the gait phase at `t` seconds since walk started (Observer.set_phase)."""
        a = self._omega * np.fmod(np.asarray(t, dtype=np.float64), self.contract.gait_period or 1.0)
        return np.stack([np.sin(a), np.cos(a)], axis=1)

    def scaled(self, command: np.ndarray, ang_vel: np.ndarray, gravity: np.ndarray, q: np.ndarray, dq: np.ndarray,
               last_action: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
        """(N, one_step) float32 in contract order, scaled, not yet clipped; `t` (N,) the gait clock's time."""
        parts = {"commands": np.asarray(command, dtype=np.float32), "base_ang_vel": ang_vel,
                 "projected_gravity": gravity, "joint_pos": np.asarray(q, dtype=np.float64) - self.default,
                 "joint_vel": dq, "last_action": np.asarray(last_action, dtype=np.float32)}
        if self.contract.gait_period is not None:
            parts["gait_clock"] = self.clock(np.zeros(len(q)) if t is None else t)
        step = np.concatenate([np.asarray(parts[term.name]).astype(np.float32) for term in self.contract.obs_terms], 1)
        return step * self.scale

    def clip(self, step: np.ndarray) -> np.ndarray:
        return np.clip(step, -self.clip_value, self.clip_value)

    def __call__(self, *args, **kw) -> np.ndarray:
        """The step as the Observer pushes it: scaled and clipped."""
        return self.clip(self.scaled(*args, **kw))


def push_history(history: np.ndarray, step: np.ndarray, newest_first: bool, fresh: np.ndarray) -> None:
    """(N, H, one_step) histories in contract order, shifted by one with `step` (N, one_step) as the
    newest; a `fresh` env's (just reset) history is filled with its step, as the Observer's first push."""
    if newest_first:
        history[:, 1:] = history[:, :-1].copy()
        history[:, 0] = step
    else:
        history[:, :-1] = history[:, 1:].copy()
        history[:, -1] = step
    if fresh.any():
        history[fresh] = step[fresh][:, None, :]


_F4, _F8 = np.dtype(np.float32), np.dtype(np.float64)  # singletons: `is` is the cheap test


def _f4(x: np.ndarray) -> np.ndarray:
    return x if x.dtype is _F4 else np.asarray(x, dtype=np.float32)


def _f8(x: np.ndarray) -> np.ndarray:
    return x if x.dtype is _F8 else np.asarray(x, dtype=np.float64)


class ActionMap:
    """Raw policy output -> joint position targets: default + scale * clip(a), inside soft limits
    (the clip: +-action_clip, or the contract's per-joint bounds)."""

    def __init__(self, contract: PolicyContract, robot: RobotConfig):
        self.clip_low, self.clip_high = contract.action_bounds()
        self.default = np.asarray(contract.default_joint_pos, dtype=np.float64)
        self.scale = np.asarray(contract.action_scale, dtype=np.float64)
        m = robot.safety.soft_limit_margin
        self.lower = np.array([robot.limits[j].lower + m for j in contract.joint_names])
        self.upper = np.array([robot.limits[j].upper - m for j in contract.joint_names])
        self._out = np.empty(len(contract.joint_names))
        self._unrecorded = np.empty(len(contract.joint_names), dtype=np.float32)

    def targets(self, raw_action: np.ndarray, record_into: np.ndarray | None = None) -> np.ndarray | None:
        """Targets in policy order (a buffer the next call overwrites), None if an action is not
        finite or there is not one per joint. The clipped action goes into `record_into` (the
        observer's last action)."""
        into = self._unrecorded if record_into is None else record_into
        if not action_targets(raw_action, self.clip_low, self.clip_high, into, self.scale, self.default, self.lower,
                              self.upper, self._out):
            return None
        return self._out


class JointMap:
    """Index arrays between the driver's hardware order and another order, by joint name."""

    def __init__(self, hardware: tuple[str, ...], names: tuple[str, ...]):
        pos = {j: i for i, j in enumerate(hardware)}
        self.idx = np.array([pos[j] for j in names], dtype=np.intp)  # names[k] is hardware[idx[k]]

    def gather(self, hw_values: np.ndarray) -> np.ndarray:
        return hw_values[self.idx]

    def scatter(self, values: np.ndarray, into_hw: np.ndarray) -> None:
        into_hw[self.idx] = values
