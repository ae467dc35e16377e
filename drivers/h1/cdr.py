"""CDR codec for Unitree's ``unitree_go`` ``LowCmd_`` / ``LowState_`` (H1).

zenoh-bridge-dds carries each DDS sample as its serialized bytes: a 4-byte encapsulation
header (``00 01`` little-endian CDR, or ``00 07`` little-endian plain CDR2: identical body
here because no field is 8 bytes wide) and then the body. Offsets follow
shared/facts/unitree-h1.md; the module constants below are *wire* offsets (body + 4).

Decoders take bytes-like input and raise a :class:`CodecError` subclass (never anything
else) naming the message, the field and the value. Message arrays keep their wire dtypes
(float32 motor fields, uint8 modes, ...); encoders accept anything numpy can cast.
The per-tick paths are :class:`LowStateCoreReader` (only what a control tick reads) and
:meth:`LowCmdEncoder.encode_targets` (only the motor targets change between ticks).
"""
from __future__ import annotations

import array
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

NUM_MOTORS = 20
HEADER_SIZE = 4
LOWCMD_SIZE = HEADER_SIZE + 808
LOWSTATE_SIZE = HEADER_SIZE + 1176
ENCAPSULATIONS = (b"\x00\x01", b"\x00\x07")  # CDR_LE, PLAIN_CDR2_LE
_ENCAP_OUT = b"\x00\x01\x00\x00"

POS_STOP_F = 2.146e9  # "hold nothing" position target of an idle motor
VEL_STOP_F = 16000.0
HEAD = b"\xfe\xef"
LEVEL_LOW = 0xFF
MODE_SERVO = 0x0A

# Header shared by both messages: head[2], level_flag, frame_reserve, sn[2], version[2], bandwidth.
_HEAD = struct.Struct("<2sBB2I2IH")

# LowCmd_: motor i occupies 36 bytes from body 20 + 36i (9 words): word 0 holds mode
# (motor 0: its mode sits at body 22, after bandwidth), words 1-5 q dq tau kp kd, 6-8 reserve.
_CMD_MOTORS_AT = HEADER_SIZE + 20
_CMD_MODE_AT = np.array([HEADER_SIZE + 22] + [_CMD_MOTORS_AT + 36 * i for i in range(1, NUM_MOTORS)])
_CMD_TAIL = struct.Struct("<B3s40s12s2sBxI")  # bms off, bms reserve, remote, led, fan, gpio, reserve
_CMD_TAIL_AT = HEADER_SIZE + 740
_CMD_CRC_AT = HEADER_SIZE + 804

# LowState_: imu f32[13] (quat, gyro, acc, rpy) at body 24, u8 temperature at 76; motor i
# occupies 48 bytes from body 76 + 48i (12 words): word 0 holds mode (motor 0: at body 77,
# after the IMU temperature), words 1-7 q dq ddq tau_est q_raw dq_raw ddq_raw, word 8 byte 0
# temperature, word 9 lost, words 10-11 reserve.
_ST_IMU_AT = HEADER_SIZE + 24
_ST_IMU_TEMP_AT = HEADER_SIZE + 76
_ST_MOTORS_AT = HEADER_SIZE + 76
_ST_MODE_AT = np.array([HEADER_SIZE + 77] + [_ST_MOTORS_AT + 48 * i for i in range(1, NUM_MOTORS)])
_ST_TEMP_AT = np.array([_ST_MOTORS_AT + 32 + 48 * i for i in range(NUM_MOTORS)])
_ST_BMS = struct.Struct("<4BiH2B2B")  # version_high/low, status, soc, current, cycle, bq_ntc, mcu_ntc
_ST_BMS_AT = HEADER_SIZE + 1036
_ST_CELL_AT = HEADER_SIZE + 1050
_ST_FOOT_AT = HEADER_SIZE + 1080  # foot_force[4], foot_force_est[4]
_ST_TAIL = struct.Struct("<I40sB3xfBB2xff")  # tick, remote, bit_flag, adc_reel, ntc1, ntc2, power_v, power_a
_ST_TAIL_AT = HEADER_SIZE + 1096
_ST_FAN_AT = HEADER_SIZE + 1160
_ST_END = struct.Struct("<II")  # reserve, crc
_ST_END_AT = HEADER_SIZE + 1168


