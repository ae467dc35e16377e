"""Livox SDK2 (Mid-360) wire formats: point and IMU data packets, control frames.

Figures: shared/facts/perception.md. Little endian throughout. Points decode to metres in the
sensor frame with one timestamp (ns) each. Everything that cannot be decoded raises
LivoxDecodeError with a short `reason` that the driver counts; nothing else escapes.

The data header's crc32 is taken over the timestamp and payload (bytes 28..end); a zero crc32
means "not filled in" and is not checked.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

# --- ports (lidar side, host side) -------------------------------------------------
DISCOVERY_PORT = 56000
CMD_PORT, HOST_CMD_PORT = 56100, 56101
PUSH_PORT, HOST_PUSH_PORT = 56200, 56201
POINT_PORT, HOST_POINT_PORT = 56300, 56301
IMU_PORT, HOST_IMU_PORT = 56400, 56401

# --- data packets --------------------------------------------------------------------
HEADER = struct.Struct("<BHHHHBBB12sIQ")  # version .. timestamp, 36 bytes
HEADER_SIZE = HEADER.size
CRC_FROM = 28  # the crc32 covers timestamp + payload
TYPE_IMU, TYPE_CART_HIGH, TYPE_CART_LOW, TYPE_SPHERICAL = 0, 1, 2, 3
TIME_UNSYNCED, TIME_PTP, TIME_GPS = 0, 1, 2
POINT_DTYPES = {
    TYPE_CART_HIGH: np.dtype([("x", "<i4"), ("y", "<i4"), ("z", "<i4"), ("refl", "u1"), ("tag", "u1")]),
    TYPE_CART_LOW: np.dtype([("x", "<i2"), ("y", "<i2"), ("z", "<i2"), ("refl", "u1"), ("tag", "u1")]),
    TYPE_SPHERICAL: np.dtype([("depth", "<u4"), ("theta", "<u2"), ("phi", "<u2"), ("refl", "u1"), ("tag", "u1")]),
}
IMU_PAYLOAD = struct.Struct("<6f")  # gyro x, y, z (rad/s), acc x, y, z (g)
# The ICM40609 reads at most 2000 deg/s and 32 g: far beyond is garbage (a crc32 of 0 goes unchecked)
IMU_GYRO_MAX, IMU_ACC_MAX_G = 100.0, 64.0
MAX_DATAGRAM = 65507
# the u64 timestamp must fit int64 with the packet's span added (u16 time_interval x 100 ns): point
# times are int64 arrays; a larger stamp (292 years of ns) is garbage, not a time
MAX_TIMESTAMP = 2 ** 63 - 1 - 0xFFFF * 100
G = 9.80665


class LivoxDecodeError(ValueError):
    """A datagram that is not a valid SDK2 packet; `reason` is a short counter key."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"livox packet: {reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class DataHeader:
    version: int
    length: int
    time_interval: int  # 0.1 us units: time spanned by the packet
    dot_num: int
    udp_cnt: int
    frame_cnt: int
    data_type: int
    time_type: int
    crc32: int
    timestamp: int  # ns, time of the first point


@dataclass
class PointPacket:
    header: DataHeader
    xyz: np.ndarray  # (n, 3) float64, metres, sensor frame; (0, 0, 0) = no return
    reflectivity: np.ndarray  # (n,) uint8
    tag: np.ndarray  # (n,) uint8
    t_ns: np.ndarray  # (n,) int64, per-point time


@dataclass
class ImuPacket:
    header: DataHeader
    gyro: np.ndarray  # (3,) rad/s
    acc: np.ndarray  # (3,) g

    @property
    def t_ns(self) -> int:
        return self.header.timestamp


def point_times(timestamp: int, time_interval: int, n: int) -> np.ndarray:
    """Point i's time: timestamp + i * time_interval * 100 / n (ns)."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    return timestamp + (np.arange(n, dtype=np.int64) * (time_interval * 100)) // n


def _header_bytes(data_type: int, n: int, payload_len: int, timestamp: int, time_interval: int, udp_cnt: int,
                  frame_cnt: int, time_type: int, version: int) -> bytearray:
    buf = bytearray(HEADER.pack(version, HEADER_SIZE + payload_len, time_interval, n, udp_cnt & 0xFFFF,
                                frame_cnt & 0xFF, data_type, time_type, bytes(12), 0, timestamp))
    return buf


def _seal(buf: bytearray) -> bytes:
    struct.pack_into("<I", buf, 24, zlib.crc32(memoryview(buf)[CRC_FROM:]))
    return bytes(buf)


def encode_points(xyz: np.ndarray, data_type: int, reflectivity: np.ndarray | None = None,
                  tag: np.ndarray | None = None) -> bytes:
    """Payload bytes of n points (metres) in one of the point data types. Non-finite points
    are sent as (0, 0, 0), the sensor's 'no return'."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    n = len(xyz)
    good = np.isfinite(xyz).all(axis=1)
    xyz = np.where(good[:, None], xyz, 0.0)
    rec = np.zeros(n, dtype=POINT_DTYPES[data_type])
    if data_type == TYPE_CART_HIGH:
        mm = np.clip(np.rint(xyz * 1000.0), -2 ** 31, 2 ** 31 - 1)
        rec["x"], rec["y"], rec["z"] = mm[:, 0], mm[:, 1], mm[:, 2]
    elif data_type == TYPE_CART_LOW:
        cm = np.clip(np.rint(xyz * 100.0), -2 ** 15, 2 ** 15 - 1)
        rec["x"], rec["y"], rec["z"] = cm[:, 0], cm[:, 1], cm[:, 2]
    elif data_type == TYPE_SPHERICAL:
        r = np.linalg.norm(xyz, axis=1)
        theta = np.degrees(np.arccos(np.divide(xyz[:, 2], r, out=np.ones(n), where=r > 0)))
        phi = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])) % 360.0
        rec["depth"] = np.clip(np.rint(r * 1000.0), 0, 2 ** 32 - 1)
        rec["theta"] = np.clip(np.rint(theta * 100.0), 0, 18000)
        rec["phi"] = np.rint(phi * 100.0).astype(np.int64) % 36000
    else:
        raise ValueError(f"livox: point data_type must be 1, 2 or 3, got {data_type}")
    rec["refl"] = 0 if reflectivity is None else reflectivity
    rec["tag"] = 0 if tag is None else tag
    return rec.tobytes()


