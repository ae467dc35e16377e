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
