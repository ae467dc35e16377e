"""The emulated robot against the facts and against training, from hand-computed expectations:
physics time per control tick, the motors' limits, the command a motor keeps."""
from __future__ import annotations

import asyncio
import dataclasses

import pytest

from pimd.cli import default_policy
from pimd.drivers.emulator import EmulatorConfig
from pimd.emulated_run import build_emulated_loop
from pimd.errors import PimdError
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain


def _policy_at(dt: float, decimation: int):
    policy = load_policy(default_policy("h1"))
    policy.contract = dataclasses.replace(policy.contract, dt=dt, decimation=decimation)
    return policy


@pytest.mark.parametrize("dt,decimation", [(0.01, 5), (0.025, 5), (0.02, 4)])
def test_robot_time_per_tick_is_the_policys_period_split_as_in_training(dt, decimation):
    """On the robot a tick lasts the contract's dt; training stepped decimation physics steps of
    dt / decimation (TrainEnv refuses any other split). The emulator ran 0.002 s x 10 whatever
    the policy: a 100 Hz policy saw the world move twice as fast as it does."""
    loop, emu = build_emulated_loop(load_robot_config("h1"), make_terrain("flat"), _policy_at(dt, decimation),
                                    heights="ground-truth")
    asyncio.run(loop.run(20))
    assert emu.time == pytest.approx(20 * dt, abs=1e-9)
    assert emu.model.opt.timestep == pytest.approx(dt / decimation)
    assert emu.cfg.decimation == decimation


def test_an_emulator_config_whose_period_is_not_the_policys_is_refused():
    with pytest.raises(PimdError, match="0.02 s.*0.01 s"):
        build_emulated_loop(load_robot_config("h1"), make_terrain("flat"), _policy_at(0.01, 5),
                            emulator_cfg=EmulatorConfig(physics_dt=0.002, decimation=10), heights="ground-truth")


def _h1_emulator():
    from pimd.drivers.emulator import Emulator

    robot = load_robot_config("h1")
    return robot, Emulator(robot, make_terrain("flat"), EmulatorConfig(joint_pos_noise=0.0, joint_vel_noise=0.0))


def _one_joint_command(emu, joint: str, q: float, kp: float, kd: float = 0.0):
    import numpy as np

    from pimd.drivers.base import JointCommand

    i = emu.joint_names.index(joint)
    cmd = JointCommand(q=emu.default_q.copy(), dq=np.zeros(emu.n), kp=np.full(emu.n, 100.0), kd=np.full(emu.n, 5.0),
                       tau_ff=np.zeros(emu.n))
    cmd.q[i], cmd.kp[i], cmd.kd[i] = q, kp, kd
    return i, cmd


def test_a_motor_cannot_drive_its_joint_past_its_rated_speed():
    """facts (unitree-h1.md, Limits): the elbow turns at most 20 rad/s with 18 N*m. A saturated
    step to the far end of the elbow's range ran the light forearm up to ~50 rad/s: a driver that
    sends such a step was never shown the motor stopping at its speed limit."""
    robot, emu = _h1_emulator()
    joint = "left_elbow_joint"
    i, cmd = _one_joint_command(emu, joint, robot.limits[joint].upper, kp=1000.0)
    emu.apply(cmd)
    top = 0.0
    for _ in range(150):  # 0.3 s
        emu.step(1)
        top = max(top, abs(float(emu.data.qvel[emu.vadr[i]])))
    assert top <= robot.limits[joint].velocity * 1.1, top  # one physics step of full torque past it (~1 rad/s)


def test_past_its_speed_a_motor_still_brakes():
    """The limit takes away drive in the direction of motion only: braking torque stays."""
    robot, emu = _h1_emulator()
    joint = "left_elbow_joint"
    v = robot.limits[joint].velocity
    for target, want in ((robot.limits[joint].upper, 0.0), (robot.limits[joint].lower, -robot.limits[joint].effort)):
        i, cmd = _one_joint_command(emu, joint, target, kp=1000.0)
        emu.data.qvel[emu.vadr[i]] = 1.2 * v
        emu.apply(cmd)
        emu.step(1)
        assert emu.tau[i] == pytest.approx(want), (target, emu.tau[i])


@pytest.mark.parametrize("bad", ["nan", "huge", "short"])
def test_a_bad_command_is_damping_and_a_fault_as_from_the_robots_drivers(bad):
    """H1Driver and GR1Driver.write send damping for a non-finite, past-COMMAND_VALUE_MAX or
    misshapen command and report a 'bad_command' fault (the safety trips on it). The in-process
    driver applied it as it was: NaN torques MuJoCo silently zeroed (no trip), a short array
    raised out of the physics step."""
    import numpy as np

    from pimd.drivers.base import COMMAND_VALUE_MAX, JointCommand
    from pimd.drivers.emulated import EmulatedDriver

    robot, emu = _h1_emulator()
    driver = EmulatedDriver(emu)
    driver.start()
    n = emu.n
    cmd = JointCommand(q=emu.default_q.copy(), dq=np.zeros(n), kp=np.full(n, 100.0), kd=np.full(n, 2.0),
                       tau_ff=np.zeros(n))
    if bad == "nan":
        cmd.q[3] = np.nan
    elif bad == "huge":
        cmd.kp[0] = 2 * COMMAND_VALUE_MAX
    else:
        cmd.tau_ff = np.zeros(n - 1)
    driver.write(cmd)
    emu.step_tick()  # raised for the short command
    applied = emu.cmd
    assert not applied.kp.any() and np.all(applied.kd == robot.stand.damping_kd)
    assert np.all(np.isfinite(emu.tau))
    faults = driver.poll_faults()
    assert [f.kind for f in faults] == ["bad_command"] and driver.poll_faults() == []
    assert driver.stats()["bad_commands"] == 1
