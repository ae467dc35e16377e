"""The open "MIT mode" CAN protocol of Mini Cheetah-style actuators (classic CAN, 8-byte
command, 6-byte reply), for GR-1 rebuilds on CAN actuators.

Each value maps linearly from its configured [min, max] onto an unsigned integer of its width
(clamped to the range), packed big-endian across byte boundaries. The motor applies
tau = kp (p_des - p) + kd (v_des - v) + t_ff and answers every command with its state.

Figures: shared/facts/can-mit-actuators.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum

from pimd.drivers.gr1.errors import ProtocolError
from pimd.errors import ConfigError

POSITION_BITS = 16
VELOCITY_BITS = 12
GAIN_BITS = 12
TORQUE_BITS = 12
COMMAND_LENGTH = 8
REPLY_LENGTH = 6

ENTER_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFC")
EXIT_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFD")
SET_ZERO = bytes.fromhex("FFFFFFFFFFFFFFFE")


class MitSpecial(Enum):
    ENTER_MOTOR_MODE = ENTER_MOTOR_MODE
    EXIT_MOTOR_MODE = EXIT_MOTOR_MODE
    SET_ZERO = SET_ZERO


@dataclass(frozen=True)
class MitRanges:
    """One motor model's ranges (from config): (min, max) of each wire field."""

    position: tuple[float, float]  # rad
    velocity: tuple[float, float]  # rad/s
    kp: tuple[float, float]  # N*m/rad
    kd: tuple[float, float]  # N*m*s/rad
    torque: tuple[float, float]  # N*m (some models report current in the reply's field)

    @classmethod
    def mini_cheetah(cls) -> "MitRanges":
        """The Mini Cheetah driver's ranges (other models differ: take them from config)."""
        return cls(position=(-12.5, 12.5), velocity=(-65.0, 65.0), kp=(0.0, 500.0), kd=(0.0, 5.0), torque=(-18.0, 18.0))

    def validate(self, where: str, path: str = "") -> None:
        for f in fields(self):
            lo, hi = getattr(self, f.name)
            p = f"{path}.{f.name}" if path else f.name
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConfigError(f"{where}: field '{p}': must be (min, max) with min < max, got {(lo, hi)!r}")
            if f.name in ("kp", "kd") and lo < 0:
                raise ConfigError(f"{where}: field '{p}': gains cannot be negative, got {(lo, hi)!r}")


@dataclass(frozen=True)
class MitCommand:
    position: float
    velocity: float
    kp: float
    kd: float
    torque: float


@dataclass(frozen=True)
class MitReply:
    motor_id: int
    position: float
    velocity: float
    torque: float


def float_to_uint(value: float, lo: float, hi: float, bits: int) -> int:
    """value clamped to [lo, hi], mapped onto 0 .. 2^bits - 1, rounded to nearest."""
    if not math.isfinite(value):
        raise ProtocolError(f"MIT: cannot encode {value!r}", frame="MIT command")
    top = (1 << bits) - 1
    scaled = (min(max(value, lo), hi) - lo) * top / (hi - lo)
    return min(top, int(math.floor(scaled + 0.5)))


def uint_to_float(code: int, lo: float, hi: float, bits: int) -> float:
    return lo + code * (hi - lo) / ((1 << bits) - 1)


def pack_command(ranges: MitRanges, position: float, velocity: float, kp: float, kd: float, torque: float) -> bytes:
    """The 8-byte command frame (its CAN id is the motor id)."""
    for name, v in (("position", position), ("velocity", velocity), ("kp", kp), ("kd", kd), ("torque", torque)):
        if not math.isfinite(v):
            raise ProtocolError(f"MIT command: {name} is {v!r}, not a finite number", frame="MIT command")
    p = float_to_uint(position, *ranges.position, POSITION_BITS)
    v = float_to_uint(velocity, *ranges.velocity, VELOCITY_BITS)
    k = float_to_uint(kp, *ranges.kp, GAIN_BITS)
    d = float_to_uint(kd, *ranges.kd, GAIN_BITS)
    t = float_to_uint(torque, *ranges.torque, TORQUE_BITS)
    if p == 0xFFFF and v == k == d == 0xFFF and t in (0xFFC, 0xFFD, 0xFFE):
        # Everything at its maximum would read as a special frame (exit motor mode...):
        # move the torque one or two steps to the nearest code that is not one.
        t = 0xFFB if t < 0xFFE else 0xFFF
    return bytes((p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (k >> 8), k & 0xFF,
                  d >> 4, ((d & 0xF) << 4) | (t >> 8), t & 0xFF))


def unpack_command(ranges: MitRanges, data: bytes) -> MitCommand:
    """A command frame as the motor (the emulator) reads it; check special_frame first."""
    _check_length("MIT command", COMMAND_LENGTH, data)
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    k = ((data[3] & 0xF) << 8) | data[4]
    d = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(uint_to_float(p, *ranges.position, POSITION_BITS), uint_to_float(v, *ranges.velocity, VELOCITY_BITS),
                      uint_to_float(k, *ranges.kp, GAIN_BITS), uint_to_float(d, *ranges.kd, GAIN_BITS),
                      uint_to_float(t, *ranges.torque, TORQUE_BITS))


def special_frame(data: bytes) -> MitSpecial | None:
    """Which special command an 8-byte frame is, or None for an ordinary command."""
    try:
        return MitSpecial(bytes(data))
    except ValueError:
        return None


def pack_reply(ranges: MitRanges, motor_id: int, position: float, velocity: float, torque: float) -> bytes:
    if not 0 <= motor_id <= 0xFF:
        raise ProtocolError(f"MIT reply: motor id {motor_id!r} is out of 0..255", frame="MIT reply")
    for name, val in (("position", position), ("velocity", velocity), ("torque", torque)):
        if not math.isfinite(val):
            raise ProtocolError(f"MIT reply: {name} is {val!r}, not a finite number", frame="MIT reply")
    p = float_to_uint(position, *ranges.position, POSITION_BITS)
    v = float_to_uint(velocity, *ranges.velocity, VELOCITY_BITS)
    t = float_to_uint(torque, *ranges.torque, TORQUE_BITS)
    return bytes((motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8), t & 0xFF))


def unpack_reply(ranges: MitRanges, data: bytes) -> MitReply:
    _check_length("MIT reply", REPLY_LENGTH, data)
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return MitReply(data[0], uint_to_float(p, *ranges.position, POSITION_BITS),
                    uint_to_float(v, *ranges.velocity, VELOCITY_BITS), uint_to_float(t, *ranges.torque, TORQUE_BITS))


def _check_length(label: str, expected: int, data: bytes) -> None:
    if len(data) != expected:
        raise ProtocolError(f"{label}: expected {expected} bytes, got {len(data)}", frame=label,
                            expected=expected, actual=len(data))