class CodecError(ValueError):
    """A sample that is not a valid message. ``reason`` is the counter it belongs to."""

    reason = "decode"

    def __init__(self, message: str, field: str, value: object):
        super().__init__(message)
        self.field = field
        self.value = value


class LengthError(CodecError):
    def __init__(self, message: str, field: str, value: object, reason: str):
        super().__init__(message, field, value)
        self.reason = reason  # "truncated" or "oversize"


class HeaderError(CodecError):
    reason = "header"


class CrcError(CodecError):
    reason = "crc"


class DecodeError(CodecError):
    """Right size and header, but a value the driver cannot use (or not bytes at all)."""

    reason = "decode"


class EncodeError(CodecError):
    """A message whose fields do not fit the wire types (shape, range)."""

    reason = "encode"


# ---------------------------------------------------------------------------------- CRC
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def crc32_mpeg2(data: bytes) -> int:
    """CRC-32/MPEG-2 (poly 0x04C11DB7, init 0xFFFFFFFF, MSB first, no final XOR).

    Computed with zlib's reflected CRC-32 (same polynomial and init): feeding it
    bit-reversed bytes makes it consume the original bits MSB first, and its register is
    the mirror image of the MPEG-2 register; undo zlib's final XOR and mirror back.
    """
    reg = zlib.crc32(data.translate(_REV8)) ^ 0xFFFFFFFF
    return int.from_bytes(reg.to_bytes(4, "little").translate(_REV8), "big")


_U32 = "I" if array.array("I").itemsize == 4 else "L"


def crc32_words(le_words: bytes | bytearray) -> int:
    """Unitree's ``crc32_core`` over little-endian u32 words: each word MSB first, which is
    CRC-32/MPEG-2 over the words written big endian (each word's 4 bytes reversed, on any host)."""
    words = array.array(_U32, le_words)
    words.byteswap()
    return crc32_mpeg2(words.tobytes())


def lowcmd_crc(wire: bytes | bytearray) -> int:
    """CRC of a LowCmd_ sample: over the first 202 words of the C struct, which is the CDR
    body with motor 0's mode widened to its own 4-byte word."""
    c = wire[4:26] + b"\0\0" + wire[26:27] + b"\0\0\0" + wire[28:_CMD_CRC_AT]
    return crc32_words(c)


def lowstate_crc(wire: bytes | bytearray) -> int:
    """CRC of a LowState_ sample over the first 294 words of its C struct (the IMU struct
    padded to 56 bytes, motor 0's mode widened to a word): the C alignment rules, checked in the
    tests against a ctypes declaration of the struct; the driver checks it by default."""
    c = wire[4:81] + b"\0\0\0" + wire[81:82] + b"\0\0\0" + wire[84 : HEADER_SIZE + 1172]
    return crc32_words(c)


# ----------------------------------------------------------------------------- messages
def _motor_f32() -> np.ndarray:
    return np.zeros(NUM_MOTORS, np.float32)


@dataclass
class LowCmd:
    """``unitree_go::msg::dds_::LowCmd_``; motor arrays have 20 entries (hardware slots)."""

    mode: np.ndarray = field(default_factory=lambda: np.zeros(NUM_MOTORS, np.uint8))
    q: np.ndarray = field(default_factory=_motor_f32)
    dq: np.ndarray = field(default_factory=_motor_f32)
    tau: np.ndarray = field(default_factory=_motor_f32)
    kp: np.ndarray = field(default_factory=_motor_f32)
    kd: np.ndarray = field(default_factory=_motor_f32)
    motor_reserve: np.ndarray = field(default_factory=lambda: np.zeros((NUM_MOTORS, 3), np.uint32))
    head: bytes = HEAD
    level_flag: int = LEVEL_LOW
    frame_reserve: int = 0
    sn: tuple[int, int] = (0, 0)
    version: tuple[int, int] = (0, 0)
    bandwidth: int = 0
    bms_off: int = 0
    bms_reserve: bytes = bytes(3)
    wireless_remote: bytes = bytes(40)
    led: bytes = bytes(12)
    fan: bytes = bytes(2)
    gpio: int = 0
    reserve: int = 0
    crc: int = 0  # as received; encoders compute their own

    @classmethod
    def idle(cls, mode: int = MODE_SERVO) -> "LowCmd":
        """Every motor told to hold nothing (PosStopF / VelStopF, zero gains)."""
        m = cls()
        m.mode[:] = mode
        m.q[:] = POS_STOP_F
        m.dq[:] = VEL_STOP_F
        return m


