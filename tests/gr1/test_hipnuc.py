"""GR-1's HiPNUC IMU: the decoder against frames built here by hand from the manual's field table
(fourier-gr1.md, "IMU": offsets, types, CRC-16/XMODEM written out bit by bit, not pimd's encoder),
resynchronisation and its counters, the serial reader on a real pseudo-terminal, and the driver
starting (or refusing to) on it."""
from __future__ import annotations

import contextlib
import math
import os
import struct
import threading
import time

import numpy as np
import pytest
from cli_refusal import refused
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.cli import main
from pimd.drivers.base import ImuState
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.hipnuc import HipnucDecoder, encode_imu91
from pimd.drivers.gr1.hipnuc_face import HipnucPty
from pimd.drivers.gr1.imu import GR1ImuError
from pimd.drivers.gr1.imu_serial import HipnucSerialImu
from pimd.drivers.gr1.pty_port import PtyPort


def crc16_xmodem_bitwise(data: bytes) -> int:
    """The published algorithm: poly 0x1021, init 0, MSB first, no reflection, no final XOR."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def payload_91(time_ms=1234, acc=(0.0, 0.0, -1.0), gyro=(0.0, 0.0, 0.0), quat=(0.0, 0.0, -1.0, 0.0),
               euler=(180.0, 0.0, 90.0), mag=(10.0, -20.0, 30.0), status=0x0001, temperature=31,
               pressure=100000.0) -> bytes:
    """The 76-byte 0x91 payload, field by field at the manual's offsets."""
    p = bytearray(76)
    struct.pack_into("<B", p, 0, 0x91)
    struct.pack_into("<H", p, 1, status)
    struct.pack_into("<b", p, 3, temperature)
    struct.pack_into("<f", p, 4, pressure)
    struct.pack_into("<I", p, 8, time_ms)
    struct.pack_into("<3f", p, 12, *acc)
    struct.pack_into("<3f", p, 24, *gyro)
    struct.pack_into("<3f", p, 36, *mag)
    struct.pack_into("<f", p, 48, euler[0])
    struct.pack_into("<f", p, 52, euler[1])
    struct.pack_into("<f", p, 56, euler[2])
    struct.pack_into("<4f", p, 60, *quat)  # w, x, y, z
    return bytes(p)


def frame(payload: bytes) -> bytes:
    head = bytes((0x5A, 0xA5)) + struct.pack("<H", len(payload))
    return head + struct.pack("<H", crc16_xmodem_bitwise(head + payload)) + payload


GOLDEN = frame(payload_91())


def test_the_tests_crc_is_xmodem():
    assert crc16_xmodem_bitwise(b"123456789") == 0x31C3  # CRC-16/XMODEM's published check value


def test_golden_frame_decodes_field_by_field():
    assert len(GOLDEN) == 82
    d = HipnucDecoder()
    (s,) = d.feed(GOLDEN)
    assert (s.status, s.temperature_c, s.pressure_pa, s.time_ms) == (1, 31, 100000.0, 1234)
    assert s.acc_g == (0.0, 0.0, -1.0) and s.gyro_dps == (0.0, 0.0, 0.0) and s.mag_ut == (10.0, -20.0, 30.0)
    assert s.euler_deg == (180.0, 0.0, 90.0) and s.quat_wxyz == (0.0, 0.0, -1.0, 0.0)
    assert d.counts == {"frames": 1, "bad_crc": 0, "bad_length": 0, "resyncs": 0, "bytes_skipped": 0,
                        "other_tags": 0, "bad_values": 0}


def test_pimds_encoder_writes_the_manuals_layout():
    """The emulator's frames equal the hand-built ones (same values)."""
    ours = encode_imu91(1234, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0), (0.0, 0.0, -1.0, 0.0), status=1, temperature_c=31,
                        pressure_pa=100000.0, mag_ut=(10.0, -20.0, 30.0))
    euler = struct.unpack_from("<3f", ours, 6 + 48)
    assert ours == frame(payload_91(euler=euler))


def test_upright_still_unit_reads_as_an_upright_base():
    """The facts' upright reading (quaternion (0, 0, -1, 0) in wire order, acc (0, 0, -1) g), through
    the reader's reorder and the upside-down remap: identity, +9.81 up, no rate."""
    from pimd.drivers.gr1.imu_serial import to_base

    (s,) = HipnucDecoder().feed(frame(payload_91(gyro=(10.0, 20.0, 30.0))))
    imu = to_base(s)
    assert np.allclose(imu.quat, (1.0, 0.0, 0.0, 0.0)) and np.allclose(imu.acc, (0.0, 0.0, 9.81))
    assert np.allclose(imu.gyro, np.radians((-20.0, -10.0, -30.0)))  # gyro' = [-g1, -g0, -g2]


