"""Errors around the tick rather than in one monitor: a fault that persists, a driver that cannot
even damp, a clock that fails, a stop signal, and requests that come too early. Each ends with
the robot damped (or refused) and a log that says why once, not once per tick."""
from __future__ import annotations

import asyncio
import logging
import os
import signal
import time

import numpy as np

from fault_harness import Harness
from fault_injectors import FaultyDriver, stale
from pimd.clock import LockstepClock
from pimd.drivers.emulated import EmulatedDriver
from pimd.loop import ControlLoop
from pimd.modes import Mode
from pimd.safety import FAULT_WARN_EVERY_TICKS


def raise_on_read(h: Harness) -> None:
    def fault(s):
        raise RuntimeError("injected driver bug")

    h.driver.state_fault = fault


def test_a_persistent_tick_error_logs_its_traceback_once(robot, standing, stand_policy, caplog):
    h = Harness(robot, standing, stand_policy, Mode.WALK, seed=1)
    h.at(5, raise_on_read)
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h.run(5 + 2 * FAULT_WARN_EVERY_TICKS + 10)
    loop = h.loop
    tracebacks = [r for r in caplog.records if r.exc_info is not None]
    assert len(tracebacks) == 1 and tracebacks[0].getMessage() == "control tick failed"
    again = [r.getMessage() for r in caplog.records if "failed again" in r.getMessage()]
    assert again == [f"control tick failed again ({n} times): RuntimeError: injected driver bug"
                     for n in (FAULT_WARN_EVERY_TICKS, 2 * FAULT_WARN_EVERY_TICKS)]
    assert [t.monitor for t in loop.safety.trips] == ["tick_exception:RuntimeError"]
    assert all(r.mode == Mode.DAMP and not r.kp.any() and (r.kd > 0).all() for r in h.records[5:])
    assert len(h.records) == h.ticks_run  # the after-tick work ran after every failed tick too


def test_a_driver_that_cannot_write_does_not_end_the_loop(robot, standing, stand_policy, caplog):
    h = Harness(robot, standing, stand_policy, Mode.HOLD, seed=2)
    inner = h.driver.inner

    def broken(h: Harness) -> None:
        def write(cmd):
            raise OSError(101, "Network is unreachable")

        inner.write = write  # the driver's own write: the damping command fails as well

    h.at(8, broken)
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h.run(40)  # returns: nothing escapes loop.run
    assert len(h.records) == 40
    assert h.loop.modes.mode == Mode.DAMP
    assert [t.monitor for t in h.loop.safety.trips] == ["tick_exception:OSError"]
    assert sum("damping command not sent: OSError" in r.getMessage() for r in caplog.records) == 1


def test_a_failing_clock_ends_the_run_damped(robot, standing, stand_policy, caplog):
    h = Harness(robot, standing, stand_policy, Mode.WALK, seed=3)
    clock = h.clock.inner

    def physics_failed() -> None:
        raise RuntimeError("mj_step: simulation unstable")

    h.at(6, lambda h: setattr(clock, "advance", physics_failed))
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h.run(50)
    assert len(h.records) == 6  # the wait after tick 5 failed: time could not advance, no tick 6
    assert h.loop.modes.mode == Mode.DAMP
    assert [t.monitor for t in h.loop.safety.trips] == ["tick_exception:RuntimeError"]
    assert any(r.getMessage() == "clock failed" and r.exc_info for r in caplog.records)
    # the driver's stop() (the run's exit path) keeps the robot damped
    assert not h.emu.cmd.kp.any() and (h.emu.cmd.kd > 0).all()


def test_a_stop_signal_ends_the_run_in_damp(robot, standing, stand_policy, caplog):
    h = Harness(robot, standing, stand_policy, Mode.WALK, seed=4)
    h.at(10, lambda h: os.kill(os.getpid(), signal.SIGTERM))
    with caplog.at_level(logging.WARNING, logger="pimd"):
        h.run(200)
    assert h.loop.stop_requested and len(h.records) < 20
    assert h.loop.modes.mode == Mode.DAMP and h.loop.modes.history[-1][1:] == ("damp", "stop signal")
    assert any("stop requested by signal" in r.getMessage() for r in caplog.records)
    assert not h.emu.cmd.kp.any() and (h.emu.cmd.kd > 0).all()


