"""Fuzzing the GR-1 MIT-mode CAN receive path: reply frames decoded against the facts' bit layout
(can-mit-actuators.md), and what reaches a bus's worker thread from a real python-can slcan
interface on a pseudo-terminal (garbled, cut and foreign lines) and from a virtual bus (frames of
any id, length and kind). Rule: the worker survives anything the bus raises (reported as
bus_error), every frame that is not a reply is counted, readings stay finite and in range."""
from __future__ import annotations

import itertools
import os
import select
import threading
import time
import tty

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pimd.drivers.gr1.can_transport import CanTransport
from pimd.drivers.gr1.config import CanBusConfig, CanMotorConfig, CanTransportConfig, MitMotorModel
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.mit_can import MitRanges, unpack_reply

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
RANGES = MitRanges.mini_cheetah()
MODEL = MitMotorModel(position=RANGES.position, velocity=RANGES.velocity, kp=RANGES.kp, kd=RANGES.kd, torque=RANGES.torque)
IDS = {"a": 1, "b": 2}
_channels = itertools.count()


def reply(motor_id: int, p: int, v: int, t: int) -> bytes:
    """Reply frame by the facts: b0 id, b1 p[15:8], b2 p[7:0], b3 v[11:4], b4 v[3:0]<<4 | t[11:8], b5 t[7:0]."""
    return bytes((motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF))


def wait_for(pred, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while not (value := pred()) and time.monotonic() < end:
        time.sleep(0.002)
    return value


# ------------------------------------------------------------------------------------- decoder

@FUZZ
@given(st.binary(max_size=10))
def test_reply_decoder_raises_only_protocol_errors_and_stays_in_range(data):
    try:
        r = unpack_reply(RANGES, data)
    except ProtocolError:
        assert len(data) != 6
        return
    assert RANGES.position[0] <= r.position <= RANGES.position[1]
    assert RANGES.velocity[0] <= r.velocity <= RANGES.velocity[1]
    assert RANGES.torque[0] <= r.torque <= RANGES.torque[1]


@FUZZ
@given(st.integers(0, 0xFFFF), st.integers(0, 0xFFF), st.integers(0, 0xFFF))
def test_reply_fields_map_linearly_over_the_ranges(p, v, t):
    r = unpack_reply(RANGES, reply(7, p, v, t))
    assert r.motor_id == 7
    assert r.position == pytest.approx(-12.5 + 25.0 * p / 65535, abs=1e-12)
    assert r.velocity == pytest.approx(-65.0 + 130.0 * v / 4095, abs=1e-12)
    assert r.torque == pytest.approx(-18.0 + 36.0 * t / 4095, abs=1e-12)


# ------------------------------------------------------------------------------------- slcan on a pty

class SlcanMotors:
    """The adapter end of a pseudo-terminal: answers python-can's commands with CR and every
    8-byte data frame with its motor's reply (position code 0x8000: 0 rad); ``garble`` lines go
    out first, before the next reply."""

    def __init__(self):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave
        self.garble: list[bytes] = []
        self.frames = 0
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._buf = b""
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not select.select([self.master], [], [], 0.05)[0]:
                continue
            try:
                self._buf += os.read(self.master, 4096)
            except OSError:
                return
            *lines, self._buf = self._buf.split(b"\r")
            out = b""
            for line in lines:
                if line[:1] != b"t":
                    out += b"\r"
                    continue
                motor_id, n = int(line[1:4], 16), int(line[4:5])
                if n != 8:
                    continue
                with self.lock:
                    self.frames += 1
                    out += b"".join(g + b"\r" for g in self.garble)
                    self.garble = []
                out += b"t0006" + reply(motor_id, 0x8000, 0x800, 0x800).hex().upper().encode() + b"\r"
            if out:
                os.write(self.master, out)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self.master)
        os.close(self._slave)


def can_config(interface: str, channel: str, **options) -> CanTransportConfig:
    return CanTransportConfig(
        buses={"can0": CanBusConfig(interface=interface, channel=channel, options=options)},
        models={"m": MODEL}, motors={j: CanMotorConfig(bus="can0", id=i, model="m") for j, i in IDS.items()},
        reply_timeout_s=0.5, discovery_timeout_s=1.0)


