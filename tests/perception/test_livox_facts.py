"""The Mid-360 parser and driver against packets built by hand from the protocol tables
(shared/facts/perception.md; where they are silent, the Livox Mid-360 protocol), not from
our own encoder or simulated sensor: a mistake shared by both would pass everything else."""
import socket
import struct
import zlib

import numpy as np
import pytest

from pimd.perception import livox
from pimd.perception.mid360 import Mid360Config, Mid360Driver, StreamStats


def packet(data_type: int, payload: bytes, dot_num: int, timestamp: int, time_interval: int = 100,
           udp_cnt: int = 0) -> bytes:
    """Header field by field at the facts' offsets; crc32 (zlib) over timestamp + payload."""
    buf = bytearray(36)
    buf[0] = 0  # version
    buf[1:3] = (36 + len(payload)).to_bytes(2, "little")  # length: the whole datagram
    buf[3:5] = time_interval.to_bytes(2, "little")  # 0.1 us
    buf[5:7] = dot_num.to_bytes(2, "little")
    buf[7:9] = udp_cnt.to_bytes(2, "little")
    buf[9], buf[10], buf[11] = 0, data_type, 0  # frame_cnt, data_type, time_type
    buf[28:36] = timestamp.to_bytes(8, "little")  # ns
    buf += payload
    buf[24:28] = zlib.crc32(bytes(buf[28:])).to_bytes(4, "little")
    return bytes(buf)


def high(*mm: tuple[int, int, int]) -> bytes:
    return b"".join(struct.pack("<iiiBB", x, y, z, 10, 0) for x, y, z in mm)


@pytest.fixture
def driver():
    d = Mid360Driver(Mid360Config(host_cmd_port=0, host_point_port=0, host_imu_port=0))
    yield d
    d.close()


def test_hand_built_packets_of_each_type_decode_to_metres_and_point_times():
    ts = 1_700_000_000_123_456_789
    p = livox.parse_packet(packet(1, high((1234, -5678, 910), (0, 0, 40000)), 2, ts, time_interval=1000))
    assert np.allclose(p.xyz, [[1.234, -5.678, 0.910], [0, 0, 40.0]])
    assert p.t_ns.tolist() == [ts, ts + 1 * 1000 * 100 // 2]  # timestamp + i * interval * 100 / dot_num
    p = livox.parse_packet(packet(2, struct.pack("<hhhBB", 123, -456, 789, 0, 0), 1, ts))
    assert np.allclose(p.xyz, [[1.23, -4.56, 7.89]])  # cm
    # spherical: depth mm, theta zenith and phi azimuth in 0.01 deg
    p = livox.parse_packet(packet(3, struct.pack("<IHHBB", 10_000, 9000, 9000, 0, 0)
                                  + struct.pack("<IHHBB", 2000, 4500, 18000, 0, 0), 2, ts))
    assert np.allclose(p.xyz, [[0, 10, 0], [-2 ** 0.5, 0, 2 ** 0.5]], atol=1e-9)
    imu = livox.parse_packet(packet(0, struct.pack("<6f", 0.1, -0.2, 0.3, 0.0, 0.0, 1.0), 1, ts))
    assert np.allclose(imu.gyro, [0.1, -0.2, 0.3]) and np.allclose(imu.acc, [0, 0, 1.0])  # rad/s, g


@pytest.mark.parametrize("ts", [2 ** 63, 2 ** 64 - 1])
def test_a_timestamp_past_int64_is_refused_and_counted_not_raised(driver, ts):
    # u64 on the wire: a corrupt (or crc-less) stamp used to raise OverflowError out of the driver
    bad = packet(1, high((1000, 0, 0)), 1, ts)
    batch = livox.decode_batch([bad, packet(1, high((2000, 0, 0)), 1, 5_000_000, udp_cnt=1)])
    assert [e.reason for e in batch.errors] == ["bad_timestamp"] and len(batch.xyz) == 1
    driver.handle([bad], "points", 10 ** 9)
    driver.handle([packet(0, struct.pack("<6f", 0, 0, 0, 0, 0, 1), 1, ts)], "imu", 10 ** 9)
    assert driver.stats.bad["bad_timestamp"] == 2


def test_discovery_can_be_broadcast_and_a_refused_send_is_counted_not_raised():
    # facts: discovery is broadcast to port 56000; without SO_BROADCAST Linux refuses the sendto
    d = Mid360Driver(Mid360Config(host_cmd_port=0, host_point_port=0, host_imu_port=0,
                                  discovery_addr=("127.0.0.1", 0), control_timeout_s=0.05))
    try:
        assert d.cmd.getsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST) != 0
        assert d.connect() is False  # port 0: sendto fails with EINVAL, like a missing route would
        assert d.stats.bad["socket"] == 1
    finally:
        d.close()


def test_udp_cnt_cleared_at_each_frame_start_still_counts_loss():
    # the protocol clears udp_cnt to 0 at the start of each point cloud frame
    s = StreamStats()
    frame = list(range(208))  # 200k points/s, 96 a packet, 10 Hz
    second = [c for c in frame if c != 50]  # one packet lost in the second frame
    gaps = [s.count(c, 0.0) for c in frame + second + frame]
    assert s.lost == 1 and sum(gaps) == 1 and s.reordered == 0 and s.restarts == 2
    s.count(205, 0.0)  # one late packet is still a reorder
    assert s.reordered == 1 and s.lost == 1


def test_frames_go_on_after_the_sensor_clock_goes_back(driver):
    # unsynced time is the time since the sensor was turned on: a reboot starts it near 0 again
    period = 100_000_000

    def burst(t0: int, n: int, cnt0: int) -> list[bytes]:
        return [packet(1, high((3000 + k, 0, 0)), 1, t0 + k * 10_000_000, udp_cnt=cnt0 + k) for k in range(n)]

    before = sum(len(driver.handle([b], "points", 10 ** 12 + k * 10_000_000)[0])
                 for k, b in enumerate(burst(600 * 10 ** 9, 25, 0)))
    after = []
    for k, b in enumerate(burst(2 * 10 ** 9, 40, 0)):
        after += driver.handle([b], "points", 10 ** 12 + 5 * 10 ** 9 + k * 10_000_000)[0]
    assert before == 2 and driver.stats.time_resyncs == 1
    # the old partial frame (5 points), then the new time's frames of 10 points each
    assert [len(f.points) for f in after] == [5, 10, 10, 10]
    assert [f.seq for f in after] == [2, 3, 4, 5]
    assert all(f.t1_ns - f.t0_ns == period for f in after)
