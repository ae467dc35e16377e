"""The wire emulator's Mid-360 against perception.md, read from hand-decoded datagrams."""
from __future__ import annotations

import socket
import struct
import time
import zlib

from pimd.drivers.emulator import Emulator
from pimd.drivers.lidar_face import LidarFace
from pimd.perception.scripted_motion import hall
from pimd.robot_config import load_robot_config
from pimd.terrain import make_terrain

DATA_HEADER = struct.Struct("<BHHHHBBB12sIQ")  # version, length, time_interval, dot_num, udp_cnt, frame_cnt,
# data_type, time_type, reserved, crc32, timestamp (ns)


def _crc16_ccitt_false(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def _config_frame(point_port: int, imu_port: int) -> bytes:
    def host(port: int, lidar_port: int) -> bytes:
        return bytes((127, 0, 0, 1)) + struct.pack("<HH", port, lidar_port)

    items = [(0x0006, host(point_port, 56300)), (0x0007, host(imu_port, 56400)), (0x001A, b"\x01")]
    data = struct.pack("<HH", len(items), 0) + b"".join(struct.pack("<HH", k, len(v)) + v for k, v in items)
    head = bytearray(struct.pack("<BBHIHBB6sHI", 0xAA, 0, 24 + len(data), 1, 0x0100, 0, 0, bytes(6), 0,
                                 zlib.crc32(data)))
    struct.pack_into("<H", head, 18, _crc16_ccitt_false(bytes(head[:18])))
    return bytes(head) + data


def _receiver() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def test_an_unsynced_sensor_stamps_packets_with_its_own_clock_not_the_hosts():
    """time_type 0 (unsynced): the sensor's clock counts from its own power-on, so a host must
    map stamps to its clock (mid360.py: minimum arrival - stamp). The emulated sensor stamped
    with the host's monotonic clock itself: a driver taking stamps as host time passed."""
    robot = load_robot_config("h1")
    before = time.monotonic_ns()
    emu = Emulator(robot, hall(make_terrain("flat")))
    face = LidarFace(robot, emu)
    face.open()
    points, imu = _receiver(), _receiver()
    got: dict[str, bytes] = {}
    try:
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cmd.sendto(_config_frame(points.getsockname()[1], imu.getsockname()[1]), ("127.0.0.1", face.tx.bound_ports.cmd))
        cmd.close()
        end = time.monotonic() + 10.0
        while len(got) < 2 and time.monotonic() < end:
            emu.step(2)
            face.tick()
            time.sleep(0.002)
            for name, s in (("points", points), ("imu", imu)):
                try:
                    got.setdefault(name, s.recv(65535))
                except BlockingIOError:
                    pass
        elapsed = time.monotonic_ns() - before
    finally:
        face.close()
        points.close()
        imu.close()
    assert set(got) == {"points", "imu"}, got.keys()
    for name, pkt in got.items():
        version, length, _, _, _, _, data_type, time_type, _, _, stamp = DATA_HEADER.unpack_from(pkt)
        assert length == len(pkt) and (data_type == 0) == (name == "imu")
        assert time_type == 0
        assert 0 <= stamp <= elapsed, (name, stamp, elapsed)
