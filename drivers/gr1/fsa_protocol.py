"""Fourier FSA "fast" binary protocol: UDP port 2335, big endian, first byte the command.

Requests carry float32 payloads in the actuator's units (degrees, degrees/s, amperes at the
motor). Replies start with one status byte, which Fourier's own tools ignore; it is kept here
as `status` but not checked. Reply lengths differ (13 / 5 / 17 bytes), so the length alone
tells which reply a datagram is. Both directions are here: the driver encodes requests and
decodes replies, the emulator does the reverse.

Figures: shared/facts/fourier-gr1.md ("Actuators: FSA over UDP").
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from pimd.drivers.gr1.errors import ProtocolError
from pimd.errors import ConfigError

FAST_PORT = 2335


class FsaCommand(IntEnum):
    ENABLE = 0x01
    DISABLE = 0x02
    CLEAR_FAULT = 0x03
    POSITION_MODE = 0x04
    VELOCITY_MODE = 0x05
    TORQUE_MODE = 0x06
    CURRENT_MODE = 0x07
    PD_MODE = 0x09  # v2 firmware
    POSITION_SETPOINT = 0x0A
    VELOCITY_SETPOINT = 0x0B
    CURRENT_SETPOINT = 0x0D
    PD_SETPOINT = 0x0E  # v2
    READ_PVC = 0x1A  # position, velocity, current
    READ_ERROR = 0x1B
    READ_PVCT = 0x1D  # v2: position, velocity, current, torque
    PD_GAINS = 0xA1  # v2


# Request payload fields (all float32), in wire order.
_REQUEST_FIELDS: dict[FsaCommand, tuple[str, ...]] = {
    FsaCommand.POSITION_SETPOINT: ("position_deg", "velocity_ff_dps", "current_ff_a"),
    FsaCommand.VELOCITY_SETPOINT: ("velocity_dps", "current_ff_a"),
    FsaCommand.CURRENT_SETPOINT: ("current_a",),
    FsaCommand.PD_SETPOINT: ("position_deg",),
    FsaCommand.PD_GAINS: ("kp", "kd"),
}
_REQUEST_STRUCTS = {cmd: struct.Struct(">B" + "f" * len(_REQUEST_FIELDS.get(cmd, ()))) for cmd in FsaCommand}

_PVC = struct.Struct(">Bfff")
_ERROR = struct.Struct(">Bi")
_PVCT = struct.Struct(">Bffff")


def _label(command: int) -> str:
    try:
        name = FsaCommand(command).name.lower().replace("_", " ")
    except ValueError:
        name = "unknown command"
    return f"FSA 0x{command:02X} {name}"


@dataclass(frozen=True)
class FsaRequest:
    command: FsaCommand
    values: tuple[float, ...]  # per _REQUEST_FIELDS[command]; empty for the others

    def field(self, name: str) -> float:
        return self.values[_REQUEST_FIELDS[self.command].index(name)]


@dataclass(frozen=True)
class FsaPvc:
    """Reply to READ_PVC, actuator units (output side)."""

    position_deg: float
    velocity_dps: float
    current_a: float
    status: int = FsaCommand.READ_PVC


@dataclass(frozen=True)
class FsaPvct:
    """Reply to READ_PVCT (v2)."""

    position_deg: float
    velocity_dps: float
    current_a: float
    torque_nm: float
    status: int = FsaCommand.READ_PVCT


@dataclass(frozen=True)
class ActuatorUnits:
    """Per-actuator conversion from config: output torque = torque_constant * current."""

    torque_constant: float  # N*m per A

    def validate(self, where: str, path: str = "") -> None:
        if not (math.isfinite(self.torque_constant) and self.torque_constant > 0):
            p = f"{path}.torque_constant" if path else "torque_constant"
            raise ConfigError(f"{where}: field '{p}': must be a positive number (N*m/A), got {self.torque_constant!r}")

    def torque(self, current_a: float) -> float:
        return current_a * self.torque_constant

    def current(self, torque_nm: float) -> float:
        return torque_nm / self.torque_constant


_DEG = math.pi / 180.0


def deg_to_rad(value):
    """Degrees to radians; floats or numpy arrays."""
    return value * _DEG


def rad_to_deg(value):
    return value / _DEG


# -- requests (driver -> actuator) -----------------------------------------------------------

def encode_request(command: FsaCommand, *values: float) -> bytes:
    """Any request; values per the command's payload (none for enable, modes, reads...)."""
    try:
        command = FsaCommand(command)
    except ValueError:
        raise ProtocolError(f"FSA request: unknown command {command!r}", frame="FSA request") from None
    fields = _REQUEST_FIELDS.get(command, ())
    label = _label(command)
    if len(values) != len(fields):
        raise ProtocolError(f"{label}: expected {len(fields)} values ({', '.join(fields) or 'none'}), got {len(values)}",
                            frame=label)
    for name, v in zip(fields, values):
        if not math.isfinite(v):
            raise ProtocolError(f"{label}: {name} is {v!r}, not a finite number", frame=label)
    try:
        return _REQUEST_STRUCTS[command].pack(command, *values)
    except OverflowError:
        raise ProtocolError(f"{label}: a value in {values!r} does not fit a float32", frame=label) from None


