"""Host side of a Livox Mid-360 over UDP: discovery, configuration (host IP and ports, data
type, IMU, work mode) and streaming. Point packets are assembled into frames by time; packet
loss is counted from udp_cnt gaps; bad datagrams are counted (by reason) and logged, never
raised out of the receive path; a sensor that stops sending is reported stale.

Sensor timestamps are mapped to this host's monotonic clock with an offset tracked as the
minimum of (arrival - stamp), which holds for unsynced, PTP and GPS time alike.

The point socket's receive buffer must hold a frame's packets (a receiver a frame behind, a
busy core): the size the kernel granted is read back, and one line says what to set when it is
smaller (Linux caps SO_RCVBUF at net.core.rmem_max)."""
from __future__ import annotations

import ipaddress
import logging
import math
import socket
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from pimd.errors import ConfigError
from pimd.perception import livox
from pimd.perception.frames import FrameAssembler, ImuSample, LidarFrame
from pimd.typed_config import check_fields

log = logging.getLogger("pimd.perception.mid360")
RESYNC_NS = 1_000_000_000  # an offset this much above the tracked one means the sensor clock jumped
# point packets in a row stamped over RESYNC_NS off the stream: the sensor clock jumped (a reboot, a
# sync source lost or found, a silence); fewer are delayed, replayed or garbled ones, dropped
CLOCK_JUMP_PACKETS = 4
POINT_RATE = 200_000  # points/s (facts: "about 200,000")
POINTS_PER_PACKET = 96  # the facts leave it open; the SDK's Cartesian packets (and the emulator's) carry 96
# the kernel charges a datagram more than its bytes (1380-byte point packets: about 2300 here); Linux's
# SO_RCVBUF doubling is its allowance for that bookkeeping, and so is this factor
KERNEL_BYTES_PER_BYTE = 2


def frame_burst_bytes(cfg: "Mid360Config") -> int:
    """Receive buffer (as the kernel counts it) one frame's point packets take."""
    points = math.ceil(POINT_RATE * cfg.frame_period_s)
    packets = math.ceil(points / POINTS_PER_PACKET)
    return KERNEL_BYTES_PER_BYTE * (points * livox.POINT_DTYPES[cfg.data_type].itemsize + packets * livox.HEADER_SIZE)


def rcvbuf_advice(granted: int, asked: int, need: int, period_s: float) -> str | None:
    """The one line to log when the granted buffer cannot hold a frame burst, else None. Linux grants
    twice the request, up to twice net.core.rmem_max."""
    if granted >= need:
        return None
    value = max(asked, math.ceil(need / 2))
    fix = (f"raise rcvbuf_bytes to {value} and net.core.rmem_max to at least that" if asked < value
           else f"set net.core.rmem_max={value} (sysctl -w, and in /etc/sysctl.d/ to keep it)")
    return (f"Mid-360 point socket: the kernel granted a {granted}-byte receive buffer (SO_RCVBUF, {asked} asked), "
            f"below the {need} one {period_s:g} s frame burst needs: packets are lost whenever the receiver falls that "
            f"far behind; {fix}")


@dataclass(frozen=True)
class Mid360Config:
    host_ip: str = "127.0.0.1"
    lidar_ip: str | None = None  # None: take it from the discovery ack
    discovery_addr: tuple[str, int] = ("127.0.0.1", livox.DISCOVERY_PORT)  # a real network: its broadcast address
    host_cmd_port: int = livox.HOST_CMD_PORT
    host_point_port: int = livox.HOST_POINT_PORT
    host_imu_port: int = livox.HOST_IMU_PORT
    host_push_port: int = livox.HOST_PUSH_PORT
    data_type: int = livox.TYPE_CART_HIGH
    imu: bool = True
    frame_period_s: float = 0.1
    stale_after_s: float = 0.3
    # silent this long after a connect or its last packet: configure it again (a rebooted sensor streams only
    # once it is configured)
    reconnect_after_s: float = 2.0
    retry_s: float = 1.0  # between discovery attempts
    control_timeout_s: float = 0.5
    control_retries: int = 3
    rcvbuf_bytes: int = 4 << 20

    def validate(self, where: str, path: str) -> None:
        def fail(name: str, msg: str) -> ConfigError:
            return ConfigError(f"{where}: field '{f'{path}.' if path else ''}{name}': {msg}")

        ips = {"host_ip": self.host_ip, "lidar_ip": self.lidar_ip, "discovery_addr": self.discovery_addr[0]}
        for name, ip in ips.items():
            if ip is not None:
                try:
                    ipaddress.ip_address(ip)
                except ValueError:
                    raise fail(name, f"{ip!r} is not an IP address") from None
        ports = {"discovery_addr": self.discovery_addr[1]} | {
            n: getattr(self, n) for n in ("host_cmd_port", "host_point_port", "host_imu_port", "host_push_port")}
        for name, port in ports.items():
            if not 1 <= port <= 65535:
                raise fail(name, f"port {port} is not in 1..65535")
        if self.data_type not in (livox.TYPE_CART_HIGH, livox.TYPE_CART_LOW, livox.TYPE_SPHERICAL):
            raise fail("data_type", f"{self.data_type} is not a point data type (1, 2 or 3)")
        check_fields(self, where, path, positive=("frame_period_s", "stale_after_s", "reconnect_after_s", "retry_s",
                                                        "control_timeout_s"),
                     count=("control_retries", "rcvbuf_bytes"))


