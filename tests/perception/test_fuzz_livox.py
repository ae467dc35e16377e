"""Fuzzing the Livox SDK2 parsers and the Mid-360 driver's receive path: random bytes, cut and
padded datagrams, valid packets with one header field mutated (length, dot_num, data_type,
time_interval, udp_cnt, timestamp, crc32), control frames and their data, and datagrams from an
address that is not the sensor. Rule: the parsers raise only LivoxDecodeError; the driver never
raises, counts every datagram it does not take, hands out only finite points, and stays within
its per-frame bound.

Packets are built by hand at the facts' offsets (perception.md), not with livox's encoders."""
from __future__ import annotations

import socket
import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pimd.perception import livox
from pimd.perception.mid360 import Mid360Config, Mid360Driver

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
SIZES = {1: 14, 2: 8, 3: 10}


def packet(data_type: int, payload: bytes, dot_num: int, timestamp: int, time_interval: int = 1000,
           udp_cnt: int = 0, crc: bool = True) -> bytearray:
    buf = bytearray(36)
    struct.pack_into("<BHHHHBBB", buf, 0, 0, 36 + len(payload), time_interval, dot_num, udp_cnt, 0, data_type, 0)
    struct.pack_into("<Q", buf, 28, timestamp)
    buf += payload
    if crc:
        struct.pack_into("<I", buf, 24, zlib.crc32(bytes(buf[28:])))
    return buf


def points_packet(n: int, timestamp: int, udp_cnt: int = 0, data_type: int = 1) -> bytearray:
    rng = np.random.default_rng(n + udp_cnt)
    a, b, c = ("<i4", "<i4", "<i4") if data_type == 1 else ("<i2", "<i2", "<i2") if data_type == 2 else ("<u4", "<u2", "<u2")
    rec = np.zeros(n, np.dtype([("a", a), ("b", b), ("c", c), ("refl", "u1"), ("tag", "u1")]))
    hi = {1: (40000, 40000, 40000), 2: (4000, 4000, 4000), 3: (40000, 18001, 36000)}[data_type]
    lo = 0 if data_type == 3 else None
    for name, top in zip("abc", hi):
        rec[name] = rng.integers(0 if lo == 0 else -top, top, n)
    rec["refl"] = 10
    return packet(data_type, rec.tobytes(), n, timestamp, udp_cnt=udp_cnt)


def imu_packet(values, timestamp: int, udp_cnt: int = 0) -> bytearray:
    return packet(0, struct.pack("<6f", *values), 1, timestamp, udp_cnt=udp_cnt)


@pytest.fixture
def driver():
    d = Mid360Driver(Mid360Config(host_cmd_port=0, host_point_port=0, host_imu_port=0))
    yield d
    d.close()


# ------------------------------------------------------------------------------------- parsers

PARSERS = (livox.parse_header, livox.parse_packet, livox.parse_control, livox.parse_key_values,
           livox.parse_discovery_ack, livox.parse_config_ack, livox.parse_host_address)


@FUZZ
@given(st.binary(max_size=200))
def test_parsers_raise_only_livox_decode_errors(data):
    for parse in PARSERS:
        try:
            parse(data)
        except livox.LivoxDecodeError as e:
            assert e.reason and "\n" not in str(e)
    batch = livox.decode_batch([data])
    assert len(batch.errors) + len(batch.headers) + len(batch.imu) == 1
    assert np.isfinite(batch.xyz).all()


FIELDS = {"version": (0, "B"), "length": (1, "H"), "time_interval": (3, "H"), "dot_num": (5, "H"), "udp_cnt": (7, "H"),
          "frame_cnt": (9, "B"), "data_type": (10, "B"), "time_type": (11, "B"), "crc32": (24, "I"), "timestamp": (28, "Q")}


@FUZZ
@given(st.sampled_from([1, 2, 3]), st.integers(0, 40), st.sampled_from(sorted(FIELDS)), st.integers(0, 2**64 - 1),
       st.integers(-8, 8))
def test_one_header_field_mutated_is_refused_or_decodes_consistently(data_type, n, name, raw, cut):
    at, fmt = FIELDS[name]
    buf = points_packet(n, 10**12, data_type=data_type)
    struct.pack_into("<" + fmt, buf, at, raw % (1 << (8 * struct.calcsize(fmt))))
    data = bytes(buf[:len(buf) + cut]) if cut < 0 else bytes(buf) + bytes(cut)
    try:
        p = livox.parse_packet(data)
    except livox.LivoxDecodeError:
        return
    h = p.header
    assert h.length == len(data)  # a datagram is taken only whole
    if isinstance(p, livox.PointPacket):
        assert len(p.xyz) == h.dot_num == (len(data) - 36) // SIZES[h.data_type]
        assert np.isfinite(p.xyz).all() and len(p.t_ns) == len(p.xyz)
        assert (np.diff(p.t_ns) >= 0).all() and (p.t_ns[-1:] <= h.timestamp + h.time_interval * 100).all()


