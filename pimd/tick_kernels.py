"""The control tick's arithmetic as compiled loops (numba), one call per step of the tick.

Each numpy call inside the tick costs 1.5-3 us once the physics and the network have evicted
the caches, and the tick needed ~55 of them; a compiled loop does one step's work in one call.
The arithmetic is the numpy formulation's, in the same dtypes and order (no fast-math, no
fused multiply-add), so results are bit-identical; tests/core/test_tick_paths.py checks that.

Signatures are explicit: everything compiles at import (or loads from numba's cache, kept
like __pycache__ beside this file or under NUMBA_CACHE_DIR), never in a tick. Arrays are
float64 unless named otherwise; a driver handing over another dtype is a TypeError, which
the loop turns into a damp."""
from __future__ import annotations

import math

import numba
import numpy as np

_T = numba.types
# inputs are read-only types: numba then takes writable and read-only arrays (frombuffer views,
# shared constants) alike, at no extra dispatch cost; outputs are writable
_R8, _R4, _RI = (_T.Array(t, 1, "A", readonly=True) for t in (_T.float64, _T.float32, _T.intp))
_F8, _F4 = _T.float64[:], _T.float32[:]


def _compile(*signatures):
    """Eager, cached where numba can write its cache, compiled per process where it cannot."""
    def wrap(fn):
        try:
            return numba.njit(list(signatures), cache=True, nogil=True)(fn)
        except RuntimeError:  # no writable cache location (read-only install, no home)
            return numba.njit(list(signatures), cache=False, nogil=True)(fn)
    return wrap


@numba.njit(inline="always")
def _finite(x) -> bool:
    for v in x:
        if not np.isfinite(v):
            return False
    return True


@numba.njit(inline="always")
def _joint_excess(q, dq, q_low, q_high, dq_max):
    i_lim, i_vel, worst_lim, worst_vel = -1, -1, 0.0, 0.0
    for k in range(q.shape[0]):
        e = max(q_low[k] - q[k], q[k] - q_high[k])
        if e > worst_lim:
            i_lim, worst_lim = k, e
        e = abs(dq[k]) - dq_max[k]
        if e > worst_vel:
            i_vel, worst_vel = k, e
    return i_lim, i_vel


# A base orientation's quaternion norm may be off 1 by this much (float32 sensors: 1e-7). A zero
# quaternion reads as upright (gravity straight down) and a scaled one as a wrong gravity: a
# broken IMU or driver, and the tilt check would never fire on it.
QUAT_NORM_TOL = 0.05


@_compile(_T.Tuple((_T.boolean, _T.float64, _T.intp, _T.intp))(_R8, _R8, _R8, _R8, _R8, _R8, _R8, _F8))
def scan_state(q, dq, quat_wxyz, gyro, q_low, q_high, dq_max, gravity):
    """A state's checks in one pass: (usable, tilt, joint furthest past its position limits,
    joint furthest past its velocity limit), with the projected gravity R^T (0, 0, -1) written
    into `gravity`. Excess: max(q_low - q, q - q_high) and |dq| - dq_max; -1 when no joint is
    past, the first on ties. Not usable (an array not of the robot's size, a value not finite, or
    the quaternion's norm more than QUAT_NORM_TOL from 1): nothing written, (False, nan, -1, -1)."""
    n = q_low.shape[0]
    if q.shape[0] != n or dq.shape[0] != n or quat_wxyz.shape[0] != 4 or gyro.shape[0] != 3:
        return False, np.nan, -1, -1
    if not (_finite(q) and _finite(dq) and _finite(quat_wxyz) and _finite(gyro)):
        return False, np.nan, -1, -1
    w, x, y, z = quat_wxyz[0], quat_wxyz[1], quat_wxyz[2], quat_wxyz[3]
    if abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) > QUAT_NORM_TOL:
        return False, np.nan, -1, -1
    gravity[0] = -2.0 * (x * z - w * y)
    gravity[1] = -2.0 * (y * z + w * x)
    gravity[2] = -(1.0 - 2.0 * (x * x + y * y))
    c = -gravity[2]
    c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
    i_lim, i_vel = _joint_excess(q, dq, q_low, q_high, dq_max)
    return True, math.acos(c), i_lim, i_vel


# the terms push_step writes, in the order of their starts in its layout
STEP_TERMS = ("commands", "base_ang_vel", "projected_gravity", "joint_pos", "joint_vel", "last_action", "gait_clock")


@_compile(_T.boolean(_T.float32[:, ::1], _T.intp, _T.intp, _T.intp, _T.boolean, _RI, _R4, _R8, _R8, _R8, _R8, _R4,
                     _R8, _T.Array(_T.float32, 2, "C", readonly=True)))