def test_split_anywhere_decodes_the_same():
    stream = frame(payload_91(time_ms=1)) + frame(payload_91(time_ms=2)) + frame(payload_91(time_ms=3))
    for cut in range(1, len(stream)):
        d = HipnucDecoder()
        got = d.feed(stream[:cut]) + d.feed(stream[cut:])
        assert [s.time_ms for s in got] == [1, 2, 3], cut
        assert d.counts["bytes_skipped"] == 0 and d.counts["resyncs"] == 0
    d = HipnucDecoder()
    assert [s.time_ms for b in stream for s in d.feed(bytes([b]))] == [1, 2, 3]  # one byte at a time


def test_garbage_bad_crc_and_bad_length_are_counted_and_skipped():
    good = [frame(payload_91(time_ms=t)) for t in range(5)]
    bad_crc = bytearray(good[1])
    bad_crc[30] ^= 0x40
    long_header = bytes((0x5A, 0xA5)) + struct.pack("<H", 600) + b"\x00\x00"  # past the SDK's 512-byte frames
    other = frame(bytes((0x81,)) + bytes(20))  # a good frame of another packet
    nan = frame(payload_91(quat=(math.nan, 0.0, 0.0, 1.0)))
    stream = (b"\x00\x5a\x13garbage" + good[0] + bytes(bad_crc) + good[2] + long_header + good[3] + other + nan
              + b"\x5a" + good[4])
    d = HipnucDecoder()
    got = [s.time_ms for i in range(0, len(stream), 7) for s in d.feed(stream[i:i + 7])]
    assert got == [0, 2, 3, 4]
    c = d.counts
    assert (c["frames"], c["bad_crc"], c["bad_length"], c["other_tags"], c["bad_values"]) == (4, 1, 1, 1, 1)
    # skipped: the 10 bytes before the first frame, the whole corrupted frame, the long header, the stray 0x5A
    assert c["bytes_skipped"] == 10 + 82 + 6 + 1
    assert c["resyncs"] == 4  # a sync found again after each run of bytes that were no frame


def test_after_a_bad_crc_the_scan_restarts_inside_that_frame():
    """A corrupted header whose length runs over the real frame behind it: the rescan from the byte
    after the false sync finds the real one (the SDK's rule)."""
    fake = bytes((0x5A, 0xA5)) + struct.pack("<H", 20) + b"\x00\x00"  # claims 20 bytes: the good frame's first 20
    d = HipnucDecoder()
    got = d.feed(fake + GOLDEN)
    assert len(got) == 1 and d.counts["bad_crc"] == 1 and d.counts["bytes_skipped"] == 6


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(min_value=0, max_value=600), max_size=6))
def test_decoder_never_raises_on_arbitrary_bytes(data, cuts):
    d = HipnucDecoder()
    pieces = [data[a:b] for a, b in zip([0, *sorted(cuts)], [*sorted(cuts), len(data)])]
    got = [s for p in pieces for s in d.feed(p)]
    c = d.counts
    assert len(got) == c["frames"] and c["bytes_skipped"] <= len(data)
    for s in got:
        assert all(math.isfinite(v) for v in (*s.acc_g, *s.gyro_dps, *s.quat_wxyz))


@settings(max_examples=300, deadline=None)
@given(st.integers(6, 80), st.integers(0, 0xFFFF).filter(bool), st.binary(max_size=40))
def test_decoder_drops_a_corrupted_frame_and_keeps_every_intact_one(at, burst, junk):
    """Garbage, then frames of which one has a burst of up to 16 bits flipped in its payload (which
    CRC-16 always catches): every intact frame decodes, the corrupted one never does."""
    frames = [bytearray(frame(payload_91(time_ms=t))) for t in range(10)]
    frames[1][at] ^= burst >> 8
    frames[1][at + 1] ^= burst & 0xFF
    d = HipnucDecoder()
    times = [s.time_ms for s in d.feed(junk + b"".join(bytes(f) for f in frames))]
    assert [t for t in times if t != 1] == [0, *range(2, 10)] and 1 not in times
    assert d.counts["bad_crc"] >= 1


# -- the serial reader on a pseudo-terminal ----------------------------------------------------