def build_point_packet(xyz: np.ndarray, *, timestamp: int, time_interval: int, udp_cnt: int, frame_cnt: int = 0,
                       data_type: int = TYPE_CART_HIGH, time_type: int = TIME_UNSYNCED, version: int = 0,
                       reflectivity: np.ndarray | None = None, tag: np.ndarray | None = None) -> bytes:
    payload = encode_points(xyz, data_type, reflectivity, tag)
    n = len(payload) // POINT_DTYPES[data_type].itemsize
    buf = _header_bytes(data_type, n, len(payload), timestamp, time_interval, udp_cnt, frame_cnt, time_type, version)
    return _seal(buf + payload)


def build_point_packets(xyz: np.ndarray, t_ns: np.ndarray, *, points_per_packet: int, udp_cnt: int,
                        frame_period_ns: int = 100_000_000, data_type: int = TYPE_CART_HIGH,
                        time_type: int = TIME_UNSYNCED, version: int = 0) -> list[bytes]:
    """A scan (points with their times) cut into packets of points_per_packet; the points are
    encoded once, headers per packet. udp_cnt counts up from the given value."""
    payload = encode_points(xyz, data_type)
    size = POINT_DTYPES[data_type].itemsize
    n = len(t_ns)
    out = []
    for k, i in enumerate(range(0, n, points_per_packet)):
        m = min(points_per_packet, n - i)
        t0 = int(t_ns[i])
        last = int(t_ns[i + m - 1])
        t_next = int(t_ns[i + m]) if i + m < n else last + max(1, (last - t0) // max(m - 1, 1))
        buf = _header_bytes(data_type, m, m * size, t0, max(0, (t_next - t0) // 100), udp_cnt + k,
                            (t0 // frame_period_ns) & 0xFF, time_type, version)
        out.append(_seal(buf + payload[i * size:(i + m) * size]))
    return out


def build_imu_packet(gyro: np.ndarray, acc_g: np.ndarray, *, timestamp: int, udp_cnt: int,
                     time_type: int = TIME_UNSYNCED, version: int = 0) -> bytes:
    payload = IMU_PAYLOAD.pack(*(float(v) for v in gyro), *(float(v) for v in acc_g))
    buf = _header_bytes(TYPE_IMU, 1, len(payload), timestamp, 0, udp_cnt, 0, time_type, version)
    return _seal(buf + payload)


def parse_header(buf: bytes | memoryview) -> DataHeader:
    if len(buf) < HEADER_SIZE:
        raise LivoxDecodeError("truncated", f"{len(buf)} bytes, header needs {HEADER_SIZE}")
    v, length, interval, dots, udp, frame, dtype, ttype, _, crc, ts = HEADER.unpack_from(buf)
    h = DataHeader(v, length, interval, dots, udp, frame, dtype, ttype, crc, ts)
    if length != len(buf):
        raise LivoxDecodeError("length_mismatch", f"header length {length}, datagram {len(buf)} bytes")
    return h


def parse_packet(buf: bytes | memoryview) -> PointPacket | ImuPacket:
    h = _check(buf)
    payload = memoryview(buf)[HEADER_SIZE:]
    if h.data_type == TYPE_IMU:
        if len(payload) != IMU_PAYLOAD.size:
            raise LivoxDecodeError("bad_imu", f"IMU payload {len(payload)} bytes, expected {IMU_PAYLOAD.size}")
        vals = np.array(IMU_PAYLOAD.unpack(payload))
        if not np.isfinite(vals).all():
            raise LivoxDecodeError("nan_imu", f"non-finite IMU values {vals.tolist()}")
        if (np.abs(vals[:3]) > IMU_GYRO_MAX).any() or (np.abs(vals[3:]) > IMU_ACC_MAX_G).any():
            raise LivoxDecodeError("implausible_imu", f"IMU values {vals.tolist()} beyond {IMU_GYRO_MAX:g} rad/s or "
                                   f"{IMU_ACC_MAX_G:g} g: garbled")
        return ImuPacket(h, vals[:3], vals[3:])
    rec = np.frombuffer(payload, dtype=POINT_DTYPES[h.data_type])
    return PointPacket(h, _xyz(rec, h.data_type), rec["refl"].copy(), rec["tag"].copy(),
                       point_times(h.timestamp, h.time_interval, h.dot_num))


@dataclass
class PointBatch:
    """Points of many packets decoded together (the driver's fast path), in packet order."""

    headers: list[DataHeader]
    xyz: np.ndarray  # (n, 3)
    t_ns: np.ndarray  # (n,)
    imu: list[ImuPacket]
    errors: list[LivoxDecodeError]


def _check(buf: bytes | memoryview) -> DataHeader:
    h = parse_header(buf)
    if h.crc32 != 0 and zlib.crc32(memoryview(buf)[CRC_FROM:]) != h.crc32:
        raise LivoxDecodeError("crc", f"crc32 mismatch (udp_cnt {h.udp_cnt})")
    if h.timestamp > MAX_TIMESTAMP:
        raise LivoxDecodeError("bad_timestamp", f"timestamp {h.timestamp} ns does not fit int64")
    if h.data_type != TYPE_IMU:
        dt = POINT_DTYPES.get(h.data_type)
        if dt is None:
            raise LivoxDecodeError("unknown_data_type", f"data_type {h.data_type}")
        if h.dot_num * dt.itemsize != len(buf) - HEADER_SIZE:
            raise LivoxDecodeError("dot_num_mismatch",
                                   f"dot_num {h.dot_num} x {dt.itemsize} bytes != payload {len(buf) - HEADER_SIZE}")
    return h


def decode_batch(bufs: list[bytes]) -> PointBatch:
    """Decode many datagrams at once: headers checked one by one (cheap), point payloads of
    each data type decoded in one numpy pass. Bad datagrams are returned as errors."""
    headers: list[DataHeader] = []
    errors: list[LivoxDecodeError] = []
    imu: list[ImuPacket] = []
    by_type: dict[int, list[int]] = {}
    payloads: list[bytes] = []
    for buf in bufs:
        try:
            h = _check(buf)
            if h.data_type == TYPE_IMU:
                pkt = parse_packet(buf)
                imu.append(pkt)
                continue
        except LivoxDecodeError as e:
            errors.append(e)
            continue
        by_type.setdefault(h.data_type, []).append(len(headers))
        headers.append(h)
        payloads.append(bytes(memoryview(buf)[HEADER_SIZE:]))
    if not headers:
        return PointBatch(headers, np.zeros((0, 3)), np.zeros(0, dtype=np.int64), imu, errors)
    counts = np.array([h.dot_num for h in headers], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    if len(by_type) == 1:
        (dtype_id,) = by_type
        xyz = _xyz(np.frombuffer(b"".join(payloads), dtype=POINT_DTYPES[dtype_id]), dtype_id)
    else:  # a sensor switching data types mid-stream: decode each type, put points back in packet order
        xyz = np.empty((int(counts.sum()), 3))
        for dtype_id, idx in by_type.items():
            rec = np.frombuffer(b"".join(payloads[i] for i in idx), dtype=POINT_DTYPES[dtype_id])
            dst = np.concatenate([np.arange(starts[i], starts[i] + counts[i]) for i in idx])
            xyz[dst] = _xyz(rec, dtype_id)
    ts = np.repeat(np.array([h.timestamp for h in headers], dtype=np.int64), counts)
    span = np.repeat(np.array([h.time_interval for h in headers], dtype=np.int64) * 100, counts)
    within = np.arange(len(ts), dtype=np.int64) - np.repeat(starts, counts)
    t_ns = ts + within * span // np.repeat(np.maximum(counts, 1), counts)
    return PointBatch(headers, xyz, t_ns, imu, errors)


def _xyz(rec: np.ndarray, data_type: int) -> np.ndarray:
    if data_type == TYPE_SPHERICAL:
        r = rec["depth"] * 1e-3
        th = np.radians(rec["theta"] * 0.01)
        ph = np.radians(rec["phi"] * 0.01)
        st = np.sin(th)
        return np.stack([r * st * np.cos(ph), r * st * np.sin(ph), r * np.cos(th)], axis=1)
    unit = 1e-3 if data_type == TYPE_CART_HIGH else 1e-2
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1) * unit


# --- control protocol -------------------------------------------------------------------
CTRL_HEADER = struct.Struct("<BBHIHBB6sHI")  # 24 bytes
CTRL_SOF = 0xAA
CMD_DISCOVERY = 0x0000
CMD_CONFIG = 0x0100
CMD_TYPE_CMD, CMD_TYPE_ACK = 0, 1
SENDER_HOST, SENDER_LIDAR = 0, 1
DEV_TYPE_MID360 = 9
KEY_PCL_DATA_TYPE = 0x0000
KEY_PATTERN_MODE = 0x0001
KEY_HOST_PUSH = 0x0005
KEY_HOST_POINT = 0x0006
KEY_HOST_IMU = 0x0007
KEY_WORK_MODE = 0x001A
KEY_IMU_ENABLE = 0x001C
WORK_MODE_NORMAL = 0x01
DISCOVERY_ACK = struct.Struct("<BB16s4sH")  # ret_code, dev_type, sn, ip, cmd_port


def _crc16_table() -> list[int]:
    table = []
    for byte in range(256):
        c = byte << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else c << 1
        table.append(c & 0xFFFF)
    return table


_CRC16 = _crc16_table()


def crc16_ccitt_false(data: bytes | memoryview) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor."""
    c = 0xFFFF
    for b in bytes(data):
        c = ((c << 8) & 0xFFFF) ^ _CRC16[((c >> 8) ^ b) & 0xFF]
    return c


@dataclass(frozen=True)
class ControlFrame:
    cmd_id: int
    cmd_type: int
    seq: int
    data: bytes = b""
    sender: int = SENDER_HOST
    version: int = 0

    def encode(self) -> bytes:
        buf = bytearray(CTRL_HEADER.pack(CTRL_SOF, self.version, CTRL_HEADER.size + len(self.data), self.seq & 0xFFFFFFFF,
                                         self.cmd_id, self.cmd_type, self.sender, bytes(6), 0,
                                         zlib.crc32(self.data) if self.data else 0))
        struct.pack_into("<H", buf, 18, crc16_ccitt_false(buf[:18]))
        return bytes(buf) + self.data


def parse_control(buf: bytes) -> ControlFrame:
    if len(buf) < CTRL_HEADER.size:
        raise LivoxDecodeError("truncated", f"control frame of {len(buf)} bytes, header needs {CTRL_HEADER.size}")
    sof, ver, length, seq, cmd, ctype, sender, _, crc16, crc32 = CTRL_HEADER.unpack_from(buf)
    if sof != CTRL_SOF:
        raise LivoxDecodeError("bad_sof", f"sof 0x{sof:02x}, expected 0xaa")
    if crc16_ccitt_false(buf[:18]) != crc16:
        raise LivoxDecodeError("crc", "control header crc16 mismatch")
    if length != len(buf):
        raise LivoxDecodeError("length_mismatch", f"control length {length}, datagram {len(buf)} bytes")
    data = bytes(buf[CTRL_HEADER.size:])
    if (zlib.crc32(data) if data else 0) != crc32:
        raise LivoxDecodeError("crc", "control data crc32 mismatch")
    return ControlFrame(cmd, ctype, seq, data, sender, ver)


def encode_key_values(items: list[tuple[int, bytes]]) -> bytes:
    """Configuration data: u16 key_num, u16 reserved, then (u16 key, u16 len, value) items."""
    out = bytearray(struct.pack("<HH", len(items), 0))
    for key, value in items:
        out += struct.pack("<HH", key, len(value)) + value
    return bytes(out)


def parse_key_values(data: bytes) -> list[tuple[int, bytes]]:
    if len(data) < 4:
        raise LivoxDecodeError("truncated", f"key-value list of {len(data)} bytes")
    (n, _) = struct.unpack_from("<HH", data)
    items, at = [], 4
    for _ in range(n):
        if at + 4 > len(data):
            raise LivoxDecodeError("truncated", f"key-value item {len(items)} of {n} cut off")
        key, size = struct.unpack_from("<HH", data, at)
        at += 4
        if at + size > len(data):
            raise LivoxDecodeError("truncated", f"key 0x{key:04x} value of {size} bytes cut off")
        items.append((key, bytes(data[at:at + size])))
        at += size
    if at != len(data):
        raise LivoxDecodeError("length_mismatch", f"{len(data) - at} bytes after {n} key-value items")
    return items


def host_address_value(ip: str, host_port: int, lidar_port: int) -> bytes:
    """Value of the host push / point / IMU destination keys: ip[4], host_port, lidar_port."""
    return _ip_bytes(ip) + struct.pack("<HH", host_port, lidar_port)


def parse_host_address(value: bytes) -> tuple[str, int, int]:
    if len(value) != 8:
        raise LivoxDecodeError("bad_value", f"host address value of {len(value)} bytes, expected 8")
    host, lidar = struct.unpack_from("<HH", value, 4)
    return ".".join(str(b) for b in value[:4]), host, lidar


def _ip_bytes(ip: str) -> bytes:
    parts = ip.split(".")
    if len(parts) != 4 or not all(p.isdigit() and 0 <= int(p) <= 255 for p in parts):
        raise ValueError(f"livox: not an IPv4 address: {ip!r}")
    return bytes(int(p) for p in parts)


def discovery_ack_data(sn: str, ip: str, cmd_port: int, ret_code: int = 0, dev_type: int = DEV_TYPE_MID360) -> bytes:
    return DISCOVERY_ACK.pack(ret_code, dev_type, sn.encode()[:16].ljust(16, b"\0"), _ip_bytes(ip), cmd_port)


@dataclass(frozen=True)
class DiscoveryAck:
    ret_code: int
    dev_type: int
    sn: str
    ip: str
    cmd_port: int


def parse_discovery_ack(data: bytes) -> DiscoveryAck:
    if len(data) != DISCOVERY_ACK.size:
        raise LivoxDecodeError("length_mismatch", f"discovery ack data {len(data)} bytes, expected {DISCOVERY_ACK.size}")
    ret, dev, sn, ip, port = DISCOVERY_ACK.unpack(data)
    return DiscoveryAck(ret, dev, sn.rstrip(b"\0").decode(errors="replace"), ".".join(str(b) for b in ip), port)


CONFIG_ACK = struct.Struct("<BH")  # ret_code, error_key


def config_ack_data(ret_code: int = 0, error_key: int = 0) -> bytes:
    return CONFIG_ACK.pack(ret_code, error_key)


def parse_config_ack(data: bytes) -> tuple[int, int]:
    if len(data) != CONFIG_ACK.size:
        raise LivoxDecodeError("length_mismatch", f"config ack data {len(data)} bytes, expected {CONFIG_ACK.size}")
    return CONFIG_ACK.unpack(data)
