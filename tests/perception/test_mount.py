"""The LiDAR's pose on the base through the measured joints, and gravity alignment while the
sensor turns (a GR-1 head moving during stand-up)."""
import math

import numpy as np
import pytest

from pimd.errors import ConfigError
from pimd.perception.frames import ImuSample
from pimd.perception.geometry import so3_exp
from pimd.perception.mount import MountKinematics
from pimd.perception.odometry import GravityAligner, InlineOdometry
from pimd.perception.pipeline import PerceptionConfig, PerceptionCore, base_from_sensor
from pimd.robot_config import load_robot_config


@pytest.fixture(scope="module")
def gr1():
    return load_robot_config("gr1")


def angle_deg(r: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(r) - 1) / 2, -1, 1)))


def test_head_pitch_turns_the_sensor_on_the_base(gr1):
    mount = MountKinematics(gr1)
    t0 = mount.base_from_sensor()
    np.testing.assert_allclose(t0, base_from_sensor(gr1))
    q = mount.default_q.copy()
    q[gr1.joint_names.index("head_pitch")] += 0.3
    t1 = mount.base_from_sensor(q)
    assert abs(angle_deg(t0[:3, :3].T @ t1[:3, :3]) - math.degrees(0.3)) < 1e-6
    q = mount.default_q.copy()
    q[gr1.joint_names.index("l_knee_pitch")] += 0.5  # not on the chain base -> head
    np.testing.assert_allclose(mount.base_from_sensor(q), t0, atol=1e-12)
    with pytest.raises(ValueError, match="expected 32"):
        mount.base_from_sensor(np.zeros(3))


def test_joint_positions_in_the_drivers_order(gr1):
    names = tuple(reversed(gr1.joint_names))  # a driver's own order (H1: hardware slots)
    mine, theirs = MountKinematics(gr1), MountKinematics(gr1, names)
    q = mine.default_q.copy()
    q[gr1.joint_names.index("waist_yaw")] = 0.4
    np.testing.assert_allclose(theirs.base_from_sensor(q[::-1]), mine.base_from_sensor(q), atol=1e-12)
    with pytest.raises(ConfigError, match="joint 'nope'"):
        MountKinematics(gr1, ("nope",) + names[1:])


def test_core_takes_measured_joints_and_counts_bad_ones(gr1):
    cfg = PerceptionConfig()
    core = PerceptionCore(cfg, MountKinematics(gr1), InlineOdometry(cfg.odometry))
    before = core.tracker.t_sb.copy()
    q = core.mount.default_q.copy()
    q[gr1.joint_names.index("waist_pitch")] += 0.2
    core.set_joints(q)
    assert not np.allclose(core.tracker.t_sb, before)
    core.set_joints(np.full_like(q, np.nan))
    core.set_joints(q[:5])
    assert core.counts["joint_updates"] == 1 and core.counts["bad_joints"] == 2


def turning(rate: np.ndarray, n: int, t0_ns: int = 0, r0: np.ndarray = np.eye(3)):
    """IMU samples (200 Hz) of a sensor turning at `rate` (sensor frame) from r0 (world <-
    sensor), at rest otherwise: the specific force is gravity's reaction in the sensor frame."""
    out, r = [], r0.copy()
    for k in range(n):
        if k:
            r = r @ so3_exp(rate * 0.005)
        out.append(ImuSample(t0_ns + k * 5_000_000, rate.copy(), r.T @ np.array([0.0, 0.0, 1.0])))
    return out, r


def test_gravity_waits_for_a_calm_window_and_follows_a_slow_turn():
    al = GravityAligner(100, max_rate=0.5)
    swing, r = turning(np.array([0.0, 1.2, 0.0]), 60)  # a limp head swinging: not averaged
    for s in swing:
        al.add(s)
    assert not al.done
    slow, r = turning(np.array([0.0, 0.3, 0.0]), 100, t0_ns=300_000_000, r0=r)  # 0.5 s of a slow ramp
    for s in slow:
        al.add(s)
    assert al.done and al.t_ns == slow[-1].t_ns
    truth = r.T @ np.array([0.0, 0.0, 1.0])  # gravity's reaction in the last sample's frame
    err = math.degrees(math.acos(al.mean_acc @ truth / np.linalg.norm(al.mean_acc)))
    plain = np.mean([s.acc for s in slow], axis=0)
    plain_err = math.degrees(math.acos(plain @ truth / np.linalg.norm(plain)))
    assert err < 0.1 and plain_err > 3.0  # the turn over the window (8.6 deg) is taken out
    np.testing.assert_allclose(al.gyro_bias, 0.0)  # turning, not a bias