@FUZZ
@given(st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=6, max_size=6))
def test_imu_packet_values_are_finite_or_refused(values):
    try:
        p = livox.parse_packet(bytes(imu_packet(values, 10**9)))
    except livox.LivoxDecodeError as e:
        if e.reason == "nan_imu":
            assert not np.isfinite(values).all()
        else:
            assert e.reason == "implausible_imu"
            assert (np.abs(values[:3]) > livox.IMU_GYRO_MAX).any() or (np.abs(values[3:]) > livox.IMU_ACC_MAX_G).any()
        return
    assert np.isfinite(p.gyro).all() and np.isfinite(p.acc).all()
    assert (np.abs(p.gyro) <= livox.IMU_GYRO_MAX).all() and (np.abs(p.acc) <= livox.IMU_ACC_MAX_G).all()


def test_facts_units_of_every_point_type():
    """Cartesian high mm, low cm, spherical depth mm with theta/phi in 0.01 deg; IMU acc in g."""
    ts = 5 * 10**9
    high = livox.parse_packet(bytes(packet(1, struct.pack("<iiiBB", 1500, -2500, 100, 7, 1), 1, ts)))
    assert np.allclose(high.xyz, [[1.5, -2.5, 0.1]]) and high.reflectivity.tolist() == [7] and high.tag.tolist() == [1]
    low = livox.parse_packet(bytes(packet(2, struct.pack("<hhhBB", 150, -250, 10, 0, 0), 1, ts)))
    assert np.allclose(low.xyz, [[1.5, -2.5, 0.1]])
    sph = livox.parse_packet(bytes(packet(3, struct.pack("<IHHBB", 2000, 9000, 27000, 0, 0), 1, ts)))
    assert np.allclose(sph.xyz, [[0.0, -2.0, 0.0]], atol=1e-12)


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 0xFFFF), st.binary(max_size=12)), max_size=6), st.integers(-3, 3))
def test_key_value_lists_parse_whole_or_are_refused(items, count_off):
    data = bytearray(struct.pack("<HH", max(0, len(items) + count_off), 0))
    for key, value in items:
        data += struct.pack("<HH", key, len(value)) + value
    try:
        out = livox.parse_key_values(bytes(data))
    except livox.LivoxDecodeError as e:
        assert e.reason in ("truncated", "length_mismatch") and count_off != 0
        return
    assert out == [(k, bytes(v)) for k, v in items] or count_off != 0


# ------------------------------------------------------------------------------------- driver

packets = st.one_of(
    st.binary(max_size=120).map(bytearray),
    st.builds(points_packet, st.integers(0, 96), st.integers(0, 2**63), st.integers(0, 0xFFFF), st.sampled_from([1, 2, 3])),
    st.builds(lambda ts, cnt: points_packet(20, ts, cnt), st.integers(10**12, 10**12 + 3 * 10**9), st.integers(0, 0xFFFF)),
    st.builds(imu_packet, st.lists(st.floats(width=32), min_size=6, max_size=6), st.integers(0, 2**64 - 1)),
)


@FUZZ
@given(st.lists(st.lists(packets, min_size=1, max_size=6), min_size=1, max_size=4), st.sampled_from(["points", "imu"]))
def test_handle_never_raises_counts_everything_and_hands_out_finite_points(driver, batches, stream):
    for k, bufs in enumerate(batches):
        before_bad = sum(driver.stats.bad.values())
        before = driver.stats.points.packets + driver.stats.imu.packets
        frames, imu = driver.handle([bytes(b) for b in bufs], stream, 10**15 + k * 10**8)
        after = driver.stats.points.packets + driver.stats.imu.packets
        bad = sum(driver.stats.bad.values()) - before_bad
        batch = livox.decode_batch([bytes(b) for b in bufs])
        assert bad >= len(batch.errors)
        assert after - before + len(batch.errors) <= len(bufs)
        for f in frames:
            assert np.isfinite(f.points).all() and len(f.points) <= driver.assembler.max_points
            assert len(f.t_ns) == len(f.points) and f.t0_ns < f.t1_ns
        for s in imu:
            assert np.isfinite(s.gyro).all() and np.isfinite(s.acc).all()
    d = driver.stats.as_dict()
    assert all(v >= 0 for v in d.values() if isinstance(v, int))


