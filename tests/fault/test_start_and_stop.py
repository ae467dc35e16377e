"""The edges of a run: a driver that takes its time to start, and one that fails to stop. Neither
may latch a trip that did not happen nor leave the robot without a damping command."""
from __future__ import annotations

import asyncio
import time

from pimd.clock import RealtimeClock
from pimd.drivers.emulated import EmulatedDriver
from pimd.loop import ControlLoop
from pimd.modes import Mode


def test_a_slow_driver_start_is_not_an_overrun(robot, standing, stand_policy):
    """A GR-1 start enables the actuators and waits for the IMU (a second or so): the clock was
    built before it, and its first deadline had long passed when the first tick waited, so the robot
    sat in damp behind an 'overrun_streak' trip before anything was commanded. (A 0.1 s period here:
    a tick on a busy test machine is never that late, the 0.6 s start is 6 periods.)"""
    import copy
    emu = copy.deepcopy(standing)
    driver = EmulatedDriver(emu)
    start = driver.start

    def slow_start():
        start()
        time.sleep(0.6)

    driver.start = slow_start
    loop = ControlLoop(robot, driver, stand_policy, RealtimeClock(0.1, emu.step_tick))
    asyncio.run(loop.run(3))
    assert loop.safety.trips == [] and loop.clock.late_streak < robot.safety.overrun_streak_ticks
    assert loop.modes.mode == Mode.PASSIVE


def test_a_driver_that_fails_to_stop_still_gets_a_damping_command(robot, standing, stand_policy, caplog):
    """driver.stop() sends the exit damping; when it raises (the network went, the bus is off), the
    error escaped loop.run and the robot kept the stiff hold command it last got."""
    import logging

    from fault_harness import Harness

    h = Harness(robot, standing, stand_policy, Mode.HOLD, seed=4)

    def stop():
        raise OSError(101, "Network is unreachable")

    h.driver.stop = stop
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h.run(5)  # returns
    cmd = h.driver.written
    assert not cmd.kp.any() and (cmd.kd > 0).all() and h.loop.modes.mode == Mode.DAMP
    assert [t.monitor for t in h.loop.safety.trips] == ["tick_exception:OSError"]
    assert any(r.getMessage() == "driver stop failed" for r in caplog.records)


def test_a_restart_after_the_robot_was_up_starts_in_damp_not_limp(robot, standing, stand_policy, tmp_path, caplog):
    """systemd restarts pimd after a watchdog timeout or a crash (Restart=on-failure); the new
    process began in passive, zero torque, and dropped a robot still standing on its last command.
    Now the run that stood it up leaves a mark in $STATE_DIRECTORY, and the next start damps from
    the first state on, until an operator reset brings it to passive (and clears the mark)."""
    import logging

    from fault_harness import Harness

    from pimd.takeover import TakeoverGuard

    env = {"STATE_DIRECTORY": str(tmp_path)}

    def run(h: Harness, ticks: int) -> TakeoverGuard:
        guard = TakeoverGuard("h1", env)
        h.loop.modes.enter(Mode.PASSIVE, 0.0, "a fresh process")  # the harness starts from hold
        guard.apply(h.loop)
        h.every_tick.append(lambda h: guard.track(h.loop.modes.mode))
        h.run(ticks)
        return guard

    first = Harness(robot, standing, stand_policy, Mode.HOLD, seed=5)
    first.at(2, lambda h: h.loop.request("stand"))
    assert run(first, 6).previous is None and first.loop.modes.mode == Mode.STANDUP  # then killed
    assert (tmp_path / "h1.robot-up").read_text().startswith("standup since ")

    second = Harness(robot, standing, stand_policy, Mode.HOLD, seed=6)
    guard = run(second, 4)
    assert guard.previous.startswith("standup since ")
    assert all(r.mode == Mode.DAMP and not r.kp.any() and (r.kd > 0).all() for r in second.records)
    with caplog.at_level(logging.WARNING, logger="pimd"):
        assert not second.loop.request("stand")
    assert "request 'stand' ignored in mode damp (accepted in: passive)" in caplog.text  # the default log level shows it
    assert second.loop.request("reset") and second.loop.modes.mode == Mode.PASSIVE
    second.run(1)
    assert not (tmp_path / "h1.robot-up").exists()
    assert TakeoverGuard("h1", env).previous is None

    assert TakeoverGuard("h1", {}).path is None  # not under systemd: nothing marked


def test_an_estop_that_only_warns_is_refused_before_anything_moves(robot, standing, stand_policy):
    """`safety.reactions: {estop: warn}` turned the operator's e-stop into a log line: the robot
    walked on and pimd-ctl estop timed out. Stop and damp stay configurable."""
    import copy
    import dataclasses

    import pytest

    from pimd.clock import LockstepClock
    from pimd.errors import ConfigError

    emu = copy.deepcopy(standing)

    def loop_with(reaction: str) -> ControlLoop:
        cfg = dataclasses.replace(robot, safety=dataclasses.replace(robot.safety, reactions={"estop": reaction}))
        return ControlLoop(cfg, EmulatedDriver(emu), stand_policy, LockstepClock(stand_policy.contract.dt, emu.step_tick))

    with pytest.raises(ConfigError, match=r"h1.yaml: field 'safety.reactions.estop': 'warn' would make an operator's "
                                          r"e-stop a log line that stops nothing \(use stop or damp\)$"):
        loop_with("warn")
    assert loop_with("stop").safety.reaction_of("estop").name == "STOP"
