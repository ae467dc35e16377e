"""Fuzzing the H1 receive path: the CDR decoders, the wireless remote and H1Driver.ingest_lowstate
(what zenoh's callback runs for every rt/lowstate sample) with random bytes, cut and padded
samples, and valid samples with one field mutated (NaN/Inf/huge floats, bit patterns, header,
CRC, tick). Rule: a decoder raises only CodecError; the driver never raises, never hands out a
non-finite state or operator velocity, and counts every sample it does not take.

Packets are hand-built from the facts' offsets (unitree-h1.md), not with the encoder."""
from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pimd.drivers.h1.cdr import (
    LOWCMD_SIZE, LOWSTATE_SIZE, CodecError, LowStateCoreReader, decode_lowcmd, decode_lowstate, lowstate_crc,
)
from pimd.drivers.h1.driver import H1Driver, H1ZenohConfig
from pimd.drivers.h1.remote import RemoteMapping, decode_remote, mode_request, velocity

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
WIRE = 4  # CDR encapsulation header: body offsets + 4

# float32 fields of LowState_ a tick reads, by body offset (facts): IMU quaternion, gyro, acc; per fitted motor
# (slot 9 is not fitted, its values are never read) q, dq, tau_est
IMU_FIELDS = [24 + 4 * k for k in range(10)]
MOTOR_FIELDS = [80 + 48 * i + off for i in range(20) if i != 9 for off in (0, 4, 12)]
TICK_AT = 1096
REMOTE_AT = 1100
CRC_AT = 1172

bad_floats = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45]),
    st.floats(width=32, allow_nan=True, allow_infinity=True),
)


def sample(tick: int = 1, quat=(1.0, 0.0, 0.0, 0.0)) -> bytearray:
    """A plausible LowState_ sample built by hand: robot upright, joints near zero."""
    buf = bytearray(LOWSTATE_SIZE)
    buf[0:4] = b"\x00\x01\x00\x00"
    buf[WIRE:WIRE + 2] = b"\xfe\xef"
    buf[WIRE + 2] = 0xFF
    struct.pack_into("<4f", buf, WIRE + 24, *quat)
    struct.pack_into("<3f", buf, WIRE + 52, 0.0, 0.0, 9.81)
    for i in range(20):
        struct.pack_into("<fff", buf, WIRE + 80 + 48 * i, 0.01 * i, -0.01 * i, 0.1 * i)
    struct.pack_into("<I", buf, WIRE + TICK_AT, tick)
    struct.pack_into("<I", buf, WIRE + CRC_AT, lowstate_crc(buf))
    return buf


def driver(check_crc: bool = False) -> H1Driver:
    return H1Driver(config=H1ZenohConfig(check_state_crc=check_crc))


def assert_books_balance(d: H1Driver) -> None:
    s = d.stats()
    taken = s["accepted"] + s["tick_zero"] + sum(s["rejected"].values()) + s["late"] - s["resyncs"]
    assert s["received"] == taken, s


def assert_finite_state(d: H1Driver) -> None:
    state = d.read()
    if state is not None:
        for name in ("q", "dq", "tau"):
            assert np.isfinite(getattr(state, name)).all(), name
        for name in ("quat", "gyro", "acc"):
            assert np.isfinite(getattr(state.imu, name)).all(), name
        assert abs(np.linalg.norm(state.imu.quat) - 1.0) < 1e-6
    assert all(math.isfinite(v) for v in d.velocity_command())


# ------------------------------------------------------------------------------------- decoders

@FUZZ
@given(st.binary(max_size=2 * LOWSTATE_SIZE))
def test_decoders_raise_only_codec_errors_on_random_bytes(data):
    for decode in (decode_lowstate, decode_lowcmd, LowStateCoreReader(range(20)).read, decode_remote):
        try:
            decode(data)
        except CodecError as e:
            assert "\n" not in str(e)


@FUZZ
@given(st.integers(0, LOWSTATE_SIZE - 1), st.binary(min_size=1, max_size=64), st.booleans())
def test_decoders_refuse_every_wrong_length_of_a_valid_sample(cut, extra, longer):
    data = bytes(sample()[:cut]) if not longer else bytes(sample()) + extra
    for decode in (decode_lowstate, LowStateCoreReader(range(20)).read):
        try:
            decode(data)
        except CodecError as e:
            assert e.reason in ("truncated", "oversize", "header")
        else:
            raise AssertionError(f"{len(data)} bytes decoded")
    try:
        decode_lowcmd(data[:LOWCMD_SIZE - 1])
    except CodecError:
        pass
    else:
        raise AssertionError("a short LowCmd_ decoded")