def encode_position_setpoint(position_deg: float, velocity_ff_dps: float = 0.0, current_ff_a: float = 0.0) -> bytes:
    return encode_request(FsaCommand.POSITION_SETPOINT, position_deg, velocity_ff_dps, current_ff_a)


def encode_velocity_setpoint(velocity_dps: float, current_ff_a: float = 0.0) -> bytes:
    return encode_request(FsaCommand.VELOCITY_SETPOINT, velocity_dps, current_ff_a)


def encode_current_setpoint(current_a: float) -> bytes:
    return encode_request(FsaCommand.CURRENT_SETPOINT, current_a)


def encode_pd_setpoint(position_deg: float) -> bytes:
    """v2 PD mode target (the firmware's PD law uses the gains set by PD_GAINS)."""
    return encode_request(FsaCommand.PD_SETPOINT, position_deg)


def encode_pd_gains(kp: float, kd: float) -> bytes:
    """v2 PD gains, in the firmware's own gain units."""
    return encode_request(FsaCommand.PD_GAINS, kp, kd)


def decode_request(data: bytes) -> FsaRequest:
    """A request as the actuator (the emulator) sees it."""
    if len(data) < 1:
        raise ProtocolError("FSA request: expected at least 1 byte, got 0", frame="FSA request", expected=1, actual=0)
    try:
        command = FsaCommand(data[0])
    except ValueError:
        raise ProtocolError(f"FSA request: unknown command byte 0x{data[0]:02X}", frame="FSA request") from None
    layout = _REQUEST_STRUCTS[command]
    label = _label(command)
    _check_length(label, layout.size, data)
    values = layout.unpack(data)[1:]
    _check_finite(label, _REQUEST_FIELDS.get(command, ()), values)
    return FsaRequest(command, values)


# -- replies (actuator -> driver) ------------------------------------------------------------

def encode_pvc_reply(pvc: FsaPvc) -> bytes:
    return _encode_reply(FsaCommand.READ_PVC, _PVC, pvc.status, (pvc.position_deg, pvc.velocity_dps, pvc.current_a))


def decode_pvc_reply(data: bytes) -> FsaPvc:
    label = f"{_label(FsaCommand.READ_PVC)} reply"
    _check_length(label, _PVC.size, data)
    status, *values = _PVC.unpack(data)
    _check_finite(label, ("position", "velocity", "current"), values)
    return FsaPvc(*values, status=status)


def encode_pvct_reply(pvct: FsaPvct) -> bytes:
    return _encode_reply(FsaCommand.READ_PVCT, _PVCT, pvct.status,
                         (pvct.position_deg, pvct.velocity_dps, pvct.current_a, pvct.torque_nm))


def decode_pvct_reply(data: bytes) -> FsaPvct:
    label = f"{_label(FsaCommand.READ_PVCT)} reply"
    _check_length(label, _PVCT.size, data)
    status, *values = _PVCT.unpack(data)
    _check_finite(label, ("position", "velocity", "current", "torque"), values)
    return FsaPvct(*values, status=status)


def encode_error_reply(code: int, status: int = FsaCommand.READ_ERROR) -> bytes:
    label = f"{_label(FsaCommand.READ_ERROR)} reply"
    try:
        return _ERROR.pack(status, code)
    except struct.error as e:
        raise ProtocolError(f"{label}: cannot encode status {status!r} / code {code!r} ({e})", frame=label) from None


def decode_error_reply(data: bytes) -> int:
    """The actuator's error code (0 = none); a signed 32-bit integer on the wire."""
    _check_length(f"{_label(FsaCommand.READ_ERROR)} reply", _ERROR.size, data)
    return _ERROR.unpack(data)[1]


def _encode_reply(command: FsaCommand, layout: struct.Struct, status: int, values: tuple[float, ...]) -> bytes:
    label = f"{_label(command)} reply"
    if not 0 <= status <= 0xFF:
        raise ProtocolError(f"{label}: status byte {status!r} is out of 0..255", frame=label)
    for v in values:
        if not math.isfinite(v):
            raise ProtocolError(f"{label}: value {v!r} is not a finite number", frame=label)
    try:
        return layout.pack(status, *values)
    except OverflowError:
        raise ProtocolError(f"{label}: a value in {values!r} does not fit a float32", frame=label) from None


def _check_length(label: str, expected: int, data: bytes) -> None:
    if len(data) != expected:
        raise ProtocolError(f"{label}: expected {expected} bytes, got {len(data)}", frame=label,
                            expected=expected, actual=len(data))


def _check_finite(label: str, names: tuple[str, ...], values) -> None:
    for name, v in zip(names, values):
        if not math.isfinite(v):
            raise ProtocolError(f"{label}: {name} is {v!r}, not a finite number", frame=label)
