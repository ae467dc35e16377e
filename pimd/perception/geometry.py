"""Small rigid-body helpers shared by the perception modules (rotation matrices, 4x4 poses)."""
from __future__ import annotations

import math

import numpy as np


def rot_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (URDF convention of the config's `rpy`)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w (Rodrigues)."""
    th = float(np.linalg.norm(w))
    k = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-9:
        return np.eye(3) + k
    return np.eye(3) + math.sin(th) / th * k + (1 - math.cos(th)) / th ** 2 * (k @ k)


def so3_log(r: np.ndarray) -> np.ndarray:
    """Rotation vector of the rotation matrix r (angles below pi)."""
    c = min(1.0, max(-1.0, (float(np.trace(r)) - 1.0) / 2.0))
    th = math.acos(c)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v / 2.0 if th < 1e-6 else v * (th / (2.0 * math.sin(th)))


def pose(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


def inv_pose(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    r = t[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def gravity_frame(up: np.ndarray) -> np.ndarray:
    """Rotation R (map <- sensor) whose map z is the direction `up` (sensor frame) and whose
    map x is the sensor x axis projected on the horizontal plane (the sensor y axis if x is
    near vertical): gravity aligned, heading kept, whatever way up the sensor is mounted."""
    z = np.asarray(up, dtype=float) / np.linalg.norm(up)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - (ref @ z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def yaw_of_rot(r: np.ndarray) -> float:
    return math.atan2(r[1, 0], r[0, 0])