@FUZZ
@given(st.binary(min_size=40, max_size=40))
def test_remote_bytes_never_give_a_non_finite_or_oversized_velocity(data):
    state = decode_remote(data)
    m = RemoteMapping()
    vx, vy, wz = velocity(state, m)
    assert abs(vx) <= m.max_vx and abs(vy) <= m.max_vy and abs(wz) <= m.max_yaw_rate
    mode_request(None, state)


# ------------------------------------------------------------------------------------- driver

@FUZZ
@given(st.lists(st.binary(max_size=LOWSTATE_SIZE + 8), min_size=1, max_size=5))
def test_driver_takes_random_payloads_without_raising(payloads):
    d = driver()
    for k, p in enumerate(payloads):
        d.ingest_lowstate(p, float(k))
        assert_finite_state(d)
    assert_books_balance(d)


@FUZZ
@given(st.sampled_from(IMU_FIELDS + MOTOR_FIELDS), bad_floats)
def test_one_float_field_mutated_is_refused_or_finite(offset, value):
    d = driver()
    d.ingest_lowstate(bytes(sample(tick=1)), 0.0)
    assert d.read() is not None
    buf = sample(tick=2)
    struct.pack_into("<f", buf, WIRE + offset, value)
    d.ingest_lowstate(bytes(buf), 1.0)
    state = d.read()
    if not math.isfinite(np.float32(value)):
        assert state is None and d.stats()["rejected"]["decode"] == 1
    if state is not None:
        assert np.isfinite(state.q).all() and np.isfinite(state.dq).all() and np.isfinite(state.tau).all()
        assert np.isfinite(state.imu.quat).all() and np.isfinite(state.imu.gyro).all() and np.isfinite(state.imu.acc).all()
    assert_books_balance(d)
    assert [f.kind for f in d.poll_faults() if f.kind != "stale"] == (["decode"] if state is None else [])


@FUZZ
@given(st.integers(0, LOWSTATE_SIZE - 1), st.integers(1, 255), st.booleans())
def test_one_byte_mutated_never_raises_and_crc_catches_it(at, xor, check_crc):
    d = driver(check_crc)
    buf = sample(tick=7)
    buf[at] ^= xor
    d.ingest_lowstate(bytes(buf), 0.0)
    assert_finite_state(d)
    assert_books_balance(d)
    s = d.stats()
    if check_crc and at >= WIRE and not (WIRE + 77 < at < WIRE + 80):  # pad bytes after motor 0's mode are not in the C struct
        assert s["accepted"] == 0  # every covered byte is in the CRC, and so is the CRC itself
    if at < 2:
        assert s["rejected"]["header"] == 1


@FUZZ
@given(st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=40))
def test_ticks_in_any_order_hand_out_only_newer_states(ticks):
    """Duplicated, reordered and old ticks are never handed out as the newest state, except when the
    driver counts a resync (the robot's counter restarted)."""
    d = driver()
    last = None
    for k, tick in enumerate(ticks):
        resyncs = d.stats()["resyncs"]
        d.ingest_lowstate(bytes(sample(tick=tick)), float(k))
        state = d.read()
        if tick == 0:
            assert state is None
            continue
        if state is None:
            continue
        assert state.seq == tick
        if last is not None and d.stats()["resyncs"] == resyncs:
            assert 0 < (tick - last) & 0xFFFFFFFF < 1 << 31
        last = tick
    assert_books_balance(d)
    assert d.stats()["dropped"] >= 0


def test_quaternion_norm_far_from_one_is_refused():
    d = driver()
    for k, quat in enumerate([(0.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0), (3e38, 3e38, 0.0, 0.0)]):
        d.ingest_lowstate(bytes(sample(tick=k + 1, quat=quat)), float(k))
        assert d.read() is None
    assert d.stats()["rejected"]["decode"] == 3


@FUZZ
@given(st.sampled_from(IMU_FIELDS[4:] + MOTOR_FIELDS), st.sampled_from([1e6, -1e9, 3.4e38, -2.0e30, 7.7e15]))
def test_a_garbled_but_finite_value_is_refused_like_nan(offset, value):
    """LowState_'s CRC is not checked by default (its layout is derived), so a flipped exponent bit
    reaches the driver as an absurd but finite number (a joint at 1e30 rad, a gyro at 1e9 rad/s): it
    was handed on as the state, where the loop's checks trip and damp a walking robot for one bad
    sample; it is a bad sample (dropped, counted), as the GR-1 driver drops implausible replies."""
    d = driver()
    buf = sample(tick=1)
    struct.pack_into("<f", buf, WIRE + offset, value)
    d.ingest_lowstate(bytes(buf), 0.0)
    assert d.read() is None and d.stats()["rejected"]["decode"] == 1
    assert [f.kind for f in d.poll_faults() if f.kind != "stale"] == ["decode"]
    d.ingest_lowstate(bytes(sample(tick=2)), 1.0)
    assert d.read() is not None  # the next good sample is taken
