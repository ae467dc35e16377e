"""Hardware-order joint arrays <-> motor arrays: the ankle slots mapped through the closed chain,
everything else untouched; both directions agree with each other and with finite differences."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from pimd.drivers.gr1.ankle import AnkleGeometry, AnklePair
from pimd.drivers.gr1.motor_space import ANKLE_SLOTS, MotorSpace
from pimd.robot_config import load_robot_config

VARIANTS = ("T1", "T2")


@pytest.fixture(params=VARIANTS)
def space(request):
    robot = load_robot_config("gr1", request.param)
    return robot, MotorSpace(robot.joint_names, AnkleGeometry.for_variant(request.param))


def ankle_grid(n: int = 5):
    for pitch, roll in itertools.product(np.linspace(-1.0, 0.5, n), np.linspace(-0.42, 0.42, n)):
        yield pitch, roll


def test_state_round_trip_over_the_workspace(space):
    robot, ms = space
    rng = np.random.default_rng(0)
    idx = ms.slots
    for pitch, roll in ankle_grid():
        q = rng.uniform(-0.5, 0.5, ms.n)
        q[idx[0]] = (pitch, roll)
        q[idx[1]] = (0.8 * pitch, -roll)
        dq, tau = rng.normal(size=ms.n), rng.normal(size=ms.n) * 10
        motors = ms.state_to_motors(q, dq, tau)
        assert not motors.clamped.any()
        back = ms.state_from_motors(motors.q, motors.dq, motors.tau)
        assert not back.clamped.any() and back.excess.max() == 0.0
        assert np.abs(back.q - q).max() < 1e-8
        assert np.abs(back.dq - dq).max() < 1e-7 and np.abs(back.tau - tau).max() < 1e-6
        others = np.setdiff1d(np.arange(ms.n), idx.ravel())
        assert np.array_equal(motors.q[others], q[others]) and np.array_equal(motors.tau[others], tau[others])


def test_motor_rates_and_torques_match_finite_differences_and_virtual_work(space):
    _, ms = space
    pair = AnklePair(ms.pair.geometry)
    q0 = np.zeros(ms.n)
    q0[ms.slots] = [[-0.3, 0.2], [-0.1, -0.25]]
    dq = np.zeros(ms.n)
    dq[ms.slots] = [[0.7, -0.4], [0.2, 0.9]]
    tau = np.zeros(ms.n)
    tau[ms.slots] = [[5.0, -2.0], [1.0, 3.0]]
    m = ms.state_to_motors(q0, dq, tau)
    h = 1e-6
    ahead = pair.inverse(q0[ms.slots] + h * dq[ms.slots]).motors
    behind = pair.inverse(q0[ms.slots] - h * dq[ms.slots]).motors
    assert np.abs(m.dq[ms.slots] - (ahead - behind) / (2 * h)).max() < 1e-6
    # same power on both sides: tau_joint . dq_joint = tau_motor . dq_motor
    assert np.isclose(tau[ms.slots].ravel() @ dq[ms.slots].ravel(), m.tau[ms.slots].ravel() @ m.dq[ms.slots].ravel())


def test_commands_map_targets_and_pass_gains_straight(space):
    robot, ms = space
    names = robot.joint_names
    q = np.array([robot.default_pose[j] for j in names])
    q[ms.slots] = [[-0.4, 0.15], [0.2, -0.3]]
    kp = np.array([robot.stand.kp[j] for j in names])
    kd = np.array([robot.stand.kd[j] for j in names])
    cmd = ms.command_to_motors(q, np.zeros(ms.n), kp, kd, np.zeros(ms.n))
    assert not cmd.clamped.any()
    assert np.array_equal(cmd.kp, kp) and np.array_equal(cmd.kd, kd)  # upper motor: pitch gains, lower: roll gains
    assert np.allclose(cmd.q[ms.slots], ms.pair.inverse(q[ms.slots]).motors)
    # the robot's side (a serial-ankle emulator): the motors' PD laws seen from the joints
    seen = ms.command_from_motors(cmd.q, cmd.dq, cmd.kp, cmd.kd, cmd.tau)
    assert np.abs(seen.q - q).max() < 1e-8
    j = ms.pair.jacobian(q[ms.slots])
    for side in (0, 1):
        k_joint = j[side].T @ np.diag(kp[ms.slots[side]]) @ j[side]
        assert np.allclose(seen.kp[ms.slots[side]], np.diag(k_joint), rtol=1e-6)


def test_targets_outside_the_workspace_are_clamped_and_flagged(space):
    robot, ms = space
    q = np.zeros(ms.n)
    q[ms.slots] = [[1.4, 0.0], [-0.2, -0.9]]  # pitch beyond +0.52 on the left, roll beyond -0.44 on the right
    cmd = ms.command_to_motors(q, np.zeros(ms.n), np.ones(ms.n), np.ones(ms.n), np.zeros(ms.n))
    assert cmd.clamped.tolist() == [True, True]
    limits = robot.limits
    reachable = np.array([[limits["l_ankle_pitch"].upper, 0.0], [-0.2, limits["r_ankle_roll"].lower]])
    assert np.allclose(cmd.q[ms.slots], ms.pair.inverse(reachable).motors)


def test_every_gr1_config_ankle_slot_is_a_hardware_joint():
    robot = load_robot_config("gr1")
    assert all(j in robot.joint_names for pair in ANKLE_SLOTS for j in pair)
