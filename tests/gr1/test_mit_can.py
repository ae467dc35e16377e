"""MIT-mode CAN protocol: exact bit layout, round trips, clamping, special frames, fuzzing."""
from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.mit_can import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO, MitRanges, MitSpecial,
                                      float_to_uint, pack_command, pack_reply, special_frame, uint_to_float,
                                      unpack_command, unpack_reply)
from pimd.errors import ConfigError
from pimd.typed_config import from_dict

MC = MitRanges.mini_cheetah()


def test_exact_command_bytes():
    # All zero: position and velocity and torque at mid-scale (32768, 2048, 2048), gains 0.
    assert pack_command(MC, 0.0, 0.0, 0.0, 0.0, 0.0) == bytes.fromhex("80 00 80 00 00 00 08 00")
    assert pack_command(MC, 12.5, 65.0, 500.0, 5.0, 18.0) == bytes.fromhex("FF FF FF FF FF FF FF FF")
    assert pack_command(MC, -12.5, -65.0, 0.0, 0.0, -18.0) == bytes(8)
    # By hand: p = 13.5/25*65535 = 35388.9 -> 0x8A3D; v = 62.9/130*4095 = 1981.4 -> 0x7BD;
    # kp = 40/500*4095 = 327.6 -> 0x148; kd = 1.2/5*4095 = 982.8 -> 0x3D7; t = 21/36*4095 = 2388.75 -> 0x955.
    # b3 = v[3:0]<<4 | kp[11:8] = 0xD1, b6 = kd[3:0]<<4 | t[11:8] = 0x79.
    assert pack_command(MC, 1.0, -2.1, 40.0, 1.2, 3.0) == bytes.fromhex("8A 3D 7B D1 48 3D 79 55")


def test_exact_reply_bytes():
    reply = unpack_reply(MC, bytes.fromhex("03 80 00 80 08 00"))
    assert reply.motor_id == 3
    assert reply.position == pytest.approx(-12.5 + 0x8000 * 25 / 65535)
    assert reply.velocity == pytest.approx(-65 + 0x800 * 130 / 4095)
    assert reply.torque == pytest.approx(-18 + 0x800 * 36 / 4095)
    assert pack_reply(MC, 3, 1.0, -2.1, 3.0) == bytes.fromhex("03 8A 3D 7B D9 55")


def test_special_frames():
    assert ENTER_MOTOR_MODE == bytes.fromhex("FFFFFFFFFFFFFFFC")
    assert EXIT_MOTOR_MODE == bytes.fromhex("FFFFFFFFFFFFFFFD")
    assert SET_ZERO == bytes.fromhex("FFFFFFFFFFFFFFFE")
    assert special_frame(ENTER_MOTOR_MODE) is MitSpecial.ENTER_MOTOR_MODE
    assert special_frame(bytearray(EXIT_MOTOR_MODE)) is MitSpecial.EXIT_MOTOR_MODE
    assert special_frame(SET_ZERO) is MitSpecial.SET_ZERO
    assert special_frame(pack_command(MC, 0.0, 0.0, 0.0, 0.0, 0.0)) is None
    assert special_frame(b"\xff" * 7) is None


def test_a_saturated_command_never_reads_as_a_special_frame():
    top = 4095
    for code in (0xFFC, 0xFFD, 0xFFE):
        torque = uint_to_float(code, *MC.torque, 12)
        frame = pack_command(MC, 12.5, 65.0, 500.0, 5.0, torque)
        assert special_frame(frame) is None
        got = unpack_command(MC, frame).torque
        assert abs(got - torque) <= 2 * 36 / top  # at most two steps away
    assert float_to_uint(uint_to_float(0xFFC, *MC.torque, 12), *MC.torque, 12) == 0xFFC


@given(st.floats(-12.5, 12.5), st.floats(-65, 65), st.floats(0, 500), st.floats(0, 5), st.floats(-18, 18))
def test_command_round_trip_within_half_a_step(p, v, kp, kd, t):
    cmd = unpack_command(MC, pack_command(MC, p, v, kp, kd, t))
    for got, want, (lo, hi), bits in ((cmd.position, p, MC.position, 16), (cmd.velocity, v, MC.velocity, 12),
                                      (cmd.kp, kp, MC.kp, 12), (cmd.kd, kd, MC.kd, 12), (cmd.torque, t, MC.torque, 12)):
        step = (hi - lo) / ((1 << bits) - 1)
        tolerance = 2 * step if (cmd.position, cmd.velocity, cmd.kp, cmd.kd) == (12.5, 65.0, 500.0, 5.0) else step / 2
        assert abs(got - want) <= tolerance * (1 + 1e-9)


