"""HiPNUC's binary IMU protocol (HiPNUC's public SDK, hipnuc_dec.c; facts: fourier-gr1.md, "IMU").

A frame: 0x5A 0xA5, u16 LE payload length, u16 LE CRC-16/XMODEM over the first four bytes and
then the payload, the payload. GR-1's unit sends one 0x91 packet per frame (76 bytes, LE): tag,
status, temperature, pressure, the unit's time in ms, acceleration (g), rates (deg/s), field
(uT), roll/pitch/yaw (deg), quaternion (w, x, y, z), all in the sensor's own frame.

:class:`HipnucDecoder` is the driver's side: it takes the byte stream in any pieces, finds the
frames, resynchronises on garbage (after a bad CRC or length it rescans from the byte after that
sync), counts what it dropped and never raises. :func:`encode_frame` / :func:`encode_imu91` are
the emulator's side.
"""
from __future__ import annotations

import binascii
import math
import struct
from typing import NamedTuple

SYNC = b"\x5a\xa5"
HEADER = struct.Struct("<2sHH")  # sync, payload length, CRC
HEADER_SIZE = HEADER.size
MAX_PAYLOAD = 506  # the SDK's HIPNUC_MAX_RAW_SIZE (512) less the header: a longer length is garbage
TAG_IMU = 0x91
IMU91 = struct.Struct("<BHbfI3f3f3f3f4f")  # tag, status, temperature, pressure, time, acc, gyro, mag, euler, quat
IMU91_SIZE = IMU91.size  # 76
FRAME_SIZE = HEADER_SIZE + IMU91_SIZE
QUAT_NORM_TOL = 0.01  # the unit sends unit quaternions; past this the values are not a reading
# a frame whose CRC holds and whose values are beyond these is still not a reading (g, deg/s)
PLAUSIBLE_ACC_G, PLAUSIBLE_GYRO_DPS = 64.0, 1e4


def crc16_xmodem(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16/XMODEM (poly 0x1021, init 0, not reflected, no final XOR), continuing from ``crc``:
    binascii's crc_hqx is this CRC."""
    return binascii.crc_hqx(data, crc)


def frame_crc(head: bytes | bytearray, payload: bytes | bytearray) -> int:
    """The CRC a frame carries: over its sync and length (``head``: the first four bytes), then its payload."""
    return crc16_xmodem(payload, crc16_xmodem(head[:4]))


class HipnucSample(NamedTuple):
    """One 0x91 packet, as the unit reports it (sensor frame)."""

    status: int
    temperature_c: int
    pressure_pa: float
    time_ms: int  # the unit's own clock
    acc_g: tuple[float, float, float]
    gyro_dps: tuple[float, float, float]
    mag_ut: tuple[float, float, float]
    euler_deg: tuple[float, float, float]  # roll, pitch, yaw
    quat_wxyz: tuple[float, float, float, float]


def parse_imu91(payload: bytes | bytearray) -> HipnucSample | None:
    """The 0x91 packet at the start of ``payload``; None when it is not one or holds no reading
    (values not finite, quaternion not of unit norm, rates or acceleration absurd)."""
    if len(payload) < IMU91_SIZE or payload[0] != TAG_IMU:
        return None
    v = IMU91.unpack_from(payload)
    acc, gyro, mag, euler, quat = v[5:8], v[8:11], v[11:14], v[14:17], v[17:21]
    if not all(math.isfinite(x) for x in (*acc, *gyro, *quat)):
        return None
    if abs(math.sqrt(sum(x * x for x in quat)) - 1.0) > QUAT_NORM_TOL:
        return None
    if max(map(abs, acc)) > PLAUSIBLE_ACC_G or max(map(abs, gyro)) > PLAUSIBLE_GYRO_DPS:
        return None
    return HipnucSample(v[1], v[2], v[3], v[4], acc, gyro, mag, euler, quat)


class HipnucDecoder:
    """Frames out of a byte stream fed in any pieces. Counters: ``frames`` (good 0x91 frames),
    ``bad_crc``, ``bad_length`` (a length past MAX_PAYLOAD), ``resyncs`` (a sync found after
    bytes that were no frame), ``bytes_skipped`` (bytes in no good frame), ``other_tags``
    (good frames of another packet), ``bad_values`` (good CRC, values no reading)."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._skipping = False  # bytes were dropped since the last frame boundary
        self.counts = dict.fromkeys(("frames", "bad_crc", "bad_length", "resyncs", "bytes_skipped", "other_tags",
                                     "bad_values"), 0)

    def feed(self, data: bytes | bytearray) -> list[HipnucSample]:
        """The samples completed by ``data``, oldest first."""
        buf = self._buf
        buf += data
        out: list[HipnucSample] = []
        counts = self.counts
        i = 0
        while True:
            j = buf.find(SYNC, i)
            if j < 0:  # no sync in what is left: keep a last 0x5A, the first half of one
                keep = len(buf) - 1 if buf[-1:] == SYNC[:1] else len(buf)
                self._skip(max(0, keep - i))
                i = max(i, keep)
                break
            if j > i:
                self._skip(j - i)
            i = j
            if len(buf) - i < HEADER_SIZE:
                break
            _, length, crc = HEADER.unpack_from(buf, i)
            if length > MAX_PAYLOAD:
                counts["bad_length"] += 1
                self._skip(len(SYNC))
                i += len(SYNC)
                continue
            end = i + HEADER_SIZE + length
            if len(buf) < end:
                break
            payload = bytes(buf[i + HEADER_SIZE:end])
            if frame_crc(buf[i:i + 4], payload) != crc:
                counts["bad_crc"] += 1
                self._skip(len(SYNC))  # rescan from the byte after this sync
                i += len(SYNC)
                continue
            if self._skipping:
                counts["resyncs"] += 1
                self._skipping = False
            if length and payload[0] == TAG_IMU:
                sample = parse_imu91(payload)
                if sample is None:
                    counts["bad_values"] += 1
                else:
                    counts["frames"] += 1
                    out.append(sample)
            else:
                counts["other_tags"] += 1
            i = end
        del buf[:i]
        return out

    def _skip(self, n: int) -> None:
        if n:
            self.counts["bytes_skipped"] += n
            self._skipping = True


# -- the emulator's side -----------------------------------------------------------------------

def encode_frame(payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"HiPNUC frame: payload of {len(payload)} bytes, at most {MAX_PAYLOAD}")
    head = SYNC + struct.pack("<H", len(payload))
    return head + struct.pack("<H", frame_crc(head, payload)) + payload


def euler_deg(quat_wxyz) -> tuple[float, float, float]:
    """Roll, pitch, yaw (deg; z-y-x order) of an orientation."""
    w, x, y, z = quat_wxyz
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def encode_imu91(time_ms: int, acc_g, gyro_dps, quat_wxyz, *, status: int = 0, temperature_c: int = 25,
                 pressure_pa: float = 101325.0, mag_ut=(0.0, 0.0, 0.0)) -> bytes:
    """One frame holding one 0x91 packet (sensor frame values)."""
    payload = IMU91.pack(TAG_IMU, status, temperature_c, pressure_pa, time_ms & 0xFFFFFFFF, *acc_g, *gyro_dps,
                         *mag_ut, *euler_deg(quat_wxyz), *quat_wxyz)
    return encode_frame(payload)