@pytest.mark.parametrize("garbage", [b"t12", b"T123", b"t00", b"tzzz1", b"t0012G0", b"d1"])
def test_a_garbled_slcan_line_is_a_bus_error_and_the_worker_lives_on(garbage):
    """python-can's slcan parser raises IndexError on a cut line: the bus's worker thread died of it
    (nothing sent or received on that bus again, no fault: the motors kept their last command)."""
    motors = SlcanMotors()
    faults = FaultLog()
    t = CanTransport(tuple(IDS), can_config("slcan", motors.path, sleep_after_open=0.0), faults)
    try:
        t.open()
        faults.drain()
        with motors.lock:
            motors.garble = [garbage]
        t.request_state()
        assert t.wait(time.monotonic() + 2.0), "no reply after a garbled line: the bus worker is gone"
        readings = t.finish()
        assert readings.fresh.all() and np.abs(readings.q).max() < 1e-3
        kinds = {(f.source, f.kind) for f in faults.drain()}
        assert ("can:can0", "bus_error") in kinds
        t.request_state()  # and the next tick works as well
        assert t.wait(time.monotonic() + 2.0)
    finally:
        t.close()
        motors.close()


# ------------------------------------------------------------------------------------- virtual bus

class VirtualRig:
    def __init__(self):
        channel = f"gr1-fuzz-{os.getpid()}-{next(_channels)}"
        self.motor_side = can.Bus(interface="virtual", channel=channel)
        self.faults = FaultLog()
        self.t = CanTransport(tuple(IDS), can_config("virtual", channel), self.faults)
        self._stop = threading.Event()
        self._answer = threading.Event()
        self._answer.set()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        self.t.open()
        self._answer.clear()  # from here on the test sends what the motors say

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.motor_side.recv(0.02)
            if msg is not None and self._answer.is_set():
                self.motor_side.send(can.Message(arbitration_id=0, data=reply(msg.arbitration_id, 0x8000, 0x800, 0x800),
                                                 is_extended_id=False))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.t.close()
        self.motor_side.shutdown()


@pytest.fixture(scope="module")
def vrig():
    r = VirtualRig()
    yield r
    r.close()


frames = st.builds(
    lambda can_id, ext, data, kind: can.Message(
        arbitration_id=can_id if ext else can_id & 0x7FF, is_extended_id=ext, data=b"" if kind == "remote" else data,
        is_remote_frame=kind == "remote", is_error_frame=kind == "error", dlc=len(data)),
    st.integers(0, 0x1FFFFFFF), st.booleans(),
    st.one_of(st.binary(max_size=8), st.tuples(st.sampled_from([1, 2, 3]), st.binary(min_size=5, max_size=5)).map(
        lambda v: bytes([v[0]]) + v[1])),
    st.sampled_from(["data", "data", "data", "remote", "error"]))

COUNTED = ("replies", "drained", "short", "long", "unknown_id", "error_frames")


@FUZZ
@given(st.lists(frames, max_size=5))
def test_any_frames_are_counted_and_leave_readings_in_range(vrig, msgs):
    t = vrig.t
    before = sum(t.counts[k] for k in COUNTED)
    t.request_state()
    for m in msgs:
        vrig.motor_side.send(m)
    for motor_id in IDS.values():  # the real answers, last
        vrig.motor_side.send(can.Message(arbitration_id=0, data=reply(motor_id, 0x8000, 0x800, 0x800), is_extended_id=False))
    assert wait_for(lambda: t.take() or sum(t.counts[k] for k in COUNTED) - before >= len(msgs) + 2)
    assert wait_for(lambda: (t.take(), sum(t.counts[k] for k in COUNTED) - before)[1] == len(msgs) + 2)
    readings = t.finish()
    assert readings.fresh.all()
    assert (np.abs(readings.q) <= 12.5).all() and (np.abs(readings.dq) <= 65.0).all() and (np.abs(readings.tau) <= 18.0).all()
    vrig.faults.drain()


def test_an_extended_id_frame_is_not_a_motor_reply(vrig):
    """The protocol runs on standard 11-bit ids: a 29-bit frame from another device whose first byte
    happens to be a motor id is not that motor's state."""
    t = vrig.t
    t.request_state()
    vrig.motor_side.send(can.Message(arbitration_id=0x18FF0001, is_extended_id=True, data=reply(1, 0xFFFF, 0xFFF, 0xFFF)))
    unknown = t.counts["unknown_id"]
    for motor_id in IDS.values():
        vrig.motor_side.send(can.Message(arbitration_id=0, data=reply(motor_id, 0x8000, 0x800, 0x800), is_extended_id=False))
    assert t.wait(time.monotonic() + 2.0)
    readings = t.finish()
    assert abs(readings.q[0]) < 1e-3  # the real answer, not the foreign frame's 12.5 rad
    assert t.counts["unknown_id"] == unknown + 1
    assert any(f.kind == "unknown_id" for f in vrig.faults.drain())