@pytest.fixture
def pty_port():
    made = []

    def make() -> PtyPort:
        p = PtyPort("imu")
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def read_tick(imu: HipnucSerialImu, timeout_s: float = 0.5) -> ImuState | None:
    """One tick as the driver runs it: request, take until a sample or the deadline, finish."""
    from pimd.drivers.gr1.polling import wait_readable

    imu.request()
    deadline = time.monotonic() + timeout_s
    got = imu.take()
    while got is None and imu.waiting:
        if not wait_readable([imu.fileno()], deadline) and time.monotonic() >= deadline:
            break
        got = imu.take()
    imu.finish()
    return got


def test_serial_reader_hands_on_the_newest_sample_and_counts(pty_port):
    port = pty_port()
    faults = FaultLog()
    imu = HipnucSerialImu(port.path, 921600, faults)
    imu.open()
    try:
        port.write(b"\x13\x37" + frame(payload_91(time_ms=1)) + frame(payload_91(time_ms=2, gyro=(0.0, 0.0, 90.0))))
        got = read_tick(imu)
        assert got is not None and np.allclose(got.gyro, (0.0, 0.0, -math.pi / 2))  # the newest of the two
        assert read_tick(imu, 0.05) is None  # nothing new: a lost tick, not the old sample again
        (fault,) = faults.drain()
        assert (fault.source, fault.kind) == ("gr1:imu", "timeout") and "ms old" in fault.message
        bad = bytearray(frame(payload_91(time_ms=3)))
        bad[40] ^= 1
        port.write(bytes(bad) + frame(payload_91(time_ms=4)))
        assert read_tick(imu) is not None
        c = imu.counts
        assert (c["frames"], c["bad_crc"], c["resyncs"], c["bytes_skipped"], c["timeouts"]) == (3, 1, 2, 2 + 82, 1)
        assert c["bytes"] == 2 + 4 * 82 and c["max_age_ms"] >= 0
    finally:
        imu.close()


def test_serial_reader_open_failure_names_the_device(tmp_path):
    missing = tmp_path / "ttyUSB9"
    with pytest.raises(GR1ImuError, match=f"cannot open the HiPNUC serial port {missing} at 921600 baud: "
                                          "No such file or directory"):
        HipnucSerialImu(str(missing), 921600, FaultLog()).open()


def test_a_port_that_goes_away_is_counted_not_raised(pty_port):
    port = pty_port()
    faults = FaultLog()
    imu = HipnucSerialImu(port.path, 921600, faults)
    imu.open()
    try:
        port.write(GOLDEN)
        assert read_tick(imu) is not None
        os.close(port.master)  # the device end gone (unplugged)
        port.master = os.open("/dev/null", os.O_WRONLY)  # for the fixture's close
        assert read_tick(imu, 0.05) is None
        kinds = {f.kind for f in faults.drain()}
        assert imu.counts["read_errors"] >= 1 and kinds == {"receive_error", "timeout"}
    finally:
        imu.close()


def test_emulated_unit_streams_at_its_rate_and_reads_back_the_state():
    face = HipnucPty()
    state = ImuState(np.array([math.cos(0.2), math.sin(0.2), 0.0, 0.0]), np.array([0.1, -0.2, 0.3]),
                     np.array([0.5, 1.0, 9.7]))
    face.set(state)
    face.start()
    imu = HipnucSerialImu(face.port.path, 921600, FaultLog())
    imu.open()
    try:
        got = read_tick(imu)
        assert got is not None
        assert np.allclose(got.quat, state.quat, atol=1e-6) and np.allclose(got.gyro, state.gyro, atol=1e-6)
        assert np.allclose(got.acc, state.acc, atol=1e-5)
        time.sleep(0.2)
        before = imu.counts["frames"]
        read_tick(imu)
        assert imu.counts["frames"] - before >= 20  # 0.2 s at 500 Hz is 100 frames; a busy machine lags
        assert imu.counts["bad_crc"] == imu.counts["bytes_skipped"] == 0
    finally:
        imu.close()
        face.close()


# -- the driver on it --------------------------------------------------------------------------

QUICK = {"stop_damping_s": 0.04, "discovery_timeout_s": 0.1, "reply_timeout_s": 0.03}


@contextlib.contextmanager
def streaming(port: PtyPort, chunk, period_s: float = 0.004):
    """``chunk(i)`` written to the port every period until the block ends (the driver's open drops
    what was written before it, as a real port's does)."""
    stop = threading.Event()

    def run():
        i = 0
        while not stop.wait(period_s):
            port.write(chunk(i))
            i += 1

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join(timeout=2.0)


def hipnuc_endpoints(face, port: PtyPort, **extra) -> dict:
    from pimd.drivers.gr1.config import merge

    return merge({**face.endpoints, "imu": {"kind": "hipnuc", "device": port.path}}, {**QUICK, **extra})


