"""Observation builder (one step in contract order, history, heights) and action -> targets."""
from __future__ import annotations

import math

import numpy as np

from pimd.contract import PolicyContract
from pimd.robot_config import RobotConfig


def projected_gravity(quat_wxyz: np.ndarray) -> np.ndarray:
    """World -z expressed in the base frame (R^T @ [0, 0, -1]) for a unit quaternion."""
    w, x, y, z = quat_wxyz.tolist()  # python floats: numpy scalar arithmetic is ~10x slower
    return np.array([-2.0 * (x * z - w * y), -2.0 * (y * z + w * x), -(1.0 - 2.0 * (x * x + y * y))])


def yaw_of(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = quat_wxyz.tolist()
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def clip_(a: np.ndarray, lo, hi) -> np.ndarray:
    """In-place clip with two ufunc calls (np.clip's wrapper costs several us per call)."""
    np.maximum(a, lo, out=a)
    return np.minimum(a, hi, out=a)


class Observer:
    """Keeps the policy's observation history. Inputs are in policy joint order."""

    def __init__(self, contract: PolicyContract):
        self.contract = contract
        self.n = contract.n_actions
        self.one_step = contract.one_step_dim
        self.default = np.asarray(contract.default_joint_pos, dtype=np.float32)
        self.scale = np.concatenate([t.scale_vector() for t in contract.obs_terms])
        self.clip = contract.obs_clip
        self._low = np.full(self.one_step, -self.clip, dtype=np.float32)  # array bounds: cheaper ufunc calls
        self._high = np.full(self.one_step, self.clip, dtype=np.float32)
        self.newest_first = contract.history_order == "newest_first"
        self.H = contract.history_length
        # A ring of H slots stored twice (rows k and k + H): the H rows from `_p` on are always the
        # history in contract order, contiguous, so a push writes two rows and shifts nothing.
        self._ring = np.zeros((2 * self.H, self.one_step), dtype=np.float32)
        self._flat = self._ring.reshape(-1)  # the window as a slice of this: no reshape per push
        self._p = 0
        self.last_action = np.zeros(self.n, dtype=np.float32)
        self._filled = False
        self._step = np.zeros(self.one_step, dtype=np.float32)
        # slice of each term inside one step
        self._slices = {}
        start = 0
        for t in contract.obs_terms:
            self._slices[t.name] = slice(start, start + t.dim)
            start += t.dim
        sl = self._slices
        self._sl_cmd, self._sl_gyro, self._sl_grav = sl["commands"], sl["base_ang_vel"], sl["projected_gravity"]
        self._sl_q, self._sl_dq, self._sl_act = sl["joint_pos"], sl["joint_vel"], sl["last_action"]
        # commands, ang vel, gravity side by side (the default layout): one 9-value write
        c, g = self._sl_cmd, self._sl_grav
        self._sl_head = slice(c.start, g.stop) if self._sl_gyro.start == c.stop and g.start == self._sl_gyro.stop else None

    @property
    def history(self) -> np.ndarray:
        """(H, one_step) in contract order (a view: the next push changes it)."""
        return self._ring[self._p:self._p + self.H]

    def reset(self) -> None:
        self._ring[:] = 0.0
        self._p = 0
        self.last_action[:] = 0.0
        self._filled = False

    def one_step_obs(self, command: np.ndarray, ang_vel: np.ndarray, gravity: np.ndarray,
                     q: np.ndarray, dq: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        s = self._step if out is None else out
        if self._sl_head is not None:
            s[self._sl_head] = command.tolist() + ang_vel.tolist() + gravity.tolist()
        else:
            s[self._sl_cmd] = command
            s[self._sl_gyro] = ang_vel
            s[self._sl_grav] = gravity
        np.subtract(q, self.default, out=s[self._sl_q])
        s[self._sl_dq] = dq
        s[self._sl_act] = self.last_action
        np.multiply(s, self.scale, out=s)
        np.maximum(s, self._low, out=s)
        return np.minimum(s, self._high, out=s)

    def push(self, command: np.ndarray, ang_vel: np.ndarray, gravity: np.ndarray,
             q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Add this tick's step; returns the flat history (H*one_step,) in contract order.
        The first push fills the whole history, so the policy never sees a zero-padded past."""
        ring, H = self._ring, self.H
        if not self._filled:
            ring[:] = self.one_step_obs(command, ang_vel, gravity, q, dq)
            self._filled = True
            return self._flat[self._p * self.one_step:(self._p + H) * self.one_step]
        # newest_first: the newest slot is the window's first, so the window start moves back;
        # newest_last: it moves on, and the slot it leaves becomes the newest at the far end
        if self.newest_first:
            p = self._p = (self._p - 1) % H
            k = p
        else:
            p = self._p = (self._p + 1) % H
            k = (p - 1) % H
        ring[k + H] = self.one_step_obs(command, ang_vel, gravity, q, dq, out=ring[k])
        d = self.one_step
        return self._flat[p * d:(p + H) * d]

    def record_action(self, raw_action: np.ndarray) -> None:
        a = self.contract.action_clip
        np.maximum(raw_action, -a, out=self.last_action)
        np.minimum(self.last_action, a, out=self.last_action)


class ActionMap:
    """Raw policy output -> joint position targets: default + scale * clip(a), inside soft limits."""

    def __init__(self, contract: PolicyContract, robot: RobotConfig):
        self.clip = contract.action_clip
        self.default = np.asarray(contract.default_joint_pos)
        self.scale = np.asarray(contract.action_scale)
        m = robot.safety.soft_limit_margin
        self.lower = np.array([robot.limits[j].lower + m for j in contract.joint_names])
        self.upper = np.array([robot.limits[j].upper - m for j in contract.joint_names])
        n = len(contract.joint_names)
        # float64 array bounds: the clip runs in float64 whatever the network's dtype, one call each
        self._low, self._high = np.full(n, -float(self.clip)), np.full(n, float(self.clip))

    def targets(self, raw_action: np.ndarray) -> np.ndarray:
        q = np.maximum(raw_action, self._low, out=np.empty(self._low.shape[0]))
        np.minimum(q, self._high, out=q)
        np.multiply(q, self.scale, out=q)
        np.add(q, self.default, out=q)
        return clip_(q, self.lower, self.upper)


class JointMap:
    """Index arrays between the driver's hardware order and another order, by joint name."""

    def __init__(self, hardware: tuple[str, ...], names: tuple[str, ...]):
        pos = {j: i for i, j in enumerate(hardware)}
        self.idx = np.array([pos[j] for j in names], dtype=np.intp)  # names[k] is hardware[idx[k]]

    def gather(self, hw_values: np.ndarray) -> np.ndarray:
        return hw_values[self.idx]

    def scatter(self, values: np.ndarray, into_hw: np.ndarray) -> None:
        into_hw[self.idx] = values