def test_a_flood_of_huge_packets_stays_within_the_frame_bound(driver):
    big = [bytes(points_packet(4000, 10**12 + k * 1000, udp_cnt=k)) for k in range(120)]  # 480k points, one period
    frames, _ = driver.handle(big, "points", 10**15)
    frames += driver.handle([bytes(points_packet(1, 10**12 + 2 * 10**8, udp_cnt=120))], "points", 10**15)[0]
    assert frames and all(len(f.points) <= driver.assembler.max_points for f in frames)
    assert driver.stats.overflow_points > 0


def test_points_from_an_address_that_is_not_the_sensor_are_dropped_and_counted(driver):
    """Once the sensor is known (discovered, or lidar_ip), a datagram on the point or IMU port from
    any other address is not its data: another device on the robot's network (or a stray sender)
    must not put points into the height map."""
    _, point_port, imu_port = driver.ports
    driver.lidar_addr = ("127.0.0.1", livox.DISCOVERY_PORT)  # as discover() sets it
    sensor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sensor.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.2", 0))
    try:
        for k in range(3):
            stranger.sendto(bytes(points_packet(50, 10**12 + k * 10**8, udp_cnt=k)), ("127.0.0.1", point_port))
            stranger.sendto(bytes(imu_packet([0, 0, 0, 0, 0, 1], 10**12, udp_cnt=k)), ("127.0.0.1", imu_port))
        frames, imu = driver.receive()
        assert frames == [] and imu == [] and driver.stats.points.packets == 0 and driver.stats.imu.packets == 0
        assert driver.stats.bad["wrong_source"] == 6
        for k in range(3):  # the sensor itself is heard
            sensor.sendto(bytes(points_packet(50, 10**12 + k * 10**8, udp_cnt=k)), ("127.0.0.1", point_port))
        sensor.sendto(bytes(imu_packet([0, 0, 0, 0, 0, 1], 10**12)), ("127.0.0.1", imu_port))
        frames, imu = driver.receive()
        assert len(frames) == 2 and len(imu) == 1 and driver.stats.points.packets == 3
    finally:
        sensor.close()
        stranger.close()


@pytest.mark.parametrize("age_s", [5, 600, -3600])
def test_one_old_packet_in_the_stream_is_late_not_a_clock_reset(driver, age_s):
    """A single packet stamped far behind the stream (delayed, replayed, or a stamp garbled under a
    good crc) is dropped as late: it used to restart frame assembly, cutting the frame in progress
    in two (both with the same window) and sending its stale points out as a frame of their own.
    The same for one stamped far ahead (age < 0), which also dragged the clock offset with it."""
    t0, arrival, cnt, frames = 10**12, 10**15, 0, []
    for k in range(40):  # 10 ms packets of 50 points: 4 frames of 500
        frames += driver.handle([bytes(points_packet(50, t0 + k * 10**7, udp_cnt=cnt))], "points", arrival + k * 10**7)[0]
        cnt += 1
        if k == 15:
            old = bytes(points_packet(50, t0 + k * 10**7 - age_s * 10**9, udp_cnt=cnt))
            frames += driver.handle([old], "points", arrival + k * 10**7 + 10**6)[0]
            cnt += 1
    assert [len(f.points) for f in frames] == [500, 500, 500]
    assert np.all(np.diff([f.t0_ns for f in frames]) == 10**8)
    assert driver.stats.time_resyncs == 0 and driver.stats.dropped_points == 50


def test_a_stream_that_resumes_after_a_silence_goes_on_in_its_new_time(driver):
    """A jump ahead that lasts (the sensor silent for seconds, a sync source acquired) is the new time."""
    t0, arrival, frames = 10**12, 10**15, []
    for k in range(40):
        jump = 0 if k < 15 else 7 * 10**9
        frames += driver.handle([bytes(points_packet(50, t0 + k * 10**7 + jump, udp_cnt=k))], "points",
                                arrival + k * 10**7 + jump)[0]
    # the frame in progress ends at the silence; the new time's first window is entered half-way
    assert [len(f.points) for f in frames] == [500, 250, 250, 500]
    assert all(np.isfinite(f.points).all() for f in frames) and driver.stats.dropped_points == 0


def test_a_stray_packet_among_the_streams_own_in_one_batch_is_dropped(driver):
    """The receive path drains many datagrams per batch: one stamped an hour ahead among them is a
    stray, not a clock jump of the whole batch."""
    t0, arrival, frames = 10**12, 10**15, []
    for b in range(4):  # batches of 10 packets: 10 ms each, 50 points
        bufs = [bytes(points_packet(50, t0 + (10 * b + k) * 10**7, udp_cnt=10 * b + k)) for k in range(10)]
        if b == 1:
            bufs.insert(4, bytes(points_packet(50, t0 + 3600 * 10**9, udp_cnt=0)))
        frames += driver.handle(bufs, "points", arrival + (10 * b + 9) * 10**7)[0]
    assert [len(f.points) for f in frames] == [500, 500, 500]
    assert np.all(np.diff([f.t0_ns for f in frames]) == 10**8) and driver.stats.time_resyncs == 0
    assert driver.stats.dropped_points == 50