@given(st.integers(0, 255), st.floats(-12.5, 12.5), st.floats(-65, 65), st.floats(-18, 18))
def test_reply_round_trip_within_half_a_step(motor_id, p, v, t):
    reply = unpack_reply(MC, pack_reply(MC, motor_id, p, v, t))
    assert reply.motor_id == motor_id
    assert abs(reply.position - p) <= 25 / 65535 / 2 * (1 + 1e-9)
    assert abs(reply.velocity - v) <= 130 / 4095 / 2 * (1 + 1e-9)
    assert abs(reply.torque - t) <= 36 / 4095 / 2 * (1 + 1e-9)


def test_mapping_clamps_to_the_range():
    assert float_to_uint(100.0, -12.5, 12.5, 16) == 0xFFFF
    assert float_to_uint(-100.0, -12.5, 12.5, 16) == 0
    cmd = unpack_command(MC, pack_command(MC, 40.0, -900.0, 1e4, -1.0, 25.0))
    assert (cmd.position, cmd.velocity, cmd.kp, cmd.kd, cmd.torque) == (12.5, -65.0, 500.0, 0.0, 18.0)
    assert uint_to_float(0, -65.0, 65.0, 12) == -65.0 and uint_to_float(4095, -65.0, 65.0, 12) == 65.0


def test_refusals():
    with pytest.raises(ProtocolError, match="MIT reply: expected 6 bytes, got 8") as err:
        unpack_reply(MC, bytes(8))
    assert (err.value.expected, err.value.actual) == (6, 8)
    with pytest.raises(ProtocolError, match="MIT command: expected 8 bytes, got 6"):
        unpack_command(MC, bytes(6))
    with pytest.raises(ProtocolError, match="MIT command: kd is nan"):
        pack_command(MC, 0.0, 0.0, 10.0, math.nan, 0.0)
    with pytest.raises(ProtocolError, match="MIT command: torque is inf"):
        pack_command(MC, 0.0, 0.0, 10.0, 1.0, math.inf)
    with pytest.raises(ProtocolError, match="MIT: cannot encode nan"):
        float_to_uint(math.nan, 0.0, 1.0, 12)
    with pytest.raises(ProtocolError, match="motor id 256"):
        pack_reply(MC, 256, 0.0, 0.0, 0.0)
    with pytest.raises(ProtocolError, match="MIT reply: position is nan"):
        pack_reply(MC, 1, math.nan, 0.0, 0.0)


def test_ranges_from_config():
    data = {"position": [-12.5, 12.5], "velocity": [-45.0, 45.0], "kp": [0, 500], "kd": [0, 5], "torque": [-150, 150]}
    ranges = from_dict(MitRanges, data, "gr1_can.yaml", "motors.knee")
    assert ranges.torque == (-150.0, 150.0) and ranges.kp == (0.0, 500.0)
    with pytest.raises(ConfigError, match="gr1_can.yaml: field 'motors.knee.velocity': must be .min, max. with min < max"):
        from_dict(MitRanges, {**data, "velocity": [45.0, -45.0]}, "gr1_can.yaml", "motors.knee")
    with pytest.raises(ConfigError, match="field 'kd': gains cannot be negative"):
        from_dict(MitRanges, {**data, "kd": [-1.0, 5.0]}, "gr1_can.yaml")
    with pytest.raises(ConfigError, match="field 'torque'"):
        from_dict(MitRanges, {**data, "torque": [-1.0]}, "gr1_can.yaml")


def test_frames_cross_a_python_can_bus():
    with can.Bus(interface="virtual", channel="pimd_test_mit") as motor, \
            can.Bus(interface="virtual", channel="pimd_test_mit") as host:
        host.send(can.Message(arbitration_id=0x05, data=pack_command(MC, 1.0, -2.1, 40.0, 1.2, 3.0), is_extended_id=False))
        got = motor.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x05 and got.dlc == 8
        assert unpack_command(MC, got.data).kp == pytest.approx(40.0, abs=500 / 4095)
        motor.send(can.Message(arbitration_id=0x00, data=pack_reply(MC, 5, 1.0, -2.1, 3.0), is_extended_id=False))
        reply = host.recv(timeout=2.0)
        assert reply is not None and unpack_reply(MC, reply.data).motor_id == 5


@settings(max_examples=400)
@given(st.one_of(st.binary(max_size=16), st.binary(min_size=6, max_size=6), st.binary(min_size=8, max_size=8)))
def test_decoders_only_ever_raise_protocol_error(data):
    for decode in (lambda d: unpack_reply(MC, d), lambda d: unpack_command(MC, d), special_frame):
        try:
            decode(data)
        except ProtocolError:
            pass
