"""Fourier FSA fast binary protocol: exact bytes, round trips, refusals, fuzzed decoders."""
from __future__ import annotations

import math
import socket
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.fsa_protocol import (FAST_PORT, ActuatorUnits, FsaCommand, FsaPvc, FsaPvct, decode_error_reply,
                                           decode_pvc_reply, decode_pvct_reply, decode_request, deg_to_rad,
                                           encode_current_setpoint, encode_error_reply, encode_pd_gains,
                                           encode_pd_setpoint, encode_position_setpoint, encode_pvc_reply,
                                           encode_pvct_reply, encode_request, encode_velocity_setpoint, rad_to_deg)
from pimd.errors import ConfigError
from pimd.typed_config import from_dict


def test_exact_request_bytes():
    assert FAST_PORT == 2335
    assert encode_request(FsaCommand.ENABLE) == b"\x01"
    assert encode_request(FsaCommand.DISABLE) == b"\x02"
    assert encode_request(FsaCommand.CLEAR_FAULT) == b"\x03"
    assert encode_request(FsaCommand.POSITION_MODE) == b"\x04"
    assert encode_request(FsaCommand.PD_MODE) == b"\x09"
    assert encode_request(FsaCommand.READ_PVC) == b"\x1a"
    assert encode_request(FsaCommand.READ_ERROR) == b"\x1b"
    assert encode_request(FsaCommand.READ_PVCT) == b"\x1d"
    # 90.0 = 0x42B40000, -1.0 = 0xBF800000, 2.5 = 0x40200000 (IEEE 754 single, big endian)
    assert encode_position_setpoint(90.0, -1.0, 2.5) == bytes.fromhex("0A 42B40000 BF800000 40200000")
    assert encode_position_setpoint(90.0) == bytes.fromhex("0A 42B40000 00000000 00000000")
    assert encode_velocity_setpoint(-1.0) == bytes.fromhex("0B BF800000 00000000")
    assert encode_current_setpoint(2.5) == bytes.fromhex("0D 40200000")
    assert encode_pd_setpoint(-45.5) == bytes.fromhex("0E C2360000")
    assert encode_pd_gains(1.5, 0.25) == bytes.fromhex("A1 3FC00000 3E800000")


def test_exact_reply_bytes():
    assert decode_pvc_reply(bytes.fromhex("1A 42B40000 BF800000 40200000")) == FsaPvc(90.0, -1.0, 2.5)
    assert decode_error_reply(bytes.fromhex("1B 0000002A")) == 42
    assert decode_error_reply(bytes.fromhex("1B FFFFFFFF")) == -1
    assert encode_error_reply(0) == bytes.fromhex("1B 00000000")
    pvct = decode_pvct_reply(bytes.fromhex("1D 42B40000 BF800000 40200000 C0000000"))
    assert (pvct.position_deg, pvct.velocity_dps, pvct.current_a, pvct.torque_nm) == (90.0, -1.0, 2.5, -2.0)
    # the status byte is kept, not checked
    assert decode_pvc_reply(bytes.fromhex("00 42B40000 BF800000 40200000")).status == 0


@pytest.mark.parametrize("command", list(FsaCommand))
def test_every_request_round_trips(command):
    n = {FsaCommand.POSITION_SETPOINT: 3, FsaCommand.VELOCITY_SETPOINT: 2, FsaCommand.CURRENT_SETPOINT: 1,
         FsaCommand.PD_SETPOINT: 1, FsaCommand.PD_GAINS: 2}.get(command, 0)
    values = tuple(0.5 * (i + 1) * (-1) ** i for i in range(n))
    request = decode_request(encode_request(command, *values))
    assert request.command is command and request.values == values
    if command is FsaCommand.POSITION_SETPOINT:
        assert request.field("current_ff_a") == 1.5


@given(st.floats(width=32, allow_nan=False, allow_infinity=False),
       st.floats(width=32, allow_nan=False, allow_infinity=False),
       st.floats(width=32, allow_nan=False, allow_infinity=False),
       st.floats(width=32, allow_nan=False, allow_infinity=False),
       st.integers(0, 255), st.integers(-2**31, 2**31 - 1))
def test_replies_round_trip(p, v, c, t, status, code):
    assert decode_pvc_reply(encode_pvc_reply(FsaPvc(p, v, c, status))) == FsaPvc(p, v, c, status)
    assert decode_pvct_reply(encode_pvct_reply(FsaPvct(p, v, c, t, status))) == FsaPvct(p, v, c, t, status)
    assert decode_error_reply(encode_error_reply(code)) == code
    assert decode_request(encode_position_setpoint(p, v, c)).values == (p, v, c)