@dataclass
class ImuMsg:
    quaternion: np.ndarray  # (4,) w x y z, torso link in the world frame
    gyroscope: np.ndarray  # (3,) rad/s, torso frame
    accelerometer: np.ndarray  # (3,) m/s^2, torso frame
    rpy: np.ndarray  # (3,) rad
    temperature: int = 0


@dataclass
class MotorStates:
    mode: np.ndarray  # (20,) uint8
    q: np.ndarray  # (20,) float32 rad
    dq: np.ndarray
    ddq: np.ndarray
    tau_est: np.ndarray
    q_raw: np.ndarray
    dq_raw: np.ndarray
    ddq_raw: np.ndarray
    temperature: np.ndarray  # (20,) uint8
    lost: np.ndarray  # (20,) uint32
    reserve: np.ndarray  # (20, 2) uint32


@dataclass
class BmsState:
    version_high: int = 0
    version_low: int = 0
    status: int = 0
    soc: int = 0
    current: int = 0
    cycle: int = 0
    bq_ntc: tuple[int, int] = (0, 0)
    mcu_ntc: tuple[int, int] = (0, 0)
    cell_vol: np.ndarray = field(default_factory=lambda: np.zeros(15, np.uint16))


@dataclass
class LowState:
    """``unitree_go::msg::dds_::LowState_``."""

    imu: ImuMsg
    motor: MotorStates
    bms: BmsState = field(default_factory=BmsState)
    foot_force: np.ndarray = field(default_factory=lambda: np.zeros(4, np.int16))
    foot_force_est: np.ndarray = field(default_factory=lambda: np.zeros(4, np.int16))
    tick: int = 0
    wireless_remote: bytes = bytes(40)
    head: bytes = HEAD
    level_flag: int = LEVEL_LOW
    frame_reserve: int = 0
    sn: tuple[int, int] = (0, 0)
    version: tuple[int, int] = (0, 0)
    bandwidth: int = 0
    bit_flag: int = 0
    adc_reel: float = 0.0
    temperature_ntc1: int = 0
    temperature_ntc2: int = 0
    power_v: float = 0.0
    power_a: float = 0.0
    fan_frequency: np.ndarray = field(default_factory=lambda: np.zeros(4, np.uint16))
    reserve: int = 0
    crc: int = 0

    @classmethod
    def zeros(cls) -> "LowState":
        """All fields zero except a unit quaternion (what a robot at rest would not send,
        but a valid starting point for tests and the emulator)."""
        f = _motor_f32
        imu = ImuMsg(np.array([1, 0, 0, 0], np.float32), np.zeros(3, np.float32), np.zeros(3, np.float32), np.zeros(3, np.float32))
        motor = MotorStates(
            np.zeros(NUM_MOTORS, np.uint8), f(), f(), f(), f(), f(), f(), f(),
            np.zeros(NUM_MOTORS, np.uint8), np.zeros(NUM_MOTORS, np.uint32), np.zeros((NUM_MOTORS, 2), np.uint32),
        )
        return cls(imu=imu, motor=motor)


# ----------------------------------------------------------------------------- decoding
def _check_wire(data: object, size: int, name: str) -> bytes:
    if not isinstance(data, bytes):
        if not isinstance(data, (bytearray, memoryview)):
            raise DecodeError(f"{name}: payload of type {type(data).__name__} is not bytes", "payload", type(data).__name__)
        data = bytes(data)
    n = len(data)
    if n >= 2 and data[:2] not in ENCAPSULATIONS:
        raise HeaderError(
            f"{name}: encapsulation header {data[:4].hex(' ')} unknown (expected 00 01 or 00 07, little-endian CDR)",
            "encapsulation", data[:4].hex(" "),
        )
    if n != size:
        reason = "truncated" if n < size else "oversize"
        raise LengthError(f"{name}: length {n} bytes, expected {size} ({reason})", "length", n, reason)
    return data


