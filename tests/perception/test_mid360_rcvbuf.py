"""The Mid-360 point socket's receive buffer: the granted size read back, one line saying what to
set when it cannot hold a frame burst, and a small buffer losing nothing while the receiver keeps
up with packets sent at the sensor's real pace (real UDP on 127.0.0.1)."""
from __future__ import annotations

import logging
import multiprocessing
import time
from multiprocessing.connection import wait

import numpy as np

from pimd.perception import livox
from pimd.perception.mid360 import Mid360Config, Mid360Driver, frame_burst_bytes, rcvbuf_advice

# asked: a stock Linux's net.core.rmem_max, so granted twice that (416 KiB) anywhere: about 184 point packets,
# 88 ms of the stream, below a frame burst's 562 KiB
SMALL = 212992


def send_paced(packets: list[bytes], dst, spacing_s: float) -> None:
    """Each packet at its own time in the frame (every 0.48 ms), in the few due each 2 ms."""
    import socket

    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    start = time.monotonic()
    for i, p in enumerate(packets):
        if (pause := start + i * spacing_s - time.monotonic()) > 0.002:
            time.sleep(pause)
        tx.sendto(p, dst)
    tx.close()


def test_a_frame_burst_is_the_sensors_points_of_one_frame():
    # 20000 points of 14 bytes in 209 packets of 96 with their 36-byte headers, twice for the kernel's bookkeeping
    assert frame_burst_bytes(Mid360Config()) == 2 * (20000 * 14 + 209 * 36)
    assert frame_burst_bytes(Mid360Config(data_type=livox.TYPE_CART_LOW)) == 2 * (20000 * 8 + 209 * 36)


def test_the_advice_names_what_to_set():
    need = 575048
    assert rcvbuf_advice(need, 4 << 20, need, 0.1) is None
    capped = rcvbuf_advice(425984, 4 << 20, need, 0.1)  # asked 4 MiB, a stock rmem_max of 208 KiB granted 416 KiB
    assert capped.startswith("Mid-360 point socket: the kernel granted a 425984-byte receive buffer (SO_RCVBUF, "
                             "4194304 asked), below the 575048 one 0.1 s frame burst needs")
    assert "set net.core.rmem_max=4194304" in capped and "\n" not in capped
    small = rcvbuf_advice(65536, 32768, need, 0.1)  # the config itself asks too little
    assert "raise rcvbuf_bytes to 287524 and net.core.rmem_max to at least that" in small


def test_small_buffer_at_the_sensors_pace_loses_no_frame(caplog):
    caplog.set_level(logging.WARNING, logger="pimd.perception.mid360")
    driver = Mid360Driver(Mid360Config(host_cmd_port=0, host_point_port=0, host_imu_port=0, rcvbuf_bytes=SMALL))
    granted = driver.stats.rcvbuf_granted
    lines = [r.getMessage() for r in caplog.records]
    assert granted < driver.stats.rcvbuf_needed and len(lines) == 1 and "net.core.rmem_max" in lines[0]
    assert f"granted a {granted}-byte receive buffer" in lines[0]
    driver.lidar_addr = ("127.0.0.1", 0)  # data from 127.0.0.1 only (the sensor's address, as discovery sets it)
    frames_n, period_ns, per_frame = 12, 100_000_000, 20_000  # 200,000 points/s in 10 Hz frames
    rng = np.random.default_rng(0)
    packets, t0 = [], 1_000_000_000
    for k in range(frames_n):
        t = t0 + k * period_ns + np.arange(per_frame, dtype=np.int64) * period_ns // per_frame
        packets += livox.build_point_packets(rng.uniform(-5, 5, (per_frame, 3)), t, points_per_packet=96,
                                             udp_cnt=len(packets), frame_period_ns=period_ns)
    assert len(packets) == frames_n * 209 and max(len(p) for p in packets) <= 1380

    # the sensor: a process of its own, as the real one is a device of its own
    sender = multiprocessing.get_context("fork").Process(target=send_paced, args=(packets, driver.point.getsockname(),
                                                                                 period_ns / 209 * 1e-9))
    frames = []
    sender.start()
    try:  # the perception process's receive loop: wake on data (or every 20 ms), drain, decode
        while sender.is_alive():
            wait([driver.point], timeout=0.02)
            frames += driver.receive()[0]
        frames += driver.receive()[0]
    finally:
        sender.join(timeout=30)
        driver.close()
    assert sender.exitcode == 0
    st_ = driver.stats
    assert st_.points.packets == len(packets) and st_.points.lost == 0
    full = [f for f in frames if len(f.points) == per_frame]
    assert len(full) >= frames_n - 1  # the last one is still open: no packet of a later frame has closed it
