"""A Mid-360 on the emulated robot: rays cast with mujoco.mj_multiRay against the terrain
geoms only, from the sensor pose (mount body + config extrinsic), in a non-repetitive pattern
over 360 deg x (-7..+52 deg) of the sensor frame, with range noise and the built-in IMU.

`SimulatedMid360.advance(t_ns)` scans from the last call to t_ns from the current MuJoCo
state (call it once per control tick) and returns the points and IMU samples of that span:
handed over in-process (lockstep), or sent as real SDK2 packets by `Mid360Emulator`, the
sensor side of the protocol on 127.0.0.1 (discovery, configuration, streaming)."""
from __future__ import annotations

import logging
import math
import socket
from dataclasses import dataclass

import mujoco
import numpy as np

from pimd.drivers.mujoco_world import TERRAIN_GROUP
from pimd.errors import ConfigError
from pimd.perception import livox
from pimd.perception.frames import ImuSample
from pimd.perception.geometry import rot_rpy, so3_exp
from pimd.robot_config import SensorMount

log = logging.getLogger("pimd.perception.sim")
GRAVITY = 9.81
# Additive recurrence with the plastic number (R2 sequence): never repeats, covers evenly.
_R2 = (0.7548776662466927, 0.5698402909980532)


@dataclass(frozen=True)
class SimulatedMid360Config:
    points_per_s: float = 200_000.0
    elevation_min_deg: float = -7.0
    elevation_max_deg: float = 52.0
    min_range_m: float = 0.1  # blind zone
    max_range_m: float = 40.0
    range_noise_m: float = 0.02  # std of the range error
    imu_rate_hz: float = 200.0
    max_span_s: float = 0.1  # a longer gap between advance() calls is skipped, not scanned
    sub_scans: int = 8  # poses interpolated per advance() (a real sensor scans continuously)
    gyro_noise: float = 0.002  # rad/s, std
    acc_noise: float = 0.002  # g, std
    # the ICM40609's full scale: a contact spike saturates there, as on the sensor (finite
    # differences of a physics pose give hundreds of g on an impact)
    gyro_range: float = math.radians(2000.0)  # rad/s
    acc_range_g: float = 32.0
    seed: int = 0


@dataclass
class Scan:
    xyz: np.ndarray  # (n, 3) sensor frame, metres; NaN where nothing was hit
    t_ns: np.ndarray  # (n,) int64
    imu: list[ImuSample]