def test_stand_is_refused_until_the_robot_has_sent_a_state(robot, standing, stand_policy, caplog):
    import copy

    emu = copy.deepcopy(standing)
    driver = FaultyDriver(EmulatedDriver(emu))
    driver.state_fault = stale  # nothing from the robot yet
    loop = ControlLoop(robot, driver, stand_policy, LockstepClock(stand_policy.contract.dt, emu.step_tick))
    loop.tick()
    with caplog.at_level(logging.WARNING, logger="pimd"):
        assert not loop.request("stand")
    assert loop.modes.mode == Mode.PASSIVE
    assert any(r.getMessage() == "request 'stand' refused: no state from the robot yet" for r in caplog.records)
    driver.state_fault = None
    emu.step_tick()
    loop.tick()
    assert loop.request("stand") and loop.modes.mode == Mode.STANDUP
    loop.tick()  # the ramp starts from the measured pose, not the default one
    np.testing.assert_allclose(driver.written.q, loop.state.q, atol=0.05)


def test_an_error_before_the_first_state_commands_nothing(robot, standing, stand_policy, caplog):
    """No robot heard, no command: the damping of an error path must not take over a robot that never answered."""
    import copy

    emu = copy.deepcopy(standing)
    driver = FaultyDriver(EmulatedDriver(emu))
    driver.state_fault = stale  # nothing from the robot yet
    loop = ControlLoop(robot, driver, stand_policy, LockstepClock(stand_policy.contract.dt, emu.step_tick))

    def after_tick(lp):
        raise RuntimeError("injected status-line bug")

    with caplog.at_level(logging.WARNING, logger="pimd"):
        asyncio.run(loop.run(5, after_tick))
    assert driver.written is None
    assert loop.modes.mode == Mode.DAMP and [t.monitor for t in loop.safety.trips] == ["tick_exception:RuntimeError"]
    assert any(r.getMessage() == "after-tick work failed" and r.exc_info for r in caplog.records)


def test_walk_after_hold_sees_the_held_pose_as_action_zero(robot, standing, stand_policy):
    """Training starts every episode at the default pose with last action 0: so must a walk after a hold."""
    h = Harness(robot, standing, stand_policy, Mode.WALK, seed=5)
    h.policy.action_fault = lambda raw: np.full_like(raw, 0.05)
    seen = []
    inner_act = h.policy.act

    def act(obs, heights=None):
        seen.append(obs.copy())
        return inner_act(obs, heights)

    h.policy.act = act
    c = stand_policy.contract
    start = sum(t.dim for t in c.obs_terms[:[t.name for t in c.obs_terms].index("last_action")])
    last_action = slice(start, start + c.n_actions)  # of the newest step (newest first)
    h.run(10)
    assert np.allclose(seen[-1][last_action], 0.05)
    assert h.loop.request("hold")
    h.run(5)
    assert h.loop.request("walk")
    h.run(1)
    assert np.allclose(seen[-1][last_action], 0.0)


def test_a_second_interrupt_does_not_cut_the_exit_damping_short(robot, standing, stand_policy):
    h = Harness(robot, standing, stand_policy, Mode.WALK, seed=6)
    stopped = []
    inner_stop = h.driver.inner.stop

    def stop():
        os.kill(os.getpid(), signal.SIGINT)  # the operator presses Ctrl-C again while the driver damps
        time.sleep(0.01)
        inner_stop()
        stopped.append(True)

    h.driver.inner.stop = stop
    h.at(5, lambda h: os.kill(os.getpid(), signal.SIGINT))
    h.run(50)
    assert stopped == [True] and h.loop.modes.mode == Mode.DAMP
