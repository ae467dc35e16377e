"""The daemon on the in-process MuJoCo robots (lockstep): stand-up, stand, damp, fall."""
import asyncio

import numpy as np
import pytest

from pimd.cli import default_policy
from pimd.emulated_run import Operator, build_emulated_loop, run_emulated
from pimd.modes import Mode
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain

ROBOTS = [("h1", None), ("gr1", "T1"), ("gr1", "T2")]


def _loop(robot, variant=None, terrain="flat"):
    cfg = load_robot_config(robot, variant)
    return build_emulated_loop(cfg, make_terrain(terrain), load_policy(default_policy(robot)))


def _run(loop, seconds, on_tick=None):
    asyncio.run(loop.run(int(round(seconds / loop.clock.period)), on_tick))


@pytest.mark.parametrize("robot,variant", ROBOTS)
def test_stands_30s_with_stand_policy(robot, variant):
    cfg = load_robot_config(robot, variant)
    res = run_emulated(cfg, make_terrain("flat"), load_policy(default_policy(robot)), 30.0)
    assert res["hoist_released_s"] is not None, "the hoist never let go"
    assert not res["fell"], res
    assert res["final_mode"] == "walk" and res["trips"] == []
    assert res["ticks"] == 1500
    assert res["base_height_min"] > cfg.nominal_base_height - 0.15
    assert abs(res["distance_x"]) < 0.1


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_standup_ramp_reaches_default_pose(robot):
    loop, emu = _loop(robot)
    _run(loop, 0.5)  # passive: the robot hangs limp on the hoist
    assert loop.modes.mode == Mode.PASSIVE
    start = emu.state(0.0).q
    default = np.array([loop.robot.default_pose[j] for j in loop.driver.joint_names])
    loop.request("stand")
    _run(loop, loop.robot.stand.standup_s + 0.5)
    assert loop.modes.mode == Mode.HOLD
    err = np.abs(emu.state(0.0).q - default)
    assert err.max() < 0.05, f"worst joint {loop.driver.joint_names[int(err.argmax())]} off by {err.max():.3f} rad"
    assert np.abs(start - default).max() > 0.05  # it really moved from a limp pose


def test_damp_on_request():
    loop, emu = _loop("h1")
    op = Operator(emu)
    _run(loop, 6.0, op)
    assert loop.modes.mode == Mode.WALK
    loop.request("damp")
    _run(loop, 0.1)
    cmd = loop.last_command
    assert loop.modes.mode == Mode.DAMP and np.all(cmd.kp == 0) and np.all(cmd.kd == loop.robot.stand.damping_kd)
    # leaving damp needs an explicit reset; walking is refused meanwhile
    assert not loop.request("walk")
    assert loop.request("reset") and loop.modes.mode == Mode.PASSIVE


@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_pushed_robot_falls_and_ends_in_damp(robot):
    loop, emu = _loop(robot)
    op = Operator(emu)
    _run(loop, 6.0, op)
    assert loop.modes.mode == Mode.WALK
    emu.push((600.0, 0.0, 0.0), ticks=10)
    _run(loop, 4.0, op)
    assert loop.modes.mode == Mode.DAMP
    trip = loop.safety.latched
    assert trip is not None and trip.monitor == "fall_tilt" and trip.value > loop.robot.safety.max_tilt_rad
    assert np.all(loop.last_command.kp == 0) and np.all(loop.last_command.kd > 0)  # damp, not limp


def test_the_emulated_run_clamps_to_the_services_velocity_limits():
    """The emulated run takes the services config's operator.limits for every velocity source, as
    the robot's run does (it clamped to the built-in limits, whatever the config said)."""
    from pimd.daemon_services import DaemonServices, ServicesConfig
    from pimd.operator_commands import VelocityLimits
    from pimd.operator_config import OperatorBusConfig

    cfg = load_robot_config("h1")
    limits = VelocityLimits(vx=(-0.1, 0.2), vy=(-0.05, 0.05), wz=(-0.3, 0.3))
    services = DaemonServices(cfg.robot, ServicesConfig(operator=OperatorBusConfig(limits=limits))).start()
    seen = []

    def script(lp):
        if lp.ticks == 1:
            lp.set_velocity(0.8, -0.4, 1.0)
        seen.append(lp.command.copy())

    try:
        run_emulated(cfg, make_terrain("flat"), load_policy(default_policy("h1")), 0.1, services=services,
                     sequence=script)
    finally:
        services.close()
    np.testing.assert_allclose(seen[-1], [0.2, -0.05, 0.3], atol=1e-6)
