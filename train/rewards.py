"""The seed's reward table (Table "Rewards"), one function per row, weights as defaults.

Each term is computed for the whole batch from a `RewardState`; the step reward is
sum(weight * term) * dt (legged_gym's convention: the weights are per second). Where the table's
compact equation and the text disagree in sign, the text's intent is kept and said so below:
- body height: -(h_target - h)^2, so the positive weight 0.1 rewards holding the target height;
- feet lateral distance: min(|y_l - y_r| - d_min, 0) ("penalises distance closer than d_min");
- joint power: the denominator is floored at `power_floor` so standing still stays finite.
"Hip joints" are hip roll and yaw (hip pitch must swing to walk). Torque limits count the applied
(effort-clamped) torque above `soft_torque` of the effort, as legged_gym does."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

Array = np.ndarray

REWARD_WEIGHTS: dict[str, float] = {
    "tracking_lin_vel": 1.0,
    "tracking_ang_vel": 1.0,
    "lin_vel_z": -0.5,
    "ang_vel_xy": -0.025,
    "orientation": -1.25,
    "joint_acc": -2.5e-7,
    "joint_power": -2.5e-5,
    "body_height": 0.1,
    "feet_clearance": -0.25,
    "action_rate": -0.01,
    "smoothness": -0.01,
    "feet_stumble": -3.0,
    "torques": -2.5e-6,
    "joint_vel": -1e-4,
    "joint_tracking_error": -0.25,
    "arm_joint_deviation": -0.1,
    "hip_joint_deviation": -0.5,
    "waist_joint_deviation": -0.25,
    "joint_pos_limits": -2.0,
    "joint_vel_limits": -0.1,
    "torque_limits": -0.1,
    "no_fly": 0.25,
    "feet_lateral_distance": 2.5,
    "feet_slip": -0.25,
    "feet_ground_parallel": -2.0,
    "feet_contact_force": -2.5e-4,
    "feet_parallel": -2.5,
    "contact_momentum": -2.5e-4,
}


@dataclass
class RewardParams:
    """Per-robot constants; joint arrays in policy order."""

    kp: Array
    q_default: Array
    pos_lower: Array  # soft position limits
    pos_upper: Array
    vel_limit: Array
    effort: Array
    arm: Array  # joint indices
    hip: Array
    waist: Array
    height_target: float
    d_min: float
    force_threshold: float
    clearance_target: float = 0.08
    sigma: float = 0.25
    power_floor: float = 0.1
    soft_torque: float = 0.9


@dataclass
class RewardState:
    """One control step of the batch (N envs, n policy joints, 2 feet, 5 sole points)."""

    cmd: Array  # (N, 3) vx, vy, wz
    lin_vel: Array  # (N, 3) base frame
    ang_vel: Array  # (N, 3) base frame
    gravity: Array  # (N, 3) projected gravity
    q: Array  # (N, n)
    dq: Array
    dq_prev: Array
    q_target: Array
    tau: Array  # applied torque
    actions: Array
    last_actions: Array
    last_last_actions: Array
    base_height: Array  # (N,) base z above the mean sole height
    feet_points: Array  # (N, 2, 5, 3) world: front, middle, hind, left, right
    feet_ground: Array  # (N, 2, 5) terrain z under each point
    feet_vel: Array  # (N, 2, 3) world
    feet_force: Array  # (N, 2, 3) contact force on each foot, world
    contact: Array  # (N, 2) bool
    first_contact: Array  # (N, 2) bool: touched down this step
    yaw: Array  # (N,)
    dt: float


def _sq(x: Array) -> Array:
    return np.sum(np.square(x), axis=-1)


def tracking_lin_vel(s: RewardState, p: RewardParams) -> Array:
    return np.exp(-_sq(s.cmd[:, :2] - s.lin_vel[:, :2]) / p.sigma)


def tracking_ang_vel(s: RewardState, p: RewardParams) -> Array:
    return np.exp(-np.square(s.cmd[:, 2] - s.ang_vel[:, 2]) / p.sigma)


def lin_vel_z(s: RewardState, p: RewardParams) -> Array:
    return np.square(s.lin_vel[:, 2])


def ang_vel_xy(s: RewardState, p: RewardParams) -> Array:
    return _sq(s.ang_vel[:, :2])


def orientation(s: RewardState, p: RewardParams) -> Array:
    return _sq(s.gravity[:, :2])


def joint_acc(s: RewardState, p: RewardParams) -> Array:
    return _sq((s.dq - s.dq_prev) / s.dt)


def joint_power(s: RewardState, p: RewardParams) -> Array:
    den = _sq(s.lin_vel) + 0.2 * _sq(s.ang_vel)
    return np.sum(np.abs(s.tau) * np.abs(s.dq), axis=-1) / np.maximum(den, p.power_floor)


def body_height(s: RewardState, p: RewardParams) -> Array:
    return -np.square(p.height_target - s.base_height)


def _clearance(s: RewardState) -> Array:
    return s.feet_points[:, :, 1, 2] - s.feet_ground[:, :, 1]


def feet_clearance(s: RewardState, p: RewardParams) -> Array:
    speed = np.linalg.norm(s.feet_vel[:, :, :2], axis=-1)
    return np.sum(np.square(p.clearance_target - _clearance(s)) * speed, axis=-1)


def action_rate(s: RewardState, p: RewardParams) -> Array:
    return _sq(s.actions - s.last_actions)


def smoothness(s: RewardState, p: RewardParams) -> Array:
    return _sq(s.actions - 2 * s.last_actions + s.last_last_actions)


def feet_stumble(s: RewardState, p: RewardParams) -> Array:
    fxy = np.linalg.norm(s.feet_force[:, :, :2], axis=-1)
    return np.any(fxy > 3 * np.abs(s.feet_force[:, :, 2]), axis=-1).astype(np.float64)


def torques(s: RewardState, p: RewardParams) -> Array:
    return _sq(s.tau / p.kp)


def joint_vel(s: RewardState, p: RewardParams) -> Array:
    return _sq(s.dq)


def joint_tracking_error(s: RewardState, p: RewardParams) -> Array:
    return _sq(s.q - s.q_target)


def _deviation(s: RewardState, p: RewardParams, idx: Array) -> Array:
    if len(idx) == 0:
        return np.zeros(len(s.q))
    return _sq(s.q[:, idx] - p.q_default[idx])


def arm_joint_deviation(s: RewardState, p: RewardParams) -> Array:
    return _deviation(s, p, p.arm)


def hip_joint_deviation(s: RewardState, p: RewardParams) -> Array:
    return _deviation(s, p, p.hip)


def waist_joint_deviation(s: RewardState, p: RewardParams) -> Array:
    return _deviation(s, p, p.waist)


def joint_pos_limits(s: RewardState, p: RewardParams) -> Array:
    return np.sum(np.maximum(p.pos_lower - s.q, 0) + np.maximum(s.q - p.pos_upper, 0), axis=-1)


def joint_vel_limits(s: RewardState, p: RewardParams) -> Array:
    return np.sum(np.maximum(np.abs(s.dq) - p.vel_limit, 0), axis=-1)


def torque_limits(s: RewardState, p: RewardParams) -> Array:
    return np.sum(np.maximum(np.abs(s.tau) - p.soft_torque * p.effort, 0), axis=-1)


def no_fly(s: RewardState, p: RewardParams) -> Array:
    return (np.sum(s.contact, axis=-1) == 1).astype(np.float64)


def feet_lateral_distance(s: RewardState, p: RewardParams) -> Array:
    mid = s.feet_points[:, :, 1, :2]  # (N, 2, 2)
    c, sn = np.cos(s.yaw), np.sin(s.yaw)
    y = -sn[:, None] * mid[..., 0] + c[:, None] * mid[..., 1]  # in the yaw-aligned base frame
    return np.minimum(np.abs(y[:, 0] - y[:, 1]) - p.d_min, 0.0)


def feet_slip(s: RewardState, p: RewardParams) -> Array:
    speed = np.linalg.norm(s.feet_vel, axis=-1)
    return np.sum(speed * (s.contact & ~s.first_contact), axis=-1)


def feet_ground_parallel(s: RewardState, p: RewardParams) -> Array:
    h = s.feet_points[..., 2] - s.feet_ground  # (N, 2, 5)
    return np.sum(np.var(h, axis=-1), axis=-1)


def feet_contact_force(s: RewardState, p: RewardParams) -> Array:
    return np.sum(np.maximum(s.feet_force[:, :, 2] - p.force_threshold, 0), axis=-1)


def feet_parallel(s: RewardState, p: RewardParams) -> Array:
    d = np.linalg.norm(s.feet_points[:, 0, :3, :2] - s.feet_points[:, 1, :3, :2], axis=-1)  # front, middle, hind
    return np.var(d, axis=-1)


def contact_momentum(s: RewardState, p: RewardParams) -> Array:
    return np.sum(np.abs(s.feet_vel[:, :, 2] * s.feet_force[:, :, 2]), axis=-1)


TERMS: dict[str, Callable[[RewardState, RewardParams], Array]] = {name: globals()[name] for name in REWARD_WEIGHTS}


def compute(s: RewardState, p: RewardParams, weights: dict[str, float]) -> tuple[Array, dict[str, Array]]:
    """(step reward (N,), weighted per-term rewards); terms with weight 0 are skipped."""
    parts = {name: w * s.dt * TERMS[name](s, p) for name, w in weights.items() if w != 0.0}
    total = np.sum(list(parts.values()), axis=0) if parts else np.zeros(len(s.q))
    return total, parts