def decode_lowcmd(data: bytes, check_crc: bool = True) -> LowCmd:
    data = _check_wire(data, LOWCMD_SIZE, "LowCmd_")
    (crc,) = struct.unpack_from("<I", data, _CMD_CRC_AT)
    if check_crc:
        computed = lowcmd_crc(data)
        if crc != computed:
            raise CrcError(f"LowCmd_: field crc 0x{crc:08x}, computed 0x{computed:08x}", "crc", crc)
    head, level_flag, frame_reserve, sn0, sn1, v0, v1, bandwidth = _HEAD.unpack_from(data, HEADER_SIZE)
    words = np.frombuffer(data, "<f4", NUM_MOTORS * 9, _CMD_MOTORS_AT).reshape(NUM_MOTORS, 9)
    gains = words[:, 1:6].T.copy()
    reserve = np.frombuffer(data, "<u4", NUM_MOTORS * 9, _CMD_MOTORS_AT).reshape(NUM_MOTORS, 9)[:, 6:].copy()
    bms_off, bms_reserve, remote, led, fan, gpio, res = _CMD_TAIL.unpack_from(data, _CMD_TAIL_AT)
    return LowCmd(
        mode=np.frombuffer(data, np.uint8)[_CMD_MODE_AT], q=gains[0], dq=gains[1], tau=gains[2], kp=gains[3], kd=gains[4],
        motor_reserve=reserve, head=head, level_flag=level_flag, frame_reserve=frame_reserve, sn=(sn0, sn1),
        version=(v0, v1), bandwidth=bandwidth, bms_off=bms_off, bms_reserve=bms_reserve, wireless_remote=remote,
        led=led, fan=fan, gpio=gpio, reserve=res, crc=crc,
    )


def decode_lowstate(data: bytes, check_crc: bool = False) -> LowState:
    data = _check_wire(data, LOWSTATE_SIZE, "LowState_")
    reserve, crc = _ST_END.unpack_from(data, _ST_END_AT)
    if check_crc:
        computed = lowstate_crc(data)
        if crc != computed:
            raise CrcError(f"LowState_: field crc 0x{crc:08x}, computed 0x{computed:08x}", "crc", crc)
    head, level_flag, frame_reserve, sn0, sn1, v0, v1, bandwidth = _HEAD.unpack_from(data, HEADER_SIZE)
    u8 = np.frombuffer(data, np.uint8)
    imu_f = np.frombuffer(data, "<f4", 13, _ST_IMU_AT).copy()
    imu = ImuMsg(imu_f[0:4], imu_f[4:7], imu_f[7:10], imu_f[10:13], data[_ST_IMU_TEMP_AT])
    f = np.frombuffer(data, "<f4", NUM_MOTORS * 12, _ST_MOTORS_AT).reshape(NUM_MOTORS, 12)[:, 1:8].T.copy()
    w = np.frombuffer(data, "<u4", NUM_MOTORS * 12, _ST_MOTORS_AT).reshape(NUM_MOTORS, 12)
    motor = MotorStates(u8[_ST_MODE_AT], f[0], f[1], f[2], f[3], f[4], f[5], f[6], u8[_ST_TEMP_AT], w[:, 9].copy(), w[:, 10:12].copy())
    vh, vl, status, soc, current, cycle, bq0, bq1, mcu0, mcu1 = _ST_BMS.unpack_from(data, _ST_BMS_AT)
    bms = BmsState(vh, vl, status, soc, current, cycle, (bq0, bq1), (mcu0, mcu1), np.frombuffer(data, "<u2", 15, _ST_CELL_AT).copy())
    feet = np.frombuffer(data, "<i2", 8, _ST_FOOT_AT).copy()
    tick, remote, bit_flag, adc_reel, ntc1, ntc2, power_v, power_a = _ST_TAIL.unpack_from(data, _ST_TAIL_AT)
    return LowState(
        imu=imu, motor=motor, bms=bms, foot_force=feet[:4], foot_force_est=feet[4:], tick=tick, wireless_remote=remote,
        head=head, level_flag=level_flag, frame_reserve=frame_reserve, sn=(sn0, sn1), version=(v0, v1),
        bandwidth=bandwidth, bit_flag=bit_flag, adc_reel=adc_reel, temperature_ntc1=ntc1, temperature_ntc2=ntc2,
        power_v=power_v, power_a=power_a, fan_frequency=np.frombuffer(data, "<u2", 4, _ST_FAN_AT).copy(),
        reserve=reserve, crc=crc,
    )


