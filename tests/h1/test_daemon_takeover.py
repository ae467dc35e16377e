"""The daemon (real-time loop, H1Driver, zenoh on loopback) taking over a scripted H1 the way
Unitree's deploy does: nothing before the first valid state, zero torque, ramp, hold, walk,
damping kept up on exit and on a trip; the wireless remote as operator input."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pimd.cli import default_policy
from pimd.drivers.h1.remote import BUTTONS, RemoteState
from pimd.hardware_run import run_hardware
from pimd.modes import Mode
from pimd.runtime import load_policy
from pimd.sequence import Sequence

PERIOD_S = 0.02  # the policy's tick
BOUND_TICKS = 100  # every scripted run ends by itself after this many ticks at most


@pytest.fixture
def policy(h1_robot):
    return load_policy(default_policy("h1"))


def quick_standup(robot, seconds: float = 0.3):
    return dataclasses.replace(robot, stand=dataclasses.replace(robot.stand, standup_s=seconds))


def modes(summary) -> list[str]:
    return [m["mode"] for m in summary["modes"]]


def test_take_over_waits_for_tick_then_zero_torque_ramp_hold_walk(h1_robot, policy, fake_h1, tmp_path, lowcmd_gains,
                                                                  lowcmd_is_damping):
    robot = quick_standup(h1_robot)
    fake = fake_h1(ticking=False)  # the robot is up but not ready: tick 0
    endpoints = fake.write_endpoints(tmp_path / "ep.json")
    seen: dict = {}

    def hook(lp):
        if lp.ticks == 10:  # the daemon has been running 10 ticks on tick-0 samples
            seen["cmds_before_ready"] = len(fake.commands())
            seen["tick_zero"] = lp.driver.stats()["tick_zero"]
            seen["state_before_ready"] = lp.state
            fake.ticking = True
        seen["loop"] = lp

    summary = run_hardware(robot, policy, 1.4, endpoints=endpoints, transport=None,
                           sequence=Sequence.parse("stand@0.4,walk@1.0"), status=hook)
    assert seen["cmds_before_ready"] == 0 and seen["tick_zero"] > 0 and seen["state_before_ready"] is None
    assert modes(summary) == ["standup", "hold", "walk"] and summary["trips"] == []
    assert summary["final_mode"] == "walk" and summary["driver"]["rejected"] == dict.fromkeys(summary["driver"]["rejected"], 0)

    loop = seen["loop"]
    stand_kp = loop.modes.stand_kp
    kps = [lowcmd_gains(p)[1] for _, p in fake.commands()]
    stop_sends = round(loop.driver.config.stop_damping_s / loop.driver.config.stop_period_s) + 1
    body, tail = kps[:-stop_sends], fake.commands()[-stop_sends:]
    assert not body[0].any() and not lowcmd_gains(fake.commands()[0][1])[2].any()  # zero torque first
    peak = [float(np.max(kp / stand_kp)) for kp in body]  # 0 passive, ramping in stand-up, 1 in hold and walk
    assert all(b >= a - 1e-6 for a, b in zip(peak, peak[1:])), "gains only grow from take-over to walk"
    assert 0.0 < min(p for p in peak if p > 0) < 0.5 and peak[-1] == pytest.approx(1.0)
    # exit: damping kept up for stop_damping_s, not sent once
    assert all(lowcmd_is_damping(p) for _, p in tail) and not lowcmd_is_damping(fake.commands()[-stop_sends - 1][1])
    assert tail[-1][0] - tail[0][0] >= 0.8 * loop.driver.config.stop_damping_s  # sends are paced by sleeps


def test_silence_damps_within_two_ticks_of_the_timeout(h1_robot, policy, fake_h1, tmp_path, lowcmd_is_damping):
    robot = quick_standup(h1_robot, 0.2)
    fake = fake_h1()
    endpoints = fake.write_endpoints(tmp_path / "ep.json")
    seen = {"last_state_tick": None, "state_time": None, "quiet_from": None, "cmds_at_trip": None}

    def hook(lp):
        if lp.state_time != seen["state_time"]:
            seen["state_time"], seen["last_state_tick"] = lp.state_time, lp.ticks - 1
        if lp.modes.mode == Mode.HOLD and seen["quiet_from"] is None:
            fake.quiet.set()  # the bridge or the robot stops publishing
            seen["quiet_from"] = lp.ticks
        if lp.safety.latched is not None and seen["cmds_at_trip"] is None:
            seen["cmds_at_trip"] = len(fake.commands())
        seen["loop"] = lp

    summary = run_hardware(robot, policy, 1.2, endpoints=endpoints, transport=None,
                           sequence=Sequence.parse("stand@0.1"), status=hook)
    loop = seen["loop"]
    trip = loop.safety.latched
    assert trip is not None and trip.monitor == "state_stale" and summary["final_mode"] == "damp"
    timeout_ticks = round(robot.safety.state_timeout_s / PERIOD_S)
    assert seen["last_state_tick"] < trip.tick <= seen["last_state_tick"] + timeout_ticks + 2
    assert modes(summary) == ["standup", "hold", "damp"]
    # from the trip on, every tick and the whole exit send damping
    after = fake.commands()[seen["cmds_at_trip"]:]
    ticks_after_trip = loop.ticks - trip.tick - 1
    stop_sends = round(loop.driver.config.stop_damping_s / loop.driver.config.stop_period_s) + 1
    assert len(after) >= ticks_after_trip + stop_sends - 2 and all(lowcmd_is_damping(p) for _, p in after)


def test_remote_buttons_and_sticks_drive_the_loop(h1_robot, policy, fake_h1, tmp_path):
    robot = quick_standup(h1_robot, 0.2)
    fake = fake_h1()
    fake.remote = RemoteState(buttons=1 << BUTTONS["start"])  # held before the daemon connects
    endpoints = fake.write_endpoints(tmp_path / "ep.json")
    start, a, select = (1 << BUTTONS[b] for b in ("start", "A", "select"))
    seen = {"step": 0, "with_state": 0}

    def hook(lp):  # one operator step at a time, each once the loop shows the last one took effect
        seen["loop"] = lp
        step, mode = seen["step"], lp.modes.mode
        if lp.state is not None:
            seen["with_state"] += 1
        if step == 0 and seen["with_state"] >= 10:
            seen["passive_while_held"] = mode == Mode.PASSIVE
            fake.remote = RemoteState()  # released ...
        elif step == 1:
            fake.remote = RemoteState(buttons=start)  # ... and pressed: stand
        elif step == 2 and mode == Mode.HOLD:
            fake.remote = RemoteState(buttons=a, ly=0.5, rx=-0.5)  # walk, forward and turning left
        elif step == 3 and mode == Mode.WALK and lp.command.any():
            seen["command"] = lp.command.copy()
            fake.remote = RemoteState()  # sticks back to rest
        elif step == 4 and not lp.command.any():
            fake.remote = RemoteState(buttons=select)  # damp
        elif not (step == 5 and mode == Mode.DAMP):
            return
        seen["step"] += 1

    summary = run_hardware(robot, policy, BOUND_TICKS * PERIOD_S, endpoints=endpoints, transport=None, status=hook)
    assert seen["step"] == 6 and seen["passive_while_held"]
    assert modes(summary) == ["standup", "hold", "walk", "damp"]
    assert [m["why"] for m in summary["modes"]] == ["operator", "stand-up done", "operator", "operator"]
    mapping = seen["loop"].driver.config.remote
    stick = (0.5 - mapping.deadzone) / (1.0 - mapping.deadzone)
    np.testing.assert_allclose(seen["command"], (mapping.max_vx * stick, 0.0, mapping.max_yaw_rate * stick), rtol=1e-5)
    assert summary["trips"] == []