class SimulatedMid360:
    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, mount: SensorMount,
                 cfg: SimulatedMid360Config | None = None, t0_ns: int = 0):
        self.model, self.data = model, data
        self.cfg = cfg = cfg or SimulatedMid360Config()
        self.body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, mount.body)
        if self.body < 0:
            raise ConfigError(f"lidar mount: model has no body '{mount.body}'")
        self.r_mount = rot_rpy(*mount.rpy)
        self.p_mount = np.asarray(mount.pos, dtype=float)
        self.rng = np.random.default_rng(cfg.seed)
        self.group = np.zeros(6, dtype=np.uint8)
        self.group[TERRAIN_GROUP] = 1
        self._index = 0  # pattern position: continues across scans
        self._t_ns = t0_ns
        self._carry = 0.0  # fractional points owed to the next scan
        self._imu_next = t0_ns
        self._prev: tuple[int, np.ndarray, np.ndarray] | None = None  # t, R, p
        self._vel = np.zeros(3)
        self._omega = np.zeros(3)
        self._acc = np.zeros(3)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Sensor rotation (world <- sensor) and position in the world, from the MuJoCo state."""
        r_body = self.data.xmat[self.body].reshape(3, 3)
        return r_body @ self.r_mount, self.data.xpos[self.body] + r_body @ self.p_mount

    def directions(self, n: int) -> np.ndarray:
        """The next n ray directions of the pattern, sensor frame."""
        i = self._index + np.arange(n, dtype=np.float64)
        self._index += n
        c = self.cfg
        az = 2 * np.pi * np.mod(i * _R2[0], 1.0)
        el = np.radians(c.elevation_min_deg + (c.elevation_max_deg - c.elevation_min_deg) * np.mod(i * _R2[1], 1.0))
        ce = np.cos(el)
        return np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)], axis=1)

    def advance(self, t_ns: int) -> Scan:
        """Points and IMU samples of (last call, t_ns]. The sensor moves while it scans: the
        span is cut into `sub_scans` pieces, each cast from the pose interpolated between the
        previous call's and the current one (constant velocity in between)."""
        self._t_ns = max(self._t_ns, t_ns - int(self.cfg.max_span_s * 1e9))
        self._imu_next = max(self._imu_next, self._t_ns)
        dt_ns = t_ns - self._t_ns
        r, p = self.pose()
        prev = self._prev
        self._motion(t_ns, r, p)
        owed = self.cfg.points_per_s * max(dt_ns, 0) * 1e-9 + self._carry
        n = int(owed)
        self._carry = owed - n
        t_pts = self._t_ns + (np.arange(n, dtype=np.int64) * max(dt_ns, 0)) // max(n, 1)
        k = self.cfg.sub_scans if prev is not None and prev[0] == self._t_ns and dt_ns > 0 else 1
        parts = []
        for i, idx in enumerate(np.array_split(np.arange(n), k)):
            a = (i + 1) / k  # pose at the end of this piece
            if k == 1:
                ri, pi = r, p
            else:
                ri = prev[1] @ so3_exp(self._omega * a * dt_ns * 1e-9)
                pi = prev[2] + a * (p - prev[2])
            parts.append(self._cast(ri, pi, len(idx)))
        xyz = np.concatenate(parts) if parts else np.zeros((0, 3))
        imu = self._imu(t_ns, r)
        self._t_ns = t_ns
        return Scan(xyz, t_pts, imu)

    def _cast(self, r: np.ndarray, p: np.ndarray, n: int) -> np.ndarray:
        c = self.cfg
        d_s = self.directions(n)
        if n == 0:
            return d_s
        d_w = np.ascontiguousarray(d_s @ r.T)
        geom = np.zeros(n, dtype=np.int32)
        dist = np.zeros(n, dtype=np.float64)
        mujoco.mj_multiRay(self.model, self.data, np.ascontiguousarray(p, dtype=np.float64), d_w.ravel(), self.group,
                           1, -1, geom, dist, None, n, c.max_range_m)
        rng = dist + self.rng.normal(0.0, c.range_noise_m, n)
        hit = (geom >= 0) & (dist >= c.min_range_m) & (dist <= c.max_range_m)
        return np.where(hit[:, None], d_s * rng[:, None], np.nan)

    def _motion(self, t_ns: int, r: np.ndarray, p: np.ndarray) -> None:
        """Angular rate and acceleration by finite differences of the pose (works for physics
        and for kinematically moved robots alike)."""
        if self._prev is not None and t_ns > self._prev[0]:
            dt = (t_ns - self._prev[0]) * 1e-9
            dr = self._prev[1].T @ r
            angle = math.acos(max(-1.0, min(1.0, (np.trace(dr) - 1) / 2)))
            axis = np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]])
            s = np.linalg.norm(axis)
            self._omega = axis / s * angle / dt if s > 1e-12 else np.zeros(3)  # sensor frame
            vel = (p - self._prev[2]) / dt
            self._acc = (vel - self._vel) / dt
            self._vel = vel
        self._prev = (t_ns, r.copy(), p.copy())

    def _imu(self, t_ns: int, r: np.ndarray) -> list[ImuSample]:
        c = self.cfg
        step = int(1e9 / c.imu_rate_hz)
        out = []
        f_s = r.T @ (self._acc + (0.0, 0.0, GRAVITY)) / GRAVITY
        while self._imu_next <= t_ns:
            gyro = np.clip(self._omega + self.rng.normal(0, c.gyro_noise, 3), -c.gyro_range, c.gyro_range)
            acc = np.clip(f_s + self.rng.normal(0, c.acc_noise, 3), -c.acc_range_g, c.acc_range_g)
            out.append(ImuSample(self._imu_next, gyro, acc))
            self._imu_next += step
        return out


@dataclass(frozen=True)
class EmulatorPorts:
    """The sensor side of the protocol. Defaults are the Mid-360's; tests pass free ports."""

    ip: str = "127.0.0.1"
    discovery: int = livox.DISCOVERY_PORT
    cmd: int = livox.CMD_PORT
    point: int = livox.POINT_PORT
    imu: int = livox.IMU_PORT