class LowStateCore(NamedTuple):
    tick: int
    motors: np.ndarray  # (3, k) float32: rows q, dq, tau_est of the requested slots
    imu: tuple[float, ...]  # quaternion w x y z, gyroscope x y z, accelerometer x y z
    wireless_remote: bytes


_ST_IMU10 = struct.Struct("<10f")
_ST_TICK = struct.Struct("<I")


class LowStateCoreReader:
    """What a control tick needs from a LowState_ sample, read straight off the wire with
    the same checks as :func:`decode_lowstate` (a fraction of its cost)."""

    def __init__(self, slots: Sequence[int]):
        s = np.asarray(slots, dtype=np.intp)
        # word indices in the 12-word motor blocks: 1 q, 2 dq, 4 tau_est
        self._words = np.concatenate((s * 12 + 1, s * 12 + 2, s * 12 + 4))
        self._k = len(s)

    def read(self, data: bytes, check_crc: bool = False) -> LowStateCore:
        data = _check_wire(data, LOWSTATE_SIZE, "LowState_")
        if check_crc:
            (crc,) = _ST_TICK.unpack_from(data, _ST_END_AT + 4)
            computed = lowstate_crc(data)
            if crc != computed:
                raise CrcError(f"LowState_: field crc 0x{crc:08x}, computed 0x{computed:08x}", "crc", crc)
        motors = np.frombuffer(data, "<f4", NUM_MOTORS * 12, _ST_MOTORS_AT)[self._words].reshape(3, self._k)
        return LowStateCore(
            _ST_TICK.unpack_from(data, _ST_TAIL_AT)[0], motors, _ST_IMU10.unpack_from(data, _ST_IMU_AT),
            data[_ST_TAIL_AT + 4 : _ST_TAIL_AT + 44],
        )


# ----------------------------------------------------------------------------- encoding
def _check_sizes(name: str, **fields: bytes) -> None:
    # struct's "Ns" would silently pad or cut a byte field of the wrong size
    for key, value in fields.items():
        size = _BYTE_FIELDS[key]
        if not isinstance(value, (bytes, bytearray)) or len(value) != size:
            raise EncodeError(f"{name}: field {key} must be {size} bytes, got {value!r}", key, value)


_BYTE_FIELDS = {"head": 2, "bms_reserve": 3, "wireless_remote": 40, "led": 12, "fan": 2}


class LowCmdEncoder:
    """Encodes LowCmd_ samples into one reused buffer (pad bytes stay zero), CRC included.
    ``encode_targets`` re-sends the last message with new motor targets only (the per-tick path)."""

    def __init__(self, template: LowCmd | None = None) -> None:
        self._buf = bytearray(LOWCMD_SIZE)
        self._buf[:HEADER_SIZE] = _ENCAP_OUT
        self._u8 = np.frombuffer(self._buf, np.uint8)
        self._f32 = np.frombuffer(self._buf, "<f4", NUM_MOTORS * 9, _CMD_MOTORS_AT).reshape(NUM_MOTORS, 9)
        self._u32 = np.frombuffer(self._buf, "<u4", NUM_MOTORS * 9, _CMD_MOTORS_AT).reshape(NUM_MOTORS, 9)
        self.encode(template if template is not None else LowCmd())

    def encode_targets(self, targets: np.ndarray) -> bytes:
        """``targets``: (5, 20) rows q, dq, tau, kp, kd; every other field as last encoded."""
        try:
            self._f32[:, 1:6] = targets.T
        except (ValueError, TypeError, AttributeError) as e:
            raise EncodeError(f"LowCmd_: targets must be (5, {NUM_MOTORS}) numbers: {e}", "targets", np.shape(targets)) from e
        struct.pack_into("<I", self._buf, _CMD_CRC_AT, lowcmd_crc(self._buf))
        return bytes(self._buf)

    def encode(self, msg: LowCmd) -> bytes:
        buf, f = self._buf, self._f32
        _check_sizes(
            "LowCmd_", head=msg.head, bms_reserve=msg.bms_reserve, wireless_remote=msg.wireless_remote, led=msg.led, fan=msg.fan,
        )
        try:
            _HEAD.pack_into(buf, HEADER_SIZE, msg.head, msg.level_flag, msg.frame_reserve, *msg.sn, *msg.version, msg.bandwidth)
            self._u8[_CMD_MODE_AT] = msg.mode
            f[:, 1] = msg.q
            f[:, 2] = msg.dq
            f[:, 3] = msg.tau
            f[:, 4] = msg.kp
            f[:, 5] = msg.kd
            self._u32[:, 6:] = msg.motor_reserve
            _CMD_TAIL.pack_into(
                buf, _CMD_TAIL_AT, msg.bms_off, msg.bms_reserve, msg.wireless_remote, msg.led, msg.fan, msg.gpio, msg.reserve,
            )
        except (struct.error, ValueError, TypeError) as e:
            raise EncodeError(f"LowCmd_: cannot encode: {e}", "message", None) from e
        struct.pack_into("<I", buf, _CMD_CRC_AT, lowcmd_crc(buf))
        return bytes(buf)


