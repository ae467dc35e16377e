"""The Mid-360 host driver against the emulated sensor over real UDP sockets on 127.0.0.1:
discovery and configuration, frames by time, loss from udp_cnt, bad datagrams counted, a
sensor that stops reported stale."""
import socket
import threading
import time

import numpy as np
import pytest

from pimd.perception import livox
from pimd.perception.frames import ImuSample
from pimd.perception.mid360 import Mid360Config, Mid360Driver
from pimd.perception.simulated_mid360 import EmulatorPorts, Mid360Emulator, Scan


@pytest.fixture
def link():
    sensor = Mid360Emulator(EmulatorPorts("127.0.0.1", 0, 0, 0, 0))
    ports = sensor.bound_ports
    driver = Mid360Driver(Mid360Config(discovery_addr=("127.0.0.1", ports.discovery), host_cmd_port=0,
                                       host_point_port=0, host_imu_port=0, stale_after_s=0.2))
    stop = threading.Event()
    server = threading.Thread(target=lambda: [sensor.poll_control() or time.sleep(0.001) for _ in iter(stop.is_set, True)])
    server.start()
    try:
        assert driver.connect()
    finally:
        stop.set()
        server.join()
    yield sensor, driver
    sensor.close()
    driver.close()


def scan(t0_ns: int, n: int = 2000, span_ns: int = 10_000_000, nan_every: int = 0) -> Scan:
    rng = np.random.default_rng(t0_ns % 1000)
    xyz = rng.uniform(-5, 5, (n, 3))
    if nan_every:
        xyz[::nan_every] = np.nan
    t = t0_ns + np.arange(n, dtype=np.int64) * span_ns // n
    return Scan(xyz, t, [ImuSample(t0_ns, np.zeros(3), np.array([0.0, 0.0, -1.0]))])


def drain(driver, seconds=0.3):
    frames, imu = [], []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        f, s = driver.receive()
        frames += f
        imu += s
        time.sleep(0.005)
    return frames, imu


def test_discovery_configures_host_ports_and_streaming(link):
    sensor, driver = link
    assert driver.lidar.dev_type == livox.DEV_TYPE_MID360 and driver.lidar.sn == sensor.sn
    assert sensor.streaming and sensor.point_dst == ("127.0.0.1", driver.ports[1])
    assert sensor.imu_dst == ("127.0.0.1", driver.ports[2])


def test_frames_are_assembled_by_time(link):
    sensor, driver = link
    t0 = 10**12  # sensor clock, unrelated to the host's
    for k in range(25):  # 25 x 10 ms = 2.5 frames of 100 ms
        sensor.send(scan(t0 + k * 10_000_000))
    frames, imu = drain(driver)
    assert [len(f.points) for f in frames] == [20000, 20000]
    assert len(imu) == 25 and driver.stats.imu.packets == 25
    f = frames[0]
    assert f.t1_ns - f.t0_ns == 100_000_000 and np.all(np.diff(f.t_ns) >= 0)
    assert f.t_ns[0] >= f.t0_ns and f.t_ns[-1] < f.t1_ns
    assert abs(f.t0_ns - time.monotonic_ns()) < 5 * 10**9  # sensor time mapped onto the host clock
    assert driver.stats.points.lost == 0 and not driver.stats.bad


def test_packet_loss_counted_from_udp_cnt(link):
    sensor, driver = link
    sensor.drop_every = 10
    for k in range(11):
        sensor.send(scan(k * 10_000_000, n=960))  # 10 packets of 96 points per scan
    drain(driver)
    # 11 of 110 dropped; the last one (udp_cnt 109) shows only when a later packet comes
    assert driver.stats.points.lost == 10 and driver.stats.points.packets == 99