class Mid360Emulator:
    """Serves discovery and configuration on UDP and, once put in normal work mode, sends
    each Scan as SDK2 point packets (and IMU packets) to the configured host ports."""

    def __init__(self, ports: EmulatorPorts = EmulatorPorts(), sn: str = "47MDL9E0000042",
                 points_per_packet: int = 96, data_type: int = livox.TYPE_CART_HIGH, frame_period_ns: int = 100_000_000):
        self.ports = ports
        self.sn = sn
        self.points_per_packet = points_per_packet
        self.data_type = data_type
        self.frame_period_ns = frame_period_ns
        self.disc = self._bind(ports.discovery)
        self.cmd = self._bind(ports.cmd)
        self.point_tx = self._bind(ports.point)
        self.imu_tx = self._bind(ports.imu)
        self.point_dst: tuple[str, int] | None = None
        self.imu_dst: tuple[str, int] | None = None
        self.imu_enabled = True
        self.streaming = False
        self.udp_cnt = 0
        self.imu_cnt = 0
        self.sent_packets = 0
        self.drop_every = 0  # fault injection: drop every k-th point packet (0: none)

    def _bind(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((self.ports.ip, port))
        s.setblocking(False)
        return s

    @property
    def bound_ports(self) -> EmulatorPorts:
        return EmulatorPorts(self.ports.ip, self.disc.getsockname()[1], self.cmd.getsockname()[1],
                             self.point_tx.getsockname()[1], self.imu_tx.getsockname()[1])

    def poll_control(self) -> None:
        """Answer pending discovery and configuration requests (non-blocking)."""
        for sock in (self.disc, self.cmd):
            while True:
                try:
                    buf, addr = sock.recvfrom(2048)
                except BlockingIOError:
                    break
                try:
                    self._handle(sock, buf, addr)
                except livox.LivoxDecodeError as e:
                    log.warning("emulated Mid-360: ignoring request from %s: %s", addr, e)

    def _handle(self, sock: socket.socket, buf: bytes, addr: tuple[str, int]) -> None:
        req = livox.parse_control(buf)
        if req.cmd_type != livox.CMD_TYPE_CMD:
            return
        if req.cmd_id == livox.CMD_DISCOVERY:
            data = livox.discovery_ack_data(self.sn, self.ports.ip, self.cmd.getsockname()[1])
        elif req.cmd_id == livox.CMD_CONFIG:
            data = self._configure(req.data)
        else:
            data = livox.config_ack_data(1, 0)
        ack = livox.ControlFrame(req.cmd_id, livox.CMD_TYPE_ACK, req.seq, data, livox.SENDER_LIDAR)
        sock.sendto(ack.encode(), addr)

    def _configure(self, data: bytes) -> bytes:
        for key, value in livox.parse_key_values(data):
            if key == livox.KEY_HOST_POINT:
                ip, port, _ = livox.parse_host_address(value)
                self.point_dst = (ip, port)
            elif key == livox.KEY_HOST_IMU:
                ip, port, _ = livox.parse_host_address(value)
                self.imu_dst = (ip, port)
            elif key == livox.KEY_PCL_DATA_TYPE:
                if len(value) != 1 or value[0] not in livox.POINT_DTYPES:
                    return livox.config_ack_data(1, key)
                self.data_type = value[0]
            elif key == livox.KEY_WORK_MODE:
                self.streaming = len(value) == 1 and value[0] == livox.WORK_MODE_NORMAL
            elif key == livox.KEY_IMU_ENABLE:
                self.imu_enabled = len(value) == 1 and value[0] == 1
            elif key not in (livox.KEY_HOST_PUSH, livox.KEY_PATTERN_MODE):
                return livox.config_ack_data(1, key)
        return livox.config_ack_data(0, 0)

    def send(self, scan: Scan) -> None:
        self.poll_control()
        if not self.streaming or self.point_dst is None:
            return
        pkts = livox.build_point_packets(scan.xyz, scan.t_ns, points_per_packet=self.points_per_packet,
                                         udp_cnt=self.udp_cnt, frame_period_ns=self.frame_period_ns,
                                         data_type=self.data_type)
        for pkt in pkts:
            self.udp_cnt = (self.udp_cnt + 1) & 0xFFFF
            if self.drop_every and self.udp_cnt % self.drop_every == 0:
                continue
            self._send(self.point_tx, pkt, self.point_dst)
        if self.imu_enabled and self.imu_dst is not None:
            for s in scan.imu:
                self._send(self.imu_tx, livox.build_imu_packet(s.gyro, s.acc, timestamp=s.t_ns, udp_cnt=self.imu_cnt),
                           self.imu_dst)
                self.imu_cnt = (self.imu_cnt + 1) & 0xFFFF

    def _send(self, sock: socket.socket, pkt: bytes, dst: tuple[str, int]) -> None:
        try:
            sock.sendto(pkt, dst)
            self.sent_packets += 1
        except (BlockingIOError, ConnectionRefusedError):
            pass  # like the real sensor: nobody listening, nothing buffered

    def close(self) -> None:
        for s in (self.disc, self.cmd, self.point_tx, self.imu_tx):
            s.close()