def encode_lowcmd(msg: LowCmd) -> bytes:
    return LowCmdEncoder().encode(msg)


def encode_lowstate(msg: LowState, fill_crc: bool = True) -> bytes:
    """``fill_crc`` writes :func:`lowstate_crc`; otherwise ``msg.crc`` goes out as is."""
    _check_sizes("LowState_", head=msg.head, wireless_remote=msg.wireless_remote)
    buf = bytearray(LOWSTATE_SIZE)
    buf[:HEADER_SIZE] = _ENCAP_OUT
    u8 = np.frombuffer(buf, np.uint8)
    try:
        _HEAD.pack_into(buf, HEADER_SIZE, msg.head, msg.level_flag, msg.frame_reserve, *msg.sn, *msg.version, msg.bandwidth)
        imu, m, b = msg.imu, msg.motor, msg.bms
        imu_f = np.frombuffer(buf, "<f4", 13, _ST_IMU_AT)
        imu_f[0:4], imu_f[4:7], imu_f[7:10], imu_f[10:13] = imu.quaternion, imu.gyroscope, imu.accelerometer, imu.rpy
        u8[_ST_IMU_TEMP_AT] = imu.temperature
        f = np.frombuffer(buf, "<f4", NUM_MOTORS * 12, _ST_MOTORS_AT).reshape(NUM_MOTORS, 12)
        for col, arr in enumerate((m.q, m.dq, m.ddq, m.tau_est, m.q_raw, m.dq_raw, m.ddq_raw), start=1):
            f[:, col] = arr
        w = np.frombuffer(buf, "<u4", NUM_MOTORS * 12, _ST_MOTORS_AT).reshape(NUM_MOTORS, 12)
        w[:, 9] = m.lost
        w[:, 10:12] = m.reserve
        u8[_ST_MODE_AT] = m.mode
        u8[_ST_TEMP_AT] = m.temperature
        _ST_BMS.pack_into(buf, _ST_BMS_AT, b.version_high, b.version_low, b.status, b.soc, b.current, b.cycle, *b.bq_ntc, *b.mcu_ntc)
        np.frombuffer(buf, "<u2", 15, _ST_CELL_AT)[:] = b.cell_vol
        feet = np.frombuffer(buf, "<i2", 8, _ST_FOOT_AT)
        feet[:4], feet[4:] = msg.foot_force, msg.foot_force_est
        _ST_TAIL.pack_into(
            buf, _ST_TAIL_AT, msg.tick, msg.wireless_remote, msg.bit_flag, msg.adc_reel, msg.temperature_ntc1,
            msg.temperature_ntc2, msg.power_v, msg.power_a,
        )
        np.frombuffer(buf, "<u2", 4, _ST_FAN_AT)[:] = msg.fan_frequency
        _ST_END.pack_into(buf, _ST_END_AT, msg.reserve, msg.crc)
    except (struct.error, ValueError, TypeError) as e:
        raise EncodeError(f"LowState_: cannot encode: {e}", "message", None) from e
    if fill_crc:
        struct.pack_into("<I", buf, _ST_END_AT + 4, lowstate_crc(buf))
    return bytes(buf)