def test_wrong_lengths_name_the_command_and_both_lengths():
    good = encode_pvc_reply(FsaPvc(1.0, 2.0, 3.0))
    with pytest.raises(ProtocolError, match=r"0x1A read pvc reply: expected 13 bytes, got 12") as err:
        decode_pvc_reply(good[:-1])
    assert (err.value.expected, err.value.actual) == (13, 12)
    assert isinstance(err.value, ValueError)
    with pytest.raises(ProtocolError, match=r"0x1A .* expected 13 bytes, got 14"):
        decode_pvc_reply(good + b"\x00")
    with pytest.raises(ProtocolError, match=r"0x1B read error reply: expected 5 bytes, got 13"):
        decode_error_reply(good)
    with pytest.raises(ProtocolError, match=r"0x1D read pvct reply: expected 17 bytes, got 13"):
        decode_pvct_reply(good)
    with pytest.raises(ProtocolError, match=r"0x0A position setpoint: expected 13 bytes, got 5"):
        decode_request(bytes.fromhex("0A 42B40000"))
    with pytest.raises(ProtocolError, match=r"0x01 enable: expected 1 bytes, got 2"):
        decode_request(b"\x01\x00")
    with pytest.raises(ProtocolError, match="expected at least 1 byte, got 0"):
        decode_request(b"")
    with pytest.raises(ProtocolError, match="unknown command byte 0x42"):
        decode_request(b"\x42")


def test_non_finite_values_are_refused_both_ways():
    nan = struct.pack(">f", math.nan)
    inf = struct.pack(">f", math.inf)
    with pytest.raises(ProtocolError, match="0x1A .*position is nan"):
        decode_pvc_reply(b"\x1a" + nan + bytes(8))
    with pytest.raises(ProtocolError, match="0x1D .*torque is inf"):
        decode_pvct_reply(b"\x1d" + bytes(12) + inf)
    with pytest.raises(ProtocolError, match="0x0A position setpoint: velocity_ff_dps is nan"):
        decode_request(b"\x0a" + bytes(4) + nan + bytes(4))
    with pytest.raises(ProtocolError, match="position_deg is nan"):
        encode_position_setpoint(math.nan)
    with pytest.raises(ProtocolError, match="kd is inf"):
        encode_pd_gains(1.0, math.inf)
    with pytest.raises(ProtocolError, match="does not fit a float32"):
        encode_current_setpoint(1e39)
    with pytest.raises(ProtocolError, match="expected 3 values"):
        encode_request(FsaCommand.POSITION_SETPOINT, 1.0)
    with pytest.raises(ProtocolError, match="status byte 300"):
        encode_pvc_reply(FsaPvc(0.0, 0.0, 0.0, status=300))


def test_units():
    assert deg_to_rad(180.0) == pytest.approx(math.pi)
    assert rad_to_deg(math.pi / 2) == pytest.approx(90.0)
    assert rad_to_deg(deg_to_rad(12.345)) == pytest.approx(12.345)
    units = from_dict(ActuatorUnits, {"torque_constant": 2.5}, "gr1.yaml", "actuators.l_knee_pitch")
    assert units.torque(2.0) == 5.0 and units.current(5.0) == 2.0
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ConfigError, match="gr1.yaml: field 'actuators.l_knee_pitch.torque_constant'"):
            from_dict(ActuatorUnits, {"torque_constant": bad}, "gr1.yaml", "actuators.l_knee_pitch")


def test_frames_cross_a_real_udp_socket():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        tx.sendto(encode_position_setpoint(12.5, 3.0, -0.5), rx.getsockname())
        data, _ = rx.recvfrom(64)
        assert decode_request(data).values == (12.5, 3.0, -0.5)
    finally:
        rx.close()
        tx.close()


DECODERS = (decode_request, decode_pvc_reply, decode_pvct_reply, decode_error_reply)


@settings(max_examples=400)
@given(st.one_of(st.binary(max_size=40), st.binary(min_size=13, max_size=13), st.binary(min_size=17, max_size=17),
                 st.binary(min_size=5, max_size=5),
                 st.sampled_from([0x0A, 0x0B, 0x0D, 0x0E, 0xA1]).flatmap(
                     lambda c: st.binary(min_size=4, max_size=12).map(lambda b: bytes([c]) + b))))
def test_decoders_only_ever_raise_protocol_error(data):
    for decode in DECODERS:
        try:
            decode(data)
        except ProtocolError:
            pass
        try:
            decode(bytearray(data))
        except ProtocolError:
            pass
