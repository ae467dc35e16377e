"""GR-1 IMU: the upside-down mounting remap, and the emulator's IMU link over UDP.

The robot's IMU is a HiPNUC-family USB serial unit mounted upside down (facts:
fourier-gr1.md, "IMU"); :func:`remap_upside_down` turns its reading into the base frame and
is what a serial reader would call. The serial reader itself is not part of pimd yet.

pimd-emulate has no serial IMU to offer, so its faces serve the emulated IMU, already in the
base frame, over a one-datagram request/reply on loopback (:class:`ImuServer`,
:class:`ImuUdpClient`).
"""
from __future__ import annotations

import math
import socket
import struct
from collections.abc import Sequence

import numpy as np

from pimd.drivers.base import ImuState
from pimd.drivers.gr1.config import ImuLinkConfig
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.faults import FaultLog
from pimd.errors import ConfigError

G = 9.81
_DEG = math.pi / 180.0
IMU_SOURCE = "gr1:imu"


def remap_upside_down(quat_xyzw: Sequence[float], gyro_dps: Sequence[float], acc_g: Sequence[float]) -> ImuState:
    """The IMU's reading in the base frame: quat' = [-q3, -q2, q0, -q1], gyro' = [-g1, -g0, -g2]
    (deg/s -> rad/s), acc' = -9.81 [-a1, -a0, -a2] (g -> m/s^2, specific force).

    The quaternion figures hold in (x, y, z, w) component order: read that way, the quaternion
    remap is the gyro's body-frame change (a half turn about (1, -1, 0)/sqrt 2) composed with a
    quarter turn of the reference frame about the vertical, so gravity, tilt and rates agree;
    read as (w, x, y, z) they would not. The result is (w, x, y, z), as in ImuState."""
    q0, q1, q2, q3 = (float(v) for v in quat_xyzw)
    x, y, z, w = -q3, -q2, q0, -q1
    g0, g1, g2 = (float(v) for v in gyro_dps)
    a0, a1, a2 = (float(v) for v in acc_g)
    return ImuState(quat=np.array((w, x, y, z)), gyro=np.array((-g1, -g0, -g2)) * _DEG,
                    acc=-G * np.array((-a1, -a0, -a2)))


# -- the emulator's IMU link -------------------------------------------------------------------

IMU_READ = 0x51
_REQUEST = struct.Struct(">BI")  # command, token (echoed: a late reply cannot pass for this tick's)
_HEAD = struct.Struct(">BI")  # status, token
_SAMPLE = struct.Struct(">I10f")  # sample counter, quat wxyz, gyro rad/s, acc m/s^2 (base frame)
REQUEST_LENGTH = _REQUEST.size
REPLY_LENGTH = _HEAD.size + _SAMPLE.size
# Datagrams the client reads per call at most (a tick needs one): a flood must not hold the tick
DRAIN_LIMIT = 64


def encode_imu_request(token: int) -> bytes:
    return _REQUEST.pack(IMU_READ, token & 0xFFFFFFFF)


def decode_imu_request(data: bytes) -> int:
    """The request's token."""
    if len(data) != REQUEST_LENGTH or data[0] != IMU_READ:
        raise ProtocolError(f"IMU request: expected 0x{IMU_READ:02X} and a 4-byte token, got {data[:8].hex()} "
                            f"({len(data)} bytes)", frame="IMU request")
    return _REQUEST.unpack(data)[1]


def encode_imu_sample(seq: int, imu: ImuState) -> bytes:
    """The part of a reply that is the same for every request until the next sample."""
    values = [float(v) for v in (*imu.quat, *imu.gyro, *imu.acc)]
    if not all(math.isfinite(v) for v in values):
        raise ProtocolError(f"IMU reply: non-finite value in {values!r}", frame="IMU reply")
    return _SAMPLE.pack(seq & 0xFFFFFFFF, *values)


def encode_imu_reply(token: int, seq: int, imu: ImuState) -> bytes:
    return _HEAD.pack(IMU_READ, token & 0xFFFFFFFF) + encode_imu_sample(seq, imu)


def decode_imu_reply(data: bytes) -> tuple[int, int, ImuState]:
    """(token, sample counter, state)."""
    if len(data) != REPLY_LENGTH:
        raise ProtocolError(f"IMU reply: expected {REPLY_LENGTH} bytes, got {len(data)}", frame="IMU reply",
                            expected=REPLY_LENGTH, actual=len(data))
    status, token = _HEAD.unpack_from(data)
    seq, *v = _SAMPLE.unpack_from(data, _HEAD.size)
    if status != IMU_READ:
        raise ProtocolError(f"IMU reply: status byte 0x{status:02X}, expected 0x{IMU_READ:02X}", frame="IMU reply")
    if not all(math.isfinite(x) for x in v):
        raise ProtocolError(f"IMU reply: non-finite value in {v!r}", frame="IMU reply")
    norm = math.sqrt(sum(x * x for x in v[:4]))
    if abs(norm - 1.0) > 0.01:
        raise ProtocolError(f"IMU reply: quaternion norm {norm:.4f}, expected 1", frame="IMU reply")
    return token, seq, ImuState(quat=np.array(v[:4]) / norm, gyro=np.array(v[4:7]), acc=np.array(v[7:10]))


