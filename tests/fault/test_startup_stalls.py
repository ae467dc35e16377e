"""A 150 ms stall in each start-up step in turn (driver start, recorder start, the first state, a
passive tick), on the real-time clock over a time source of the
test's own, so each stall is exactly 150 ms however busy the machine: the robot still stands up.
Only a stall in the stand-up itself, when the robot is commanded to move, latches; the trip line says
why. (On a robot, one late tick among the first came 100-160 ms late and latched `overrun_streak` in
passive: a stand was refused until an operator reset.)"""
from __future__ import annotations

import asyncio
import logging

import pytest

from pimd.clock import RealtimeClock
from pimd.daemon_services import DaemonServices, ServicesConfig
from pimd.emulated_run import build_emulated_loop
from pimd.modes import Mode
from pimd.recorder import RecorderConfig, _RotatingWriter
from pimd.sdnotify import Notifier
from pimd.terrain import make_terrain

STALL_S = 0.15  # after a tick's start: the next deadline missed by 130 ms, a streak of 7
STAND_AT = 10  # tick of the operator's stand request
TICKS = 160  # 3.2 s: past the 2 s stand-up ramp


class FakeTime:
    """Moves when the clock sleeps or spins (10 us a reading) and when a step stalls."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-5
        return self.t

    async def sleep(self, s: float) -> None:
        self.t += s


def run_with_stall(robot, stand_policy, tmp_path, monkeypatch, step: str):
    loop, emu = build_emulated_loop(robot, make_terrain("flat"), stand_policy)
    fake = FakeTime()

    def stall() -> None:
        fake.t += STALL_S

    loop.clock = RealtimeClock(loop.clock.period, emu.step_tick, time_source=fake, sleep=fake.sleep)
    services = DaemonServices("h1", ServicesConfig(recording=RecorderConfig(enabled=True, directory=str(tmp_path))),
                              Notifier({})).start()
    if step == "driver_start":
        start = loop.driver.start
        loop.driver.start = lambda: (start(), stall())
    if step == "recorder_start":
        opened = _RotatingWriter.open
        monkeypatch.setattr(_RotatingWriter, "open", lambda self: (opened(self), stall()))
    if step == "first_state":
        read = loop.driver.read

        def first_read():
            s = read()
            if s is not None and loop.state is None:
                stall()
            return s

        loop.driver.read = first_read

    def on_tick(lp) -> None:
        services.on_tick(lp)
        if lp.ticks == STAND_AT:
            lp.request("stand")
        if (step == "passive_tick" and lp.ticks == 3) or (step == "standup_tick" and lp.ticks == STAND_AT + 5):
            stall()

    try:
        asyncio.run(loop.run(TICKS, on_tick))
    finally:
        services.close()
    return loop


@pytest.mark.parametrize("step", ["driver_start", "recorder_start", "first_state", "passive_tick"])
def test_a_stall_in_a_start_up_step_does_not_keep_the_robot_from_standing(step, robot, stand_policy, tmp_path,
                                                                          monkeypatch, caplog):
    with caplog.at_level(logging.WARNING, logger="pimd"):
        loop = run_with_stall(robot, stand_policy, tmp_path, monkeypatch, step)
    assert loop.safety.trips == [] and loop.safety.latched is None
    assert [m for _, m, _ in loop.modes.history][:2] == ["standup", "hold"], loop.modes.history
    late = [r.getMessage() for r in caplog.records if "overrun_streak" in r.getMessage()]
    if step == "passive_tick":  # the one stall after the schedule began: logged, and why it is not latched
        assert loop.clock.overruns == 1 and loop.clock.late_max_s >= STALL_S - loop.clock.period
        assert late == ["'overrun_streak' in passive: value 7 vs threshold 5 (tick 3), not latched: nothing is "
                        "commanded to move (checked again from the stand-up on)"], late
    else:  # before the first deadline, or none: no tick was late
        assert loop.clock.overruns == 0 and late == [], late


def test_a_stall_in_the_stand_up_latches_and_says_why(robot, stand_policy, tmp_path, monkeypatch, caplog):
    """Commanded to move, 150 ms without a command is what the monitor is for: damp, latched."""
    with caplog.at_level(logging.WARNING, logger="pimd"):
        loop = run_with_stall(robot, stand_policy, tmp_path, monkeypatch, "standup_tick")
    assert [t.monitor for t in loop.safety.trips] == ["overrun_streak"] and loop.modes.mode == Mode.DAMP
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert errors == [f"safety trip 'overrun_streak': value 7 vs threshold 5 -> damp (tick {STAND_AT + 5})"], errors
    assert not loop.request("stand")  # until the operator's reset
