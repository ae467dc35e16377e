"""Wireless remote bytes and the operator mapping."""
from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.h1.remote import (
    BUTTONS, ModeRequest, RemoteError, RemoteMapping, RemoteState, decode_remote, mode_request, velocity,
)
from pimd.errors import ConfigError
from pimd.typed_config import from_dict


def remote_bytes(buttons: int = 0, lx: float = 0.0, rx: float = 0.0, ry: float = 0.0, ly: float = 0.0) -> bytes:
    raw = bytearray(40)
    raw[0:2] = b"\xaa\x55"  # header bytes the decoder must ignore
    struct.pack_into("<H", raw, 2, buttons)
    struct.pack_into("<f", raw, 4, lx)
    struct.pack_into("<f", raw, 8, rx)
    struct.pack_into("<f", raw, 12, ry)
    struct.pack_into("<f", raw, 16, 0.75)  # not a stick we read
    struct.pack_into("<f", raw, 20, ly)
    return bytes(raw)


def test_decode_buttons_and_sticks():
    bits = 1 << 2 | 1 << 8 | 1 << 15  # start, A, left
    r = decode_remote(remote_bytes(bits, lx=0.25, rx=-0.5, ry=0.125, ly=1.0))
    assert r == RemoteState(bits, 0.25, -0.5, 0.125, 1.0)
    assert r.held == ("start", "A", "left")
    assert r.pressed("A") and not r.pressed("B")


def test_every_button_bit():
    for name, bit in BUTTONS.items():
        assert decode_remote(remote_bytes(1 << bit)).held == (name,)


def test_bad_length():
    with pytest.raises(RemoteError, match="wireless_remote: length 39 bytes, expected 40"):
        decode_remote(bytes(39))


@settings(max_examples=200, deadline=None, database=None)
@given(st.binary(max_size=64))
def test_fuzz_decode_and_map(data):
    try:
        r = decode_remote(data)
    except RemoteError:
        return
    vx, vy, wz = velocity(r, RemoteMapping())
    assert all(math.isfinite(v) for v in (vx, vy, wz))
    assert abs(vx) <= 1.0 and abs(vy) <= 0.5 and abs(wz) <= 1.0


def test_mode_requests_fire_on_press_only():
    idle = RemoteState()
    start = RemoteState(1 << BUTTONS["start"])
    assert mode_request(None, start) is ModeRequest.STAND
    assert mode_request(idle, start) is ModeRequest.STAND
    assert mode_request(start, start) is None  # held, not pressed again
    a = RemoteState(1 << BUTTONS["A"])
    assert mode_request(idle, a) is ModeRequest.WALK
    both = RemoteState(1 << BUTTONS["A"] | 1 << BUTTONS["select"])
    assert mode_request(idle, both) is ModeRequest.DAMP
    assert mode_request(idle, RemoteState(1 << BUTTONS["B"])) is None


def test_velocity_mapping():
    m = RemoteMapping(max_vx=1.0, max_vy=0.5, max_yaw_rate=2.0, deadzone=0.1)
    assert velocity(RemoteState(ly=1.0, lx=-1.0, rx=1.0), m) == (1.0, 0.5, -2.0)
    assert velocity(RemoteState(ly=0.05, lx=0.1, rx=-0.09), m) == (0.0, 0.0, 0.0)  # inside the deadzone
    vx, _, _ = velocity(RemoteState(ly=0.55), m)
    assert vx == pytest.approx(0.5)  # rescaled past the deadzone
    assert velocity(RemoteState(ly=5.0), m)[0] == 1.0  # clamped
    assert velocity(RemoteState(ly=float("nan"), rx=float("inf")), m) == (0.0, 0.0, 0.0)


def test_mapping_config():
    assert from_dict(RemoteMapping, {"max_vx": 0.8}, "h1.yaml").max_vx == 0.8
    with pytest.raises(ConfigError, match="h1.yaml: field 'remote.deadzone': 1.5 must be in"):
        from_dict(RemoteMapping, {"deadzone": 1.5}, "h1.yaml", "remote")
    with pytest.raises(ConfigError, match="max_vy"):
        from_dict(RemoteMapping, {"max_vy": -1}, "h1.yaml", "remote")
