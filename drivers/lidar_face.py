"""The wire emulator's LiDAR: the simulated Mid-360 on the emulated robot, sending real SDK2
packets on 127.0.0.1 (discovery, configuration, points, IMU), so `pimd --endpoints FILE`
runs its Mid-360 driver, KISS-ICP and elevation map against it as against the robot."""
from __future__ import annotations

import socket
import time

from pimd.drivers.emulator import Emulator
from pimd.perception.simulated_mid360 import EmulatorPorts, Mid360Emulator, SimulatedMid360, SimulatedMid360Config
from pimd.robot_config import RobotConfig

SEND_PERIOD_S = 0.005  # points go out in 5 ms chunks (the real sensor: a packet every ~0.5 ms)


def free_udp_port(ip: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((ip, 0))
        return s.getsockname()[1]


class LidarFace:
    def __init__(self, robot: RobotConfig, emulator: Emulator, cfg: SimulatedMid360Config | None = None):
        # unsynced time (time_type 0): the sensor's own clock, from its power-on, not the host's
        self._boot_ns = time.monotonic_ns()
        self.sim = SimulatedMid360(emulator.model, emulator.data, robot.lidar, cfg, t0_ns=0)
        self.tx: Mid360Emulator | None = None
        self._next = 0.0

    def open(self) -> dict:
        """Bind the sensor's ports (free ones); returns the endpoints file's 'lidar' object:
        where the daemon's Mid-360 driver finds the sensor and which host ports it listens on."""
        self.tx = Mid360Emulator(EmulatorPorts("127.0.0.1", 0, 0, 0, 0))
        ip = "127.0.0.1"
        return {"host_ip": ip, "discovery_addr": [ip, self.tx.bound_ports.discovery],
                "host_cmd_port": free_udp_port(), "host_point_port": free_udp_port(), "host_imu_port": free_udp_port(),
                "host_push_port": free_udp_port()}

    def tick(self) -> None:
        """After a physics step: answer configuration requests; every SEND_PERIOD_S while
        streaming, scan the span since the last chunk (at most the sensor's max_span_s) and send it."""
        now = time.monotonic()
        if now < self._next or not self.tx.streaming:  # nobody configured it yet: no rays cast
            self.tx.poll_control()
            return
        self._next = now + SEND_PERIOD_S
        self.tx.send(self.sim.advance(time.monotonic_ns() - self._boot_ns))

    def stats(self) -> dict:
        return {"lidar_packets_sent": self.tx.sent_packets, "lidar_streaming": self.tx.streaming}

    def close(self) -> None:
        if self.tx is not None:
            self.tx.close()
