"""slcan (Lawicel) lines, and the CAN face's pseudo-terminal adapters opened with python-can's
slcan interface by the real driver."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.base import JointCommand
from pimd.drivers.gr1.can_face import CanFace
from pimd.drivers.gr1.config import merge
from pimd.drivers.gr1.driver import make_can_driver
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.slcan import ERROR, OK, SlcanFrame, command_reply, encode_frame, parse_line


def wait_for(pred, timeout: float = 5.0):
    end = time.monotonic() + timeout
    while not (value := pred()) and time.monotonic() < end:
        time.sleep(0.002)
    return value


def test_frames_both_ways():
    assert encode_frame(0x000, bytes.fromhex("0411223344AA")) == b"t00060411223344AA\r"
    assert parse_line(b"t0048FFFFFFFFFFFFFFFC") == SlcanFrame(4, bytes.fromhex("FFFFFFFFFFFFFFFC"))
    assert parse_line(b"T1234567820102") == SlcanFrame(0x12345678, b"\x01\x02", extended=True)
    assert parse_line(b"r1230") == SlcanFrame(0x123, b"", remote=True)
    assert parse_line(b"t7FF0") == SlcanFrame(0x7FF, b"")
    assert parse_line(b"S8") == b"S8" and command_reply(b"S8") == OK and command_reply(b"O") == OK
    assert command_reply(b"V") == b"V1013\r" and command_reply(b"Q") == ERROR and command_reply(b"") == OK
    for bad in (b"t12", b"t1239" + b"00" * 9, b"t0082001", b"t0G81122334455667788", b"\x00", b"t8001", b"r1231AA"):
        with pytest.raises(ProtocolError):
            parse_line(bad)
    with pytest.raises(ProtocolError):
        encode_frame(0x800, b"")


@settings(max_examples=400, deadline=None)
@given(st.one_of(st.binary(max_size=30), st.text(alphabet="tTrR0123456789ABCDEFabcdefgSO\x07", max_size=30).map(str.encode)))
def test_line_parser_fuzzed(line):
    try:
        out = parse_line(line)
    except ProtocolError:
        return
    if isinstance(out, SlcanFrame):
        assert len(out.data) <= 8 and out.can_id < (1 << 29)
        if not out.extended and not out.remote:
            assert parse_line(encode_frame(out.can_id, out.data)[:-1]) == out


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_encode_parse_round_trip(can_id, data):
    line = encode_frame(can_id, data)
    assert line.endswith(b"\r") and parse_line(line[:-1]) == SlcanFrame(can_id, data)


@pytest.fixture
def can_face(gr1, make_state):
    face = CanFace(gr1)
    endpoints = {"robot": "gr1", "transport": "can", **face.open()}
    face.publish(make_state(gr1, {"l_ankle_pitch": -0.4, "l_ankle_roll": 0.2, "l_knee_pitch": 0.9}))
    yield face, endpoints
    face.close()


def test_driver_through_python_can_slcan_on_the_face_pty(can_face, gr1):
    face, endpoints = can_face
    bus = endpoints["buses"]["can0"]
    assert bus["interface"] == "slcan" and bus["channel"].startswith("alt:///dev/pts/") and endpoints["poll"] is False
    d = make_can_driver(gr1, merge(endpoints, {"stop_damping_s": 0.04, "reply_timeout_s": 0.05}))
    d.start()
    try:
        assert face.motor_mode.all()
        names = gr1.joint_names
        s = d.read()
        want = {"l_ankle_pitch": -0.4, "l_ankle_roll": 0.2, "l_knee_pitch": 0.9}
        for joint, q in want.items():
            assert abs(s.q[names.index(joint)] - q) < 2e-3, joint  # 16 bits over 25 rad, then the ankle map
        q = np.array([gr1.default_pose[j] for j in names])
        q[names.index("r_ankle_roll")] = 0.15
        cmd = JointCommand(q=q, dq=np.zeros(len(q)), kp=np.full(len(q), 50.0), kd=np.full(len(q), 2.0), tau_ff=np.zeros(len(q)))
        for _ in range(3):
            d.write(cmd)
            assert d.read() is not None
        applied = wait_for(face.poll)
        assert np.abs(applied.q - q).max() < 2e-3 and (applied.kp[:4] == pytest.approx(50.0, abs=0.4))
        st_ = d.stats()
        assert st_["bus_errors"] == 0 and st_["replies"] > 3 * 32 and face.stats()["rejected_lines"] == 0
    finally:
        d.stop()
    assert wait_for(lambda: not face.motor_mode.any())


def test_the_adapter_counts_and_refuses_garbled_lines(can_face):
    face, endpoints = can_face
    path = endpoints["buses"]["can1"]["channel"].removeprefix("alt://").split("?")[0]
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, b"t00G8zz\rS8\rt0078FFFFFFFFFFFFFFFC\rq\r")
        assert wait_for(lambda: face.stats()["rejected_lines"] == 1)  # "q" is a command it does not know: BEL, not garbled
        assert wait_for(lambda: face.counts["enter"] == 1)
        time.sleep(0.01)
        got = os.read(fd, 256)
        assert got.startswith(ERROR + OK + b"t0006") and got.endswith(b"\r" + ERROR)
        assert "slcan" in face.stats()["last_error"]
    finally:
        os.close(fd)
