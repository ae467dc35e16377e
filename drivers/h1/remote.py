"""Unitree wireless remote, as the robot copies it into ``LowState_.wireless_remote``.

Layout (40 bytes): bytes 2-3 a little-endian u16 of button bits, float32 sticks lx @4,
rx @8, ry @12, ly @20 (each -1..1; +x right, +y forward).

Operator mapping (what the daemon gets from :func:`mode_request` / :func:`velocity`),
chosen to match Unitree's own deploy scripts once the robot is in debug mode:

=========  =====================================================================
select     ``damp``  (kp 0, kd > 0); wins over anything pressed with it
start      ``stand`` (ramp to the default pose and hold)
A          ``walk``  (run the policy)
left stick forward/back -> vx, left/right -> vy (pushed right = negative vy)
right stick left/right  -> yaw rate (pushed right = turn clockwise = negative)
=========  =====================================================================

Requests fire on the press (rising edge), so holding a button asks once.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum

from pimd.drivers.h1.cdr import CodecError
from pimd.errors import ConfigError

REMOTE_SIZE = 40
BUTTONS: dict[str, int] = {
    "R1": 0, "L1": 1, "start": 2, "select": 3, "R2": 4, "L2": 5, "F1": 6, "F2": 7,
    "A": 8, "B": 9, "X": 10, "Y": 11, "up": 12, "right": 13, "down": 14, "left": 15,
}
_REMOTE = struct.Struct("<2xHfff4xf16x")  # buttons, lx, rx, ry, (16: not decoded), ly


class RemoteError(CodecError):
    reason = "remote"


@dataclass(frozen=True)
class RemoteState:
    buttons: int = 0  # bit i set = button i held (see BUTTONS)
    lx: float = 0.0
    rx: float = 0.0
    ry: float = 0.0
    ly: float = 0.0

    def pressed(self, name: str) -> bool:
        return bool(self.buttons >> BUTTONS[name] & 1)

    @property
    def held(self) -> tuple[str, ...]:
        return tuple(n for n, bit in BUTTONS.items() if self.buttons >> bit & 1)


def decode_remote(data: bytes) -> RemoteState:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise RemoteError(f"wireless_remote: payload of type {type(data).__name__} is not bytes", "payload", type(data).__name__)
    if len(data) != REMOTE_SIZE:
        raise RemoteError(f"wireless_remote: length {len(data)} bytes, expected {REMOTE_SIZE}", "length", len(data))
    buttons, lx, rx, ry, ly = _REMOTE.unpack(data)
    return RemoteState(buttons, lx, rx, ry, ly)


def encode_remote(state: RemoteState) -> bytes:
    """The 40 bytes a robot would carry for ``state`` (other bytes zero); for emulators and tests."""
    return _REMOTE.pack(state.buttons, state.lx, state.rx, state.ry, state.ly)


class ModeRequest(str, Enum):
    DAMP = "damp"
    STAND = "stand"
    WALK = "walk"


_REQUESTS = ((ModeRequest.DAMP, "select"), (ModeRequest.STAND, "start"), (ModeRequest.WALK, "A"))


def mode_request(prev: RemoteState | None, cur: RemoteState) -> ModeRequest | None:
    """The request of a button that went down between ``prev`` and ``cur``, damp first."""
    down = cur.buttons & ~(prev.buttons if prev is not None else 0)
    for request, name in _REQUESTS:
        if down >> BUTTONS[name] & 1:
            return request
    return None


@dataclass(frozen=True)
class RemoteMapping:
    """Stick to velocity scaling (m/s, m/s, rad/s at full deflection)."""

    max_vx: float = 1.0
    max_vy: float = 0.5
    max_yaw_rate: float = 1.0
    deadzone: float = 0.05  # |stick| below this reads as 0 (sticks rest slightly off-centre)

    def validate(self, where: str, path: str) -> None:
        for name in ("max_vx", "max_vy", "max_yaw_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"{where}: field '{path}.{name}': {v!r} must be a finite number >= 0")
        if not 0 <= self.deadzone < 1:
            raise ConfigError(f"{where}: field '{path}.deadzone': {self.deadzone!r} must be in [0, 1)")


def _axis(v: float, deadzone: float) -> float:
    if not math.isfinite(v) or abs(v) <= deadzone:
        return 0.0  # a garbled stick reads as centred, never as full speed
    v = max(-1.0, min(1.0, v))
    return math.copysign((abs(v) - deadzone) / (1.0 - deadzone), v)


def velocity(state: RemoteState, mapping: RemoteMapping) -> tuple[float, float, float]:
    """(vx forward, vy left, yaw rate counter-clockwise) in the base frame."""
    return (
        mapping.max_vx * _axis(state.ly, mapping.deadzone),
        -mapping.max_vy * _axis(state.lx, mapping.deadzone),
        -mapping.max_yaw_rate * _axis(state.rx, mapping.deadzone),
    )