def test_bad_datagrams_counted_never_raised(link, caplog):
    sensor, driver = link
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dst = ("127.0.0.1", driver.ports[1])
    good = livox.build_point_packet(np.ones((4, 3)), timestamp=0, time_interval=10, udp_cnt=0)
    wrong_type = bytearray(good)
    wrong_type[10] = 7
    garbled = bytearray(good)
    garbled[-3] ^= 0x5A
    for bad in (b"", b"\x00" * 10, good[:-2], bytes(garbled), bytes(wrong_type), bytes(2000)):
        tx.sendto(bad, dst)
    tx.sendto(livox.build_imu_packet([0, 0, 0], [0, 0, 1], timestamp=0, udp_cnt=0), dst)  # IMU on the point port
    tx.close()
    frames, imu = drain(driver, 0.2)
    bad = driver.stats.bad
    assert dict(bad) == {"truncated": 2, "length_mismatch": 2, "crc": 1, "unknown_data_type": 1, "wrong_port": 1}
    assert "livox packet" in caplog.text
    sensor.send(scan(0))  # still working afterwards
    assert driver.receive() is not None


def test_nan_points_and_empty_frames_are_dropped_and_counted(link):
    sensor, driver = link
    for k in range(21):
        s = scan(k * 10_000_000, n=500, nan_every=5)
        if 10 <= k < 20:  # the second frame: every return missing
            s.xyz[:] = np.nan
        sensor.send(s)
    frames, _ = drain(driver)
    assert [len(f.points) for f in frames] == [4000, 0]
    assert driver.stats.empty_frames == 1 and driver.stats.dropped_points == 1000 + 5000


def test_points_past_the_frame_bound_are_dropped_and_counted(link):
    sensor, driver = link
    driver.assembler.max_points = 15_000
    for k in range(21):  # two frames of 20000 points, then the packet that closes the second
        sensor.send(scan(k * 10_000_000))
    frames, _ = drain(driver)
    assert [len(f.points) for f in frames] == [15_000, 15_000]
    assert driver.stats.overflow_points == 2 * 5000 and driver.stats.as_dict()["overflow_points"] == 10_000


def test_a_sensor_that_stops_is_stale(link):
    sensor, driver = link
    assert driver.stale()  # nothing yet
    sensor.send(scan(0))
    drain(driver, 0.05)
    assert not driver.stale()
    time.sleep(0.25)
    assert driver.stale()


def test_a_sensor_that_reboots_is_configured_again(caplog):
    """A rebooted Mid-360 streams only once configured: silence after a connect means configure it again."""
    sensor = Mid360Emulator(EmulatorPorts("127.0.0.1", 0, 0, 0, 0))
    driver = Mid360Driver(Mid360Config(discovery_addr=("127.0.0.1", sensor.bound_ports.discovery), host_cmd_port=0,
                                       host_point_port=0, host_imu_port=0, reconnect_after_s=0.5, retry_s=0.2))
    stop = threading.Event()
    server = threading.Thread(target=lambda: [sensor.poll_control() or time.sleep(0.001) for _ in iter(stop.is_set, True)])
    server.start()
    try:
        assert driver.keep_connected() and sensor.streaming
        sensor.send(scan(0))
        drain(driver, 0.05)
        last = driver.stats.points.last_arrival
        assert driver.keep_connected(last + 0.4) and driver.stats.reconnects == 0  # not silent long enough
        sensor.streaming, sensor.point_dst, sensor.imu_dst = False, None, None  # the reboot forgot the host
        assert driver.keep_connected(last + 0.6)
        assert driver.stats.reconnects == 1 and sensor.streaming and sensor.point_dst == ("127.0.0.1", driver.ports[1])
        assert any("Mid-360 silent for 0.6 s: discovering and configuring it again" in r.getMessage()
                   for r in caplog.records)
    finally:
        stop.set()
        server.join()
        sensor.close()
        driver.close()


def test_an_absent_sensor_is_looked_for_every_retry_period():
    driver = Mid360Driver(Mid360Config(discovery_addr=("127.0.0.1", 9), host_cmd_port=0, host_point_port=0,
                                       host_imu_port=0, control_timeout_s=0.01, control_retries=1, retry_s=1.0))
    tries = []
    connect = driver.connect
    driver.connect = lambda: tries.append(1) or connect()
    try:
        assert [driver.keep_connected(t) for t in (10.0, 10.5, 11.01, 11.5)] == [False] * 4
        assert len(tries) == 2  # at 10.0 and 11.01
    finally:
        driver.close()