def test_driver_reads_the_unit_and_damps_when_it_falls_silent(fsa_face, gr1, pty_port):
    """Frames written per tick: each read carries that tick's sample; silence is a timeout per tick
    and, at loss_limit in a row, timeout_streak (which damps), the last sample standing in."""
    from pimd.drivers.gr1.driver import make_fsa_driver

    face, port = fsa_face(), pty_port()
    d = make_fsa_driver(gr1, hipnuc_endpoints(face, port, loss_limit=3))
    tilted = ImuState(np.array([math.cos(0.1), 0.0, math.sin(0.1), 0.0]), np.zeros(3), np.array([0.0, 0.0, 9.81]))
    from pimd.drivers.gr1.imu import reading_upside_down

    def unit_frame(t: int) -> bytes:
        q, g, a = reading_upside_down(tilted)
        return frame(payload_91(time_ms=t, quat=q, gyro=g, acc=a))

    with streaming(port, unit_frame):
        d.start()
    d.poll_faults()
    try:
        for t in range(1, 4):
            port.write(unit_frame(1000 + t))
            s = d.read()
            assert s is not None and np.allclose(s.imu.quat, tilted.quat, atol=1e-6)
            assert not d.poll_faults()
        kinds = []
        for _ in range(4):
            s = d.read()
            assert s is not None and np.allclose(s.imu.quat, tilted.quat, atol=1e-6)
            kinds.append(sorted(f.kind for f in d.poll_faults() if f.source == "gr1:imu"))
        assert kinds == [["timeout"], ["timeout"], ["timeout", "timeout_streak"], ["timeout", "timeout_streak"]]
        imu = d.stats()["imu"]
        assert imu["frames"] >= 4 and imu["timeouts"] == 4 and imu["bad_crc"] == imu["resyncs"] == 0
    finally:
        d.stop()


def test_driver_start_says_what_arrived_instead_of_frames(fsa_face, gr1, pty_port):
    """A unit at the wrong baud rate sends garbage: start stops with one line naming the device and
    what was read, and the actuators it enabled are disabled again."""
    from pimd.drivers.gr1.driver import make_fsa_driver

    face, port = fsa_face(), pty_port()
    d = make_fsa_driver(gr1, hipnuc_endpoints(face, port))
    with streaming(port, lambda i: bytes(range(256))), pytest.raises(GR1ImuError) as e:
        d.start()
    msg = str(e.value)
    assert msg.startswith(f"GR-1 IMU: no HiPNUC 0x91 frame from {port.path} at 921600 baud (")
    assert " bytes read: 0 good 0x91 frames" in msg and " 0 bytes read" not in msg
    assert "wrong baud rate" in msg and msg.endswith("after 3 tries of 100 ms") and "\n" not in msg
    end = time.monotonic() + 5
    while face.enabled.any() and time.monotonic() < end:
        time.sleep(0.01)
    assert not face.enabled.any()


@pytest.mark.skipif(os.path.exists("/dev/ttyUSB0"), reason="this machine has a /dev/ttyUSB0")
def test_pimd_on_a_machine_without_the_imu_stops_with_one_line(capsys):
    """The systemd service's command, `pimd --robot gr1`, without the unit: one line naming the
    device, exit 2, before any actuator is asked anything."""
    line = refused(capsys, main, ["--robot", "gr1", "--duration", "1"])
    assert line == ("pimd: GR-1 IMU: cannot open the HiPNUC serial port /dev/ttyUSB0 at 921600 baud: No such file or "
                    "directory (unit unplugged, or another device name: imu.device)")


def test_after_a_stall_the_newest_frame_is_handed_on(pty_port):
    """More than one read's worth waiting (a tick that came late): the sample is the newest frame."""
    port = pty_port()
    imu = HipnucSerialImu(port.path, 921600, FaultLog())
    imu.open()
    try:
        backlog = b"".join(frame(payload_91(time_ms=t, gyro=(0.0, 0.0, float(t)))) for t in range(100))  # 8200 bytes
        port.write(backlog)
        got = read_tick(imu)
        assert got is not None and np.allclose(got.gyro, (0.0, 0.0, -math.radians(99.0)))
        assert imu.counts["frames"] == 100 and imu.counts["bytes"] == len(backlog)
    finally:
        imu.close()


def test_emulate_refuses_an_imu_choice_for_h1(capsys):
    from pimd.drivers.emulate_cli import main as emulate

    line = refused(capsys, emulate, ["--robot", "h1", "--imu", "hipnuc"])
    assert line == "pimd-emulate: --imu hipnuc: only the gr1 faces serve a choice of IMU, not h1"