@dataclass
class StreamStats:
    """Loss from udp_cnt. The protocol clears udp_cnt to 0 at each frame's start (and a rebooted
    sensor starts again at 0), so a step back is a late packet only within REORDER_WINDOW; a
    longer one, or to 0, starts counting afresh (`restarts`) instead of calling every later
    packet of the frame reordered and its losses unseen."""

    REORDER_WINDOW = 32
    packets: int = 0
    lost: int = 0
    reordered: int = 0
    restarts: int = 0
    last_cnt: int | None = None
    last_arrival: float | None = None

    def count(self, udp_cnt: int, arrival: float) -> int:
        """Packets missing before this one (udp_cnt is 16 bits and wraps)."""
        self.packets += 1
        self.last_arrival = arrival
        gap = 0
        if self.last_cnt is not None:
            d = (udp_cnt - self.last_cnt - 1) & 0xFFFF
            if d < 0x8000:
                gap = d
                self.lost += d
            elif udp_cnt != 0 and (self.last_cnt - udp_cnt) & 0xFFFF <= self.REORDER_WINDOW:
                self.reordered += 1
                return 0
            else:
                self.restarts += 1
        self.last_cnt = udp_cnt
        return gap


@dataclass
class DriverStats:
    points: StreamStats = field(default_factory=StreamStats)
    imu: StreamStats = field(default_factory=StreamStats)
    bad: Counter = field(default_factory=Counter)  # reason -> datagrams
    frames: int = 0
    empty_frames: int = 0
    dropped_points: int = 0
    overflow_points: int = 0  # past the assembler's per-frame bound
    time_resyncs: int = 0
    reconnects: int = 0  # connects again after the sensor fell silent
    rcvbuf_granted: int = 0  # the point socket's receive buffer, as the kernel granted it
    rcvbuf_needed: int = 0  # what one frame burst takes (frame_burst_bytes)

    def as_dict(self) -> dict:
        return {"point_packets": self.points.packets, "point_lost": self.points.lost,
                "point_reordered": self.points.reordered, "point_restarts": self.points.restarts,
                "imu_packets": self.imu.packets, "imu_lost": self.imu.lost,
                "bad_packets": dict(self.bad), "frames": self.frames, "empty_frames": self.empty_frames,
                "dropped_points": self.dropped_points, "overflow_points": self.overflow_points,
                "time_resyncs": self.time_resyncs, "reconnects": self.reconnects,
                "rcvbuf_granted": self.rcvbuf_granted, "rcvbuf_needed": self.rcvbuf_needed}


