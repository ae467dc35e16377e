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