def push_step(ring, k, window, H, fill, layout, command, gyro, gravity, q_hw, dq_hw, last_action, clock, consts):
    """One observation step into ring rows k and k + H (every row when `fill`): commands, angular
    velocity, gravity, q - default, dq, last action, gait clock, then scaled and clipped in float32.
    `layout`: the STEP_TERMS' starts in the step (-1: a term the contract does not have), then the
    hardware index of each policy joint; `consts` rows: scale, low, high (per step value), default
    joint positions (first n). Returns whether the H rows from `window` on (the history the policy
    sees) are all finite."""
    scale, low, high, default = consts[0], consts[1], consts[2], consts[3]
    c0, g0, p0, q0, d0, a0, k0 = layout[0], layout[1], layout[2], layout[3], layout[4], layout[5], layout[6]
    idx = layout[7:]
    s = ring[k]
    for i in range(3):
        if c0 >= 0:
            s[c0 + i] = command[i]
        if g0 >= 0:
            s[g0 + i] = gyro[i]
        if p0 >= 0:
            s[p0 + i] = gravity[i]
    for i in range(idx.shape[0]):
        j = idx[i]
        if q0 >= 0:
            s[q0 + i] = q_hw[j] - default[i]  # in float64, then stored as float32 (numpy's casting)
        if d0 >= 0:
            s[d0 + i] = dq_hw[j]
        if a0 >= 0:
            s[a0 + i] = last_action[i]
    if k0 >= 0:
        s[k0] = clock[0]
        s[k0 + 1] = clock[1]
    for i in range(s.shape[0]):
        v = s[i] * scale[i]
        if v < low[i]:  # comparisons: a nan stays nan, as through np.maximum/np.minimum
            v = low[i]
        if v > high[i]:
            v = high[i]
        s[i] = v
    if fill:
        for r in range(ring.shape[0]):
            if r != k:
                ring[r] = s
    else:
        ring[k + H] = s
    for r in range(window, window + H):
        for v in ring[r]:
            if not np.isfinite(v):
                return False
    return True


@_compile(_T.boolean(_R8, _T.float64, _T.float64, _T.float64, _T.float64, _F4),
          _T.boolean(_R4, _T.float64, _T.float64, _T.float64, _T.float64, _F4))
def encode_heights(terrain_z, base_z, offset, clip, scale, out):
    """clip(z - base_z - offset, +-clip) * scale in float64, stored as float32. Returns whether
    every height is finite (a nan stays nan through the clip); False, and NaN written, when
    there are not as many heights as `out` holds."""
    if terrain_z.shape[0] != out.shape[0]:
        out[:] = np.nan
        return False
    finite = np.isfinite(base_z)
    for i in range(terrain_z.shape[0]):
        finite &= np.isfinite(terrain_z[i])
        r = np.float64(terrain_z[i]) - base_z
        r -= offset
        if r < -clip:
            r = -clip
        if r > clip:
            r = clip
        out[i] = r * scale
    return finite


@_compile(_T.boolean(_R4, _R8, _R8, _F4, _R8, _R8, _R8, _R8, _F8),
          _T.boolean(_R8, _R8, _R8, _F4, _R8, _R8, _R8, _R8, _F8))
def action_targets(raw, clip_low, clip_high, last_action, scale, default, lower, upper, out):
    """False (nothing written) if there is not one action per target or an action is not finite.
    Else the action clipped to [clip_low, clip_high] into `last_action` (float32) and the joint
    targets default + scale * clip(a) inside [lower, upper] into `out`. The clip runs in float64:
    rounding is monotone, so storing the float64 clip of a float32 value gives the float32 clip
    against float32 bounds."""
    if raw.shape[0] != out.shape[0] or last_action.shape[0] != out.shape[0]:
        return False
    for v in raw:
        if not np.isfinite(v):
            return False
    for i in range(raw.shape[0]):
        t = min(max(np.float64(raw[i]), clip_low[i]), clip_high[i])
        last_action[i] = t
        t = t * scale[i]
        t = t + default[i]
        out[i] = min(max(t, lower[i]), upper[i])
    return True


@_compile(_T.intp(_R8, _R8, _R8, _R8, _R8, _R8, _R8, _R8, _T.int64[::1]))
def torque_streaks(q_cmd, q, kp, dq_cmd, dq, kd, tau_ff, tau_sat, streak):
    """The motors' PD law kp (q_cmd - q) + kd (dq_cmd - dq) + tau_ff per joint; a joint's streak
    grows while |tau| >= tau_sat and is 0 otherwise. Returns the joint with the longest streak."""
    best = 0
    for i in range(q.shape[0]):
        tau = (q_cmd[i] - q[i]) * kp[i]
        tau += (dq_cmd[i] - dq[i]) * kd[i]
        tau += tau_ff[i]
        streak[i] = streak[i] + 1 if abs(tau) >= tau_sat[i] else 0
        if streak[i] > streak[best]:
            best = i
    return best


@_compile(_T.void(_F8, _R8, _R8, _RI, _RI))
def load_qpos(qpos, quat_wxyz, q, idx, qadr):
    """The free joint's orientation and the joint positions q[idx] into MjData.qpos[qadr]."""
    for i in range(4):
        qpos[3 + i] = quat_wxyz[i]
    for i in range(idx.shape[0]):
        qpos[qadr[i]] = q[idx[i]]


@_compile(_T.float64(_R8, _R8, _RI, _R8, _R8))
def lowest_point(geom_xmat, geom_xpos, point_geom, points, radius):
    """Lowest world z of spheres of `radius` about `points` (3 per point, in the frame of geom
    `point_geom`): centre z + R[2, :] . p - r per point (pimd.kinematics.support_points)."""
    low = np.inf
    for k in range(point_geom.shape[0]):
        g = point_geom[k]
        r = 9 * g + 6
        z = geom_xpos[3 * g + 2] + (geom_xmat[r] * points[3 * k] + geom_xmat[r + 1] * points[3 * k + 1]
                                    + geom_xmat[r + 2] * points[3 * k + 2]) - radius[k]
        if z < low:
            low = z
    return low
