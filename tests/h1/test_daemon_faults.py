"""Faults over the wire, both ways: bad rt/lowstate samples rejected and counted by the daemon's
driver (and reported to safety), bad rt/lowcmd samples rejected and counted by the emulator;
driver faults that mean the robot is no longer controlled damp it."""
from __future__ import annotations

import asyncio
import json
import logging
import time

import numpy as np
import pytest
import zenoh

from pimd.cli import default_policy
from pimd.drivers.base import Fault, JointCommand
from pimd.drivers.h1.cdr import HEADER_SIZE, LowCmd, encode_lowcmd
from pimd.drivers.h1.emulator_face import H1ZenohFace
from pimd.emulated_run import build_emulated_loop
from pimd.hardware_run import run_hardware
from pimd.modes import Mode
from pimd.runtime import load_policy
from pimd.safety import FAULT_WARN_EVERY_TICKS, Reaction, Safety
from pimd.sequence import Sequence
from pimd.terrain import make_terrain

WAIT_S = 5.0


def wait_for(pred, timeout: float = WAIT_S):
    end = time.monotonic() + timeout
    while not (value := pred()) and time.monotonic() < end:
        time.sleep(0.005)
    return value


@pytest.fixture
def policy():
    return load_policy(default_policy("h1"))


def test_bad_lowstate_samples_rejected_counted_and_reported(h1_robot, policy, fake_h1, tmp_path, caplog):
    fake = fake_h1()
    # LowState_'s CRC is off by default (layout unconfirmed on a robot): the endpoints file turns it on
    endpoints = fake.write_endpoints(tmp_path / "ep.json", check_state_crc=True)
    script = ["drop", None, "delay", None, "truncated", None, "header", "crc", None, "drop", "crc",
              None, "delay", None, "truncated", "header", "crc", None]
    seen = {"injected": False}

    def hook(lp):
        if not seen["injected"] and fake.commands():  # the daemon is in control: the driver sees everything
            fake.inject(script)
            seen["injected"] = True

    with caplog.at_level(logging.WARNING, logger="pimd.safety"):
        summary = run_hardware(h1_robot, policy, 1.0, endpoints=endpoints, transport=None,
                               sequence=Sequence.parse("stand@0.1"), status=hook)
    assert seen["injected"] and fake.faults_pending() == 0
    drv = summary["driver"]
    assert drv["rejected"] == {"truncated": 2, "oversize": 0, "header": 2, "crc": 3, "decode": 0, "internal": 0}
    assert drv["late"] == 2 and drv["dropped"] == 4  # a delayed sample was missing when the next one came
    assert drv["accepted"] + sum(drv["rejected"].values()) + drv["late"] == drv["received"]
    assert summary["trips"] == [] and [m["mode"] for m in summary["modes"]] == ["standup"]  # still in control
    warned = {r.getMessage().split()[2] for r in caplog.records if r.getMessage().startswith("driver fault")}
    assert {"h1:lowstate/truncated", "h1:lowstate/header", "h1:lowstate/crc"} <= warned


def test_fault_warnings_rate_limited_and_uncontrolled_kinds_damp(h1_robot, caplog):
    safety = Safety(h1_robot)
    with caplog.at_level(logging.WARNING, logger="pimd.safety"):
        for tick in range(2 * FAULT_WARN_EVERY_TICKS + 1):
            safety.driver_fault(Fault("h1:lowstate", "crc", 1.0, "LowState_: field crc 0x1"), tick)
            safety.driver_fault(Fault("h1:lowstate", "header", 2.0, "bad encapsulation"), tick)
    assert safety.latched is None
    messages = [r.getMessage() for r in caplog.records]
    crc = [m for m in messages if "h1:lowstate/crc" in m]
    assert len(crc) == 3 and len(messages) == 6
    assert "value 1 at tick 0" in crc[0] and f"({FAULT_WARN_EVERY_TICKS - 1} more since tick 0)" in crc[1]
    safety.driver_fault(Fault("gr1:can0", "bus_error", 1.0, "bus off"), 200)
    assert safety.latched.reaction == Reaction.DAMP and safety.latched.monitor == "driver_bus_error:gr1:can0"


def test_loop_damps_on_an_uncontrolled_driver_fault(h1_robot, policy):
    loop, _ = build_emulated_loop(h1_robot, make_terrain("flat"), policy)
    real_poll = loop.driver.poll_faults

    def poll_faults():
        extra = [Fault("test:bus", "timeout_streak", 5.0, "5 replies lost in a row")] if loop.ticks == 30 else []
        return real_poll() + extra

    loop.driver.poll_faults = poll_faults
    loop.request("stand")
    asyncio.run(loop.run(40))
    trip = loop.safety.latched
    assert trip is not None and trip.monitor == "driver_timeout_streak:test:bus" and trip.tick == 30
    assert loop.modes.mode == Mode.DAMP
    cmd = loop.last_command
    assert not cmd.kp.any() and (cmd.kd == h1_robot.stand.damping_kd).all()


def test_emulator_rejects_and_counts_bad_lowcmd(h1_robot):
    face = H1ZenohFace(h1_robot)
    endpoints = face.open()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(endpoints["connect"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    try:
        pub = session.declare_publisher("rt/lowcmd")
        assert wait_for(lambda: pub.matching_status.matching)  # the emulator's subscriber is known here
        msg = LowCmd.idle(0x0A)
        msg.kp[:], msg.kd[:], msg.q[:], msg.dq[:] = 40.0, 2.0, 0.1, 0.0
        good = encode_lowcmd(msg)
        bad_crc = bytearray(good)
        bad_crc[HEADER_SIZE + 50] ^= 4
        samples = [good, bytes(bad_crc), good[:300], good + b"\0" * 8, b"\x00\x00\x00\x00" + good[4:], b""]
        for s in samples:
            pub.put(s)
        assert wait_for(lambda: face.stats()["lowcmd_received"] == len(samples))
        stats = face.stats()
        assert stats["lowcmd_rejected"] == {"truncated": 2, "oversize": 1, "header": 1, "crc": 1, "decode": 0, "internal": 0}
        assert "LowCmd_" in stats["last_error"]
        got = face.poll()  # the good command is not displaced by the bad ones after it
        assert isinstance(got, JointCommand) and (got.kp == 40.0).all() and np.allclose(got.q, 0.1)
        assert face.poll() is None
    finally:
        session.close()
        face.close()