class Mid360Driver:
    def __init__(self, cfg: Mid360Config = Mid360Config()):
        self.cfg = cfg
        self.cmd = self._socket(cfg.host_cmd_port)
        # discovery goes to the broadcast address: Linux refuses that sendto (EACCES) without it
        self.cmd.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.point = self._socket(cfg.host_point_port)
        self.imu = self._socket(cfg.host_imu_port)
        self.assembler = FrameAssembler(int(cfg.frame_period_s * 1e9))
        self.stats = DriverStats(rcvbuf_granted=self.point.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF),
                                 rcvbuf_needed=frame_burst_bytes(cfg))
        advice = rcvbuf_advice(self.stats.rcvbuf_granted, cfg.rcvbuf_bytes, self.stats.rcvbuf_needed, cfg.frame_period_s)
        if advice is not None:
            log.warning("%s", advice)
        self.lidar: livox.DiscoveryAck | None = None
        self.lidar_addr: tuple[str, int] | None = None
        self._seq = 0
        self._offset: dict[str, int] = {}
        self._newest: int | None = None  # newest point packet stamp (sensor time)
        self._jumped: list[tuple] = []  # (xyz, t_ns, lost, packets) off the stream's time, until CLOCK_JUMP_PACKETS
        self._imu_newest: int | None = None  # newest IMU packet stamp (sensor time)
        self._imu_off_run = 0  # IMU packets in a row off the stream's time
        self._logged: Counter = Counter()
        self.connected = False
        self._connected_at = 0.0
        self._next_try = 0.0

    def _socket(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.cfg.rcvbuf_bytes)
        s.bind((self.cfg.host_ip, port))
        s.setblocking(False)
        return s

    @property
    def ports(self) -> tuple[int, int, int]:
        """Bound (cmd, point, imu) ports: port 0 in the config picks free ones."""
        return self.cmd.getsockname()[1], self.point.getsockname()[1], self.imu.getsockname()[1]

    # --- control ----------------------------------------------------------------------
    def _request(self, cmd_id: int, data: bytes, addr: tuple[str, int]) -> livox.ControlFrame | None:
        c = self.cfg
        for _ in range(c.control_retries):
            self._seq += 1
            try:
                self.cmd.sendto(livox.ControlFrame(cmd_id, livox.CMD_TYPE_CMD, self._seq, data).encode(), addr)
            except OSError as e:  # no route (cable out, interface down), bad address: not connected, try later
                self._bad(livox.LivoxDecodeError("socket", f"sending to {addr[0]}:{addr[1]}: {e}"))
                return None
            deadline = time.monotonic() + c.control_timeout_s
            while (left := deadline - time.monotonic()) > 0:
                self.cmd.settimeout(left)
                try:
                    buf, src = self.cmd.recvfrom(2048)
                except (TimeoutError, socket.timeout):
                    break
                except ConnectionRefusedError:
                    continue
                finally:
                    self.cmd.setblocking(False)
                try:
                    ack = livox.parse_control(buf)
                except livox.LivoxDecodeError as e:
                    self._bad(e)
                    continue
                if ack.cmd_type == livox.CMD_TYPE_ACK and ack.cmd_id == cmd_id and ack.seq == self._seq:
                    if cmd_id == livox.CMD_DISCOVERY:
                        self.lidar_addr = src
                    return ack
        return None

    def discover(self) -> livox.DiscoveryAck | None:
        ack = self._request(livox.CMD_DISCOVERY, b"", self.cfg.discovery_addr)
        if ack is None:
            return None
        try:
            self.lidar = livox.parse_discovery_ack(ack.data)
        except livox.LivoxDecodeError as e:
            self._bad(e)
            return None
        if self.lidar.dev_type != livox.DEV_TYPE_MID360:
            log.warning("discovered device type %d, not a Mid-360 (%d)", self.lidar.dev_type, livox.DEV_TYPE_MID360)
        return self.lidar

    def configure(self) -> bool:
        """Send host ports, data type, IMU and normal work mode; True when acknowledged."""
        if self.lidar is None:
            return False
        c = self.cfg
        ip = self.cfg.lidar_ip or self.lidar.ip
        _, point_port, imu_port = self.ports
        items = [
            (livox.KEY_HOST_PUSH, livox.host_address_value(c.host_ip, c.host_push_port, livox.PUSH_PORT)),
            (livox.KEY_HOST_POINT, livox.host_address_value(c.host_ip, point_port, livox.POINT_PORT)),
            (livox.KEY_HOST_IMU, livox.host_address_value(c.host_ip, imu_port, livox.IMU_PORT)),
            (livox.KEY_PCL_DATA_TYPE, bytes([c.data_type])),
            (livox.KEY_IMU_ENABLE, bytes([1 if c.imu else 0])),
            (livox.KEY_WORK_MODE, bytes([livox.WORK_MODE_NORMAL])),
        ]
        ack = self._request(livox.CMD_CONFIG, livox.encode_key_values(items), (ip, self.lidar.cmd_port))
        if ack is None:
            log.warning("Mid-360 %s: configuration not acknowledged", self.lidar.sn)
            return False
        try:
            ret, key = livox.parse_config_ack(ack.data)
        except livox.LivoxDecodeError as e:
            self._bad(e)
            return False
        if ret != 0:
            log.warning("Mid-360 %s refused configuration key 0x%04x (ret %d)", self.lidar.sn, key, ret)
        return ret == 0

    def connect(self) -> bool:
        return self.discover() is not None and self.configure()

    def keep_connected(self, now: float | None = None) -> bool:
        """Discover and configure the sensor when not connected (every retry_s), and again once it has
        been silent reconnect_after_s since the connect or its last point packet. Never raises."""
        now = time.monotonic() if now is None else now
        if self.connected:
            last = max(self._connected_at, self.stats.points.last_arrival or 0.0)
            if now - last <= self.cfg.reconnect_after_s:
                return True
            self.connected = False
            self.stats.reconnects += 1
            log.warning("Mid-360 silent for %.1f s: discovering and configuring it again", now - last)
        if now >= self._next_try:
            self._next_try = now + self.cfg.retry_s
            self.connected = self.connect()
            self._connected_at = now
        return self.connected

    # --- streaming --------------------------------------------------------------------
    def _bad(self, e: livox.LivoxDecodeError) -> None:
        self.stats.bad[e.reason] += 1
        n = self._logged[e.reason] = self._logged[e.reason] + 1
        if n == 1 or n % 1000 == 0:  # first of a kind, then every 1000th: a flood must not flood the log
            log.warning("%s (%d so far)", e, self.stats.bad[e.reason])

    def _host_ns(self, stream: str, stamp: int, arrival_ns: int) -> int:
        d = arrival_ns - stamp
        off = self._offset.get(stream)
        if off is None or d < off:
            off = d
        elif d > off + RESYNC_NS:
            off = d
            self.stats.time_resyncs += 1
        self._offset[stream] = off
        return off

    def _imu_stray(self, stamp: int) -> bool:
        """An IMU packet stamped over RESYNC_NS off the stream (counted): it would set the batch's
        clock offset. CLOCK_JUMP_PACKETS of them in a row are the sensor clock's new time."""
        newest = self._imu_newest
        if newest is not None and abs(stamp - newest) > RESYNC_NS:
            self._imu_off_run += 1
            if self._imu_off_run < CLOCK_JUMP_PACKETS:
                self._bad(livox.LivoxDecodeError("stray_stamp", f"IMU packet stamped {(stamp - newest) * 1e-9:+.3f} s "
                                                 "off the stream"))
                return True
            newest = None  # the clock jumped: follow it
        self._imu_off_run = 0
        self._imu_newest = stamp if newest is None else max(newest, stamp)
        return False

    def handle(self, bufs: list[bytes], stream: str, arrival_ns: int) -> tuple[list[LidarFrame], list[ImuSample]]:
        """Decode datagrams of one stream ('points' or 'imu') read at arrival_ns. Never
        raises: bad input is counted."""
        batch = livox.decode_batch(bufs)
        for e in batch.errors:
            self._bad(e)
        arrival = arrival_ns * 1e-9
        imu: list[ImuSample] = []
        if batch.imu and stream != "imu":
            self._bad(livox.LivoxDecodeError("wrong_port", f"{len(batch.imu)} IMU packets on the point port"))
        elif batch.imu:
            taken = []
            for p in batch.imu:
                self.stats.imu.count(p.header.udp_cnt, arrival)
                if self._imu_stray(p.header.timestamp):
                    continue
                taken.append(p)
            if taken:
                # the newest sample arrived by arrival_ns: the tightest bound (the oldest one mapped
                # every sample of a batch later by the batch's span)
                off = self._host_ns("imu", max(p.header.timestamp for p in taken), arrival_ns)
                imu = [ImuSample(p.header.timestamp + off, p.gyro, p.acc) for p in taken]
        if not batch.headers:
            return [], imu
        if stream != "points":
            self._bad(livox.LivoxDecodeError("wrong_port", f"{len(batch.headers)} point packets on the IMU port"))
            return [], imu
        lost = sum(self.stats.points.count(h.udp_cnt, arrival) for h in batch.headers)
        stamps = np.array([h.timestamp for h in batch.headers], dtype=np.int64)
        xyz, t_ns = batch.xyz, batch.t_ns
        done: list[tuple[LidarFrame, int]] = []
        # packets stamped over RESYNC_NS off the stream's time: strays, or the first of a jumped clock
        stray = np.abs(stamps - self._newest) > RESYNC_NS if self._newest is not None else np.zeros(len(stamps), bool)
        jumped = bool(stray.all())
        if jumped:
            self._jumped.append((xyz, t_ns, lost, len(stamps)))
            if sum(b[3] for b in self._jumped) < CLOCK_JUMP_PACKETS:
                return [], imu  # held: strays, unless the packets after them are off the same way
            # the sensor clock jumped (a reboot restarts unsynced time near 0, a sync source lost or
            # found): after a jump back every new point is behind the assembler's window, which would
            # drop them as late for ever. The partial frame goes out in the old time, frames start
            # again with the packets held since the jump.
            chunks, self._jumped = [b[:3] for b in self._jumped], []
            last = self.assembler.flush()
            if last is not None:
                done.append((last, self._offset["points"]))
            self.assembler = FrameAssembler(self.assembler.period_ns, self.assembler.max_points)
        else:
            # the stream goes on in its own time: what was held, and strays among its packets, are dropped
            dropped = sum(len(b[0]) for b in self._jumped)
            self._jumped = []
            if stray.any():
                keep = np.repeat(~stray, [h.dot_num for h in batch.headers])
                xyz, t_ns, stamps = xyz[keep], t_ns[keep], stamps[~stray]
                dropped += int(np.count_nonzero(~keep))
            self.stats.dropped_points += dropped
            chunks = [(xyz, t_ns, lost)]
        newest = int(stamps.max())
        self._newest = newest if jumped or self._newest is None else max(self._newest, newest)
        off = self._host_ns("points", newest, arrival_ns)
        # frames are cut in sensor time (exact, whatever the offset does), then moved to host time
        overflow = self.assembler.overflow_points
        for xyz, t_ns, chunk_lost in chunks:
            done += [(f, off) for f in self.assembler.add(xyz, t_ns, chunk_lost)]
        self.stats.overflow_points += self.assembler.overflow_points - overflow
        frames = [f for f, _ in done]
        for f, o in done:
            f.t_ns, f.t0_ns, f.t1_ns = f.t_ns + o, f.t0_ns + o, f.t1_ns + o
            f.seq = self.stats.frames  # numbered by the driver: a restarted assembler counts from 0
            self.stats.frames += 1
            self.stats.dropped_points += f.dropped_points
            if len(f.points) == 0:
                self.stats.empty_frames += 1
        return frames, imu

    @property
    def sensor_ip(self) -> str | None:
        """Where the sensor's data comes from: the configured lidar_ip, else the discovery ack's
        source; None before either is known."""
        return self.cfg.lidar_ip or (self.lidar_addr[0] if self.lidar_addr is not None else None)

    def receive(self, max_datagrams: int = 4096) -> tuple[list[LidarFrame], list[ImuSample]]:
        """Drain both data sockets (non-blocking) and decode what came, in one batch each. Once the
        sensor is known, datagrams from any other address are dropped (counted 'wrong_source'):
        another device on the network must not put points into the height map."""
        frames: list[LidarFrame] = []
        imu: list[ImuSample] = []
        sensor = self.sensor_ip
        for sock, stream in ((self.imu, "imu"), (self.point, "points")):
            bufs = []
            for _ in range(max_datagrams):
                try:
                    buf, src = sock.recvfrom(livox.MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as e:
                    self._bad(livox.LivoxDecodeError("socket", str(e)))
                    break
                if sensor is not None and src[0] != sensor:
                    self._bad(livox.LivoxDecodeError("wrong_source", f"{len(buf)}-byte datagram on the {stream} port "
                                                     f"from {src[0]}:{src[1]}, not the sensor ({sensor})"))
                    continue
                bufs.append(buf)
            if bufs:
                f, s = self.handle(bufs, stream, time.monotonic_ns())
                frames += f
                imu += s
        return frames, imu

    def stale(self, now: float | None = None) -> bool:
        """No point packet for stale_after_s (or never)."""
        last = self.stats.points.last_arrival
        now = time.monotonic() if now is None else now
        return last is None or now - last > self.cfg.stale_after_s

    def close(self) -> None:
        for s in (self.cmd, self.point, self.imu):
            s.close()