class ImuServer:
    """The emulated IMU's end: a socket a face adds to its selector; ``serve`` answers every
    request waiting with the newest sample."""

    def __init__(self, ip: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((ip, 0))
        self.sock.setblocking(False)
        self._sample: bytes | None = None
        self._seq = 0
        self.replies = 0
        self.rejected = 0

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def set(self, imu: ImuState) -> None:
        self._seq += 1
        self._sample = encode_imu_sample(self._seq, imu)

    def serve(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(64)
            except BlockingIOError:
                return
            try:
                token = decode_imu_request(data)
            except ProtocolError:
                self.rejected += 1
                continue
            if self._sample is None:  # no sample yet: nothing to say
                continue
            self.sock.sendto(_HEAD.pack(IMU_READ, token) + self._sample, addr)
            self.replies += 1

    def close(self) -> None:
        self.sock.close()


class ImuUdpClient:
    """The driver's end: ``request`` once per tick, then ``collect`` by the tick's deadline.
    Every bad reply is counted and noted as a fault under ``gr1:imu``."""

    def __init__(self, ip: str, port: int, faults: FaultLog):
        self.address = (ip, port)
        self.faults = faults
        self.sock: socket.socket | None = None
        self._pending = False
        self._token = 0
        self._last_seq: int | None = None
        self.counts = dict.fromkeys(("requests", "replies", "late", "rejected", "timeouts", "stale_samples"), 0)

    def open(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if self.address[0].startswith("127.") else "0.0.0.0", 0))
        self.sock.setblocking(False)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def fileno(self) -> int:
        return self.sock.fileno()

    def request(self) -> None:
        """Drop what came after the last deadline (too old now), then ask again with a new token."""
        for _ in range(DRAIN_LIMIT):
            if self._receive() is None:
                break
            self.counts["late"] += 1
        self._token = (self._token + 1) & 0xFFFFFFFF
        try:
            self.sock.sendto(encode_imu_request(self._token), self.address)
        except OSError as e:
            self.faults.note(IMU_SOURCE, "send_error", f"IMU: send to {self.address} failed: {e}")
            self._pending = False
            return
        self.counts["requests"] += 1
        self._pending = True

    @property
    def waiting(self) -> bool:
        return self._pending

    def take(self) -> ImuState | None:
        """The reply to this tick's request if it has arrived (non-blocking)."""
        for _ in range(DRAIN_LIMIT):
            if not self._pending:
                break
            data = self._receive()
            if data is None:
                return None
            try:
                token, seq, imu = decode_imu_reply(data)
            except ProtocolError as e:
                self.counts["rejected"] += 1
                self.faults.note(IMU_SOURCE, "bad_reply", str(e))
                continue
            if token != self._token:  # the answer to an earlier tick's request
                self.counts["late"] += 1
                continue
            self._pending = False
            self.counts["replies"] += 1
            if self._last_seq is not None and seq == self._last_seq:
                self.counts["stale_samples"] += 1  # the IMU has not produced a new sample since
            self._last_seq = seq
            return imu
        return None

    def finish(self) -> None:
        """The deadline passed: a request still unanswered is a lost reply."""
        if self._pending:
            self._pending = False
            self.counts["timeouts"] += 1
            self.faults.note(IMU_SOURCE, "timeout", f"IMU: no reply from {self.address[0]}:{self.address[1]} by the tick deadline")

    def _receive(self) -> bytes | None:
        """The next datagram from the IMU; None when there is none (or only strangers' so far)."""
        for _ in range(DRAIN_LIMIT):
            try:
                data, addr = self.sock.recvfrom(256)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError as e:  # e.g. ICMP port unreachable reported on the next recv
                self.faults.note(IMU_SOURCE, "receive_error", f"IMU: {e}")
                return None
            if addr != self.address:
                self.counts["rejected"] += 1
                self.faults.note(IMU_SOURCE, "unknown_source", f"IMU: datagram from {addr[0]}:{addr[1]}, not the IMU")
                continue
            return data
        return None


def make_imu(cfg: ImuLinkConfig, faults: FaultLog, where: str) -> ImuUdpClient:
    if cfg.kind != "udp":
        raise ConfigError(f"{where}: field 'imu.kind': {cfg.kind!r} ({cfg.device}): pimd has no HiPNUC serial IMU reader "
                          "yet (remap_upside_down is ready for one); only pimd-emulate's 'udp' IMU can be used")
    return ImuUdpClient(cfg.ip, cfg.port, faults)