@pytest.mark.parametrize("age_s", [5, -3600])
def test_one_stray_imu_packet_does_not_shift_the_others_in_time(driver, age_s):
    """IMU samples are mapped to host time by the batch's earliest stamp: one stamped seconds off
    the stream moved every sample of its batch seconds into the future (the odometry's rotation
    propagation then integrates over that gap and ignores the samples after it)."""
    t0, arrival, out = 10**12, 10**15, []
    acc = [0.0, 0.0, 1.0]
    for b in range(5):  # batches of 10 samples, 5 ms apart
        bufs = [bytes(imu_packet([0.0, 0.0, 0.0, *acc], t0 + (10 * b + k) * 5 * 10**6, udp_cnt=10 * b + k)) for k in range(10)]
        if b == 2:
            bufs.insert(3, bytes(imu_packet([0.0, 0.0, 0.0, *acc], t0 + 20 * 5 * 10**6 - age_s * 10**9, udp_cnt=0)))
        out += driver.handle(bufs, "imu", arrival + (10 * b + 9) * 5 * 10**6 + 10**5)[1]
    t = np.array([s.t_ns for s in out])
    assert len(t) == 50 and np.all(np.diff(t) == 5 * 10**6)
    assert t[-1] <= arrival + 49 * 5 * 10**6 + 10**5  # never after its arrival
    assert driver.stats.bad["stray_stamp"] == 1


def test_an_imu_clock_that_jumps_for_good_is_followed(driver):
    t0, arrival, out = 10**12, 10**15, []
    for k in range(40):
        jump = 0 if k < 20 else -10**12 + 10**9  # a reboot: unsynced time near 0 again
        out += driver.handle([bytes(imu_packet([0.0] * 5 + [1.0], t0 + k * 5 * 10**6 + jump, udp_cnt=k))], "imu",
                             arrival + k * 5 * 10**6 + 10**5)[1]
    t = np.array([s.t_ns for s in out])
    assert len(t) > 30 and np.all(np.diff(t) > 0)
    assert abs(t[-1] - (arrival + 39 * 5 * 10**6)) < 10**6  # host time again after the jump


def test_imu_samples_drained_together_are_not_mapped_later_than_they_came(driver):
    """A batch of IMU samples read at one arrival: the newest came by then, the oldest a batch span
    earlier. Mapping by the oldest put every sample a batch span late (40 ms for 9 samples at 200 Hz),
    out of step with the points, which are mapped by their newest packet."""
    t0, arrival = 10**12, 10**15
    bufs = [bytes(imu_packet([0.0] * 5 + [1.0], t0 + k * 5 * 10**6, udp_cnt=k)) for k in range(9)]
    out = driver.handle(bufs, "imu", arrival)[1]
    assert out[-1].t_ns == arrival and out[0].t_ns == arrival - 40 * 10**6
    points = driver.handle([bytes(points_packet(10, t0 + 40 * 10**6))], "points", arrival)[0]
    assert points == [] and driver._offset["points"] == driver._offset["imu"]  # one clock for both streams


@pytest.mark.parametrize("values", [[1e6, 0, 0, 0, 0, 1], [0, 0, -3e38, 0, 0, 1], [0, 0, 0, 0, 0, 1e9], [0, 0, 0, -500, 0, 1]])
def test_an_imu_packet_with_absurd_finite_values_is_refused(driver, values):
    """The Mid-360's ICM40609 reads at most 2000 deg/s (35 rad/s) and 32 g: a finite value far beyond
    (a crc32 left 0 is not checked) would be integrated by the odometry as a spin or a kick."""
    with pytest.raises(livox.LivoxDecodeError) as e:
        livox.parse_packet(bytes(imu_packet(values, 10**9)))
    assert e.value.reason == "implausible_imu"
    assert driver.handle([bytes(imu_packet(values, 10**9))], "imu", 10**15)[1] == []
    assert driver.stats.bad["implausible_imu"] == 1
    ok = livox.parse_packet(bytes(imu_packet([30.0, -30.0, 30.0, 31.0, -31.0, 31.0], 10**9)))  # full scale passes
    assert np.allclose(ok.gyro, [30, -30, 30]) and np.allclose(ok.acc, [31, -31, 31])
