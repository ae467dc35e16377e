"""GR-1 IMU: the upside-down mounting remap, what the driver needs of an IMU link, and the
emulator's IMU link over UDP.

The robot's IMU is a HiPNUC-family USB serial unit mounted upside down (facts:
fourier-gr1.md, "IMU"); :func:`remap_upside_down` turns its reading into the base frame, and
:func:`reading_upside_down` is its inverse (what the unit reports for a base-frame state: the
emulator's HiPNUC face). The serial reader is :mod:`imu_serial`.

pimd-emulate's faces can also serve the emulated IMU, already in the base frame, over a
one-datagram request/reply on loopback (:class:`ImuServer`, :class:`ImuUdpClient`;
``pimd-emulate --imu udp``).
"""
from __future__ import annotations

import math
import socket
import struct
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from pimd.drivers.base import ImuState
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.faults import FaultLog
from pimd.errors import PimdError

G = 9.81
_DEG = math.pi / 180.0
IMU_SOURCE = "gr1:imu"


class GR1ImuError(PimdError):
    """The IMU could not be opened, or sent no sample when the driver started."""


class ImuLink(Protocol):
    """What the GR-1 driver asks of an IMU: per tick ``request``, then ``take`` until it has a
    sample or the deadline passes (``fileno`` to wait on), then ``finish``."""

    counts: dict

    @property
    def name(self) -> str: ...

    @property
    def waiting(self) -> bool: ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def fileno(self) -> int: ...

    def request(self) -> None: ...

    def take(self) -> ImuState | None: ...

    def finish(self) -> None: ...

    def silence(self) -> str:
        """What arrived instead of a sample (for the start-up error)."""


def remap_upside_down(quat_xyzw: Sequence[float], gyro_dps: Sequence[float], acc_g: Sequence[float]) -> ImuState:
    """The IMU's reading in the base frame: quat' = [-q3, -q2, q0, -q1], gyro' = [-g1, -g0, -g2]
    (deg/s -> rad/s), acc' = +9.81 [-a1, -a0, -a2] (g -> m/s^2, specific force).

    The quaternion figures hold in (x, y, z, w) component order: read that way, the quaternion
    remap is the gyro's body-frame change (a half turn about (1, -1, 0)/sqrt 2) composed with a
    quarter turn of the reference frame about the vertical, so gravity, tilt and rates agree;
    read as (w, x, y, z) they would not. The result is (w, x, y, z), as in ImuState.
    The facts' acceleration remap has -9.81: still and upright the unit reads (0, 0, -1) g,
    which that turns into the gravity vector (0, 0, -9.81); ImuState holds the specific force
    (+9.81 up), so the sign here is the other one."""
    q0, q1, q2, q3 = (float(v) for v in quat_xyzw)
    x, y, z, w = -q3, -q2, q0, -q1
    g0, g1, g2 = (float(v) for v in gyro_dps)
    a0, a1, a2 = (float(v) for v in acc_g)
    return ImuState(quat=np.array((w, x, y, z)), gyro=np.array((-g1, -g0, -g2)) * _DEG,
                    acc=G * np.array((-a1, -a0, -a2)))


def reading_upside_down(imu: ImuState) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """What the unit reports for a base-frame state: (quaternion (w, x, y, z) as HiPNUC sends it,
    gyro deg/s, acceleration g), the inverse of :func:`remap_upside_down`."""
    w, x, y, z = (float(v) for v in imu.quat)
    gx, gy, gz = (float(v) / _DEG for v in imu.gyro)
    fx, fy, fz = (float(v) / G for v in imu.acc)
    q0, q1, q2, q3 = z, -w, -y, -x  # (x, y, z, w) order, solving x = -q3, y = -q2, z = q0, w = -q1
    return (q3, q0, q1, q2), (-gy, -gx, -gz), (-fy, -fx, -fz)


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

    def endpoint(self) -> dict:
        ip, port = self.address
        return {"kind": "udp", "ip": ip, "port": port}

    def stats(self) -> dict:
        return {"imu_replies": self.replies, "imu_rejected": self.rejected}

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

    @property
    def name(self) -> str:
        return f"{self.address[0]}:{self.address[1]}"

    def silence(self) -> str:
        c = self.counts
        return f"no reply from {self.name} ({c['rejected']} bad replies, {c['late']} late ones)"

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
            self.faults.note(IMU_SOURCE, "timeout", f"IMU: no reply from {self.name} by the tick deadline")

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
