"""LowCmd_/LowState_ codec: offsets, independent packers, CRC, golden bytes, bad input."""
from __future__ import annotations

import dataclasses
import struct
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pimd.drivers.h1 import cdr
from pimd.drivers.h1.cdr import (
    LOWCMD_SIZE, LOWSTATE_SIZE, CodecError, CrcError, DecodeError, EncodeError, HeaderError, LengthError, LowCmd, LowCmdEncoder,
    LowState, LowStateCoreReader, crc32_mpeg2, decode_lowcmd, decode_lowstate, encode_lowcmd, encode_lowstate, lowcmd_crc, lowstate_crc,
)


# ------------------------------------------------------------------ independent references
def crc_bitwise(words: list[int]) -> int:
    """Unitree's crc32_core, bit by bit, straight from the facts."""
    crc, poly = 0xFFFFFFFF, 0x04C11DB7
    for word in words:
        bit = 1 << 31
        for _ in range(32):
            crc = ((crc << 1) ^ poly if crc & 0x80000000 else crc << 1) & 0xFFFFFFFF
            if word & bit:
                crc ^= poly
            bit >>= 1
    return crc


def crc_mpeg2_bitwise(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7 if crc & 0x80000000 else crc << 1) & 0xFFFFFFFF
    return crc


def lowcmd_values(m: LowCmd) -> list:
    return [m.head, m.level_flag, m.frame_reserve, *m.sn, *m.version, m.bandwidth]


def pack_lowcmd_cdr(m: LowCmd, crc: int) -> bytes:
    """The CDR body written field by field from the facts' layout, pads spelled out."""
    out = b"\x00\x01\x00\x00" + struct.pack("<2sBB2I2IH", *lowcmd_values(m))
    for i in range(20):
        out += struct.pack("<Bx" if i == 0 else "<B3x", int(m.mode[i]))  # motor 0 mode @22
        out += struct.pack("<5f3I", m.q[i], m.dq[i], m.tau[i], m.kp[i], m.kd[i], *m.motor_reserve[i].tolist())
    out += struct.pack("<B3s40s12s2sBxII", m.bms_off, m.bms_reserve, m.wireless_remote, m.led, m.fan, m.gpio, m.reserve, crc)
    return out


def pack_lowcmd_c(m: LowCmd) -> bytes:
    """The C struct (native alignment; '0I' starts each nested struct on 4 bytes)."""
    fmt = "@2sBB2I2IH" + "0IB5f3I" * 20 + "0IB3s40s12s2sBII"
    args = lowcmd_values(m)
    for i in range(20):
        args += [int(m.mode[i]), m.q[i], m.dq[i], m.tau[i], m.kp[i], m.kd[i], *m.motor_reserve[i].tolist()]
    args += [m.bms_off, m.bms_reserve, m.wireless_remote, m.led, m.fan, m.gpio, m.reserve, 0]
    return struct.pack(fmt, *args)


def pack_lowstate_cdr(s: LowState, crc: int) -> bytes:
    i_, m, b = s.imu, s.motor, s.bms
    out = b"\x00\x01\x00\x00" + struct.pack("<2sBB2I2IH2x", s.head, s.level_flag, s.frame_reserve, *s.sn, *s.version, s.bandwidth)
    out += struct.pack("<13fB", *i_.quaternion, *i_.gyroscope, *i_.accelerometer, *i_.rpy, i_.temperature)
    for k in range(20):
        out += struct.pack("<B2x" if k == 0 else "<B3x", int(m.mode[k]))  # motor 0 mode @77
        out += struct.pack(
            "<7fB3xI2I", m.q[k], m.dq[k], m.ddq[k], m.tau_est[k], m.q_raw[k], m.dq_raw[k], m.ddq_raw[k],
            int(m.temperature[k]), int(m.lost[k]), *m.reserve[k].tolist(),
        )
    out += struct.pack("<4BiH2B2B15H", b.version_high, b.version_low, b.status, b.soc, b.current, b.cycle, *b.bq_ntc, *b.mcu_ntc, *b.cell_vol.tolist())
    out += struct.pack(
        "<4h4hI40sB3xfBB2xff4HII", *s.foot_force.tolist(), *s.foot_force_est.tolist(), s.tick, s.wireless_remote,
        s.bit_flag, s.adc_reel, s.temperature_ntc1, s.temperature_ntc2, s.power_v, s.power_a, *s.fan_frequency.tolist(),
        s.reserve, crc,
    )
    return out


def pack_lowstate_c(s: LowState) -> bytes:
    i_, m, b = s.imu, s.motor, s.bms
    fmt = "@2sBB2I2IH" + "0I13fB" + "0IB7fBI2I" * 20 + "0I4BiH2B2B15H" + "0I4h4hI40sBfBBff4HII"
    args = [s.head, s.level_flag, s.frame_reserve, *s.sn, *s.version, s.bandwidth]
    args += [*i_.quaternion, *i_.gyroscope, *i_.accelerometer, *i_.rpy, i_.temperature]
    for k in range(20):
        args += [int(m.mode[k]), m.q[k], m.dq[k], m.ddq[k], m.tau_est[k], m.q_raw[k], m.dq_raw[k], m.ddq_raw[k]]
        args += [int(m.temperature[k]), int(m.lost[k]), *m.reserve[k].tolist()]
    args += [b.version_high, b.version_low, b.status, b.soc, b.current, b.cycle, *b.bq_ntc, *b.mcu_ntc, *b.cell_vol.tolist()]
    args += [*s.foot_force.tolist(), *s.foot_force_est.tolist(), s.tick, s.wireless_remote, s.bit_flag, s.adc_reel]
    args += [s.temperature_ntc1, s.temperature_ntc2, s.power_v, s.power_a, *s.fan_frequency.tolist(), s.reserve, 0]
    return struct.pack(fmt, *args)


def words_le(c: bytes, n: int) -> list[int]:
    return list(struct.unpack_from(f"<{n}I", c))


native_le = pytest.mark.skipif(sys.byteorder != "little" or struct.calcsize("@I") != 4, reason="C layout check needs a little-endian host")


# ------------------------------------------------------------------ known messages
def sample_lowcmd() -> LowCmd:
    m = LowCmd.idle()
    i = np.arange(20)
    m.mode[10:] = 0x01
    m.q[:] = 0.1 * i - 0.5
    m.dq[:] = -0.01 * i
    m.tau[:] = 0.5 * i
    m.kp[:] = 100 + i
    m.kd[:] = 1 + 0.25 * i
    m.q[9], m.dq[9], m.kp[9], m.kd[9] = cdr.POS_STOP_F, cdr.VEL_STOP_F, 0, 0
    m.motor_reserve[:] = np.arange(60).reshape(20, 3)
    m.sn, m.version, m.bandwidth, m.frame_reserve = (0x11223344, 0x55667788), (1, 2), 0xBEEF, 0x5A
    m.bms_off, m.bms_reserve = 0xA5, b"\x01\x02\x03"
    m.wireless_remote = bytes(range(40))
    m.led, m.fan, m.gpio, m.reserve = bytes(range(100, 112)), b"\x07\x08", 0x33, 0xDEADBEEF
    return m


def sample_lowstate() -> LowState:
    s = LowState.zeros()
    i = np.arange(20)
    s.sn, s.version, s.bandwidth = (7, 8), (9, 10), 0x1234
    s.imu.quaternion[:] = (0.9238795, 0.0, 0.0, 0.3826834)
    s.imu.gyroscope[:] = (0.1, -0.2, 0.3)
    s.imu.accelerometer[:] = (0.5, -0.25, 9.81)
    s.imu.rpy[:] = (0.01, 0.02, 0.785)
    s.imu.temperature = 41
    m = s.motor
    m.mode[:] = 0x0A
    m.mode[0], m.mode[19] = 0x0B, 0x0C
    m.q[:], m.dq[:], m.ddq[:], m.tau_est[:] = 0.01 * i, -0.02 * i, 0.5 * i, 1.5 * i - 3
    m.q_raw[:], m.dq_raw[:], m.ddq_raw[:] = 0.011 * i, -0.021 * i, 0.51 * i
    m.temperature[:] = 30 + i
    m.lost[:] = 1000 * i
    m.reserve[:] = np.arange(40).reshape(20, 2)
    b = s.bms
    b.version_high, b.version_low, b.status, b.soc, b.current, b.cycle = 1, 2, 3, 87, -1500, 321
    b.bq_ntc, b.mcu_ntc = (25, 26), (27, 28)
    b.cell_vol[:] = 3900 + np.arange(15)
    s.foot_force[:] = (100, -200, 300, -400)
    s.foot_force_est[:] = (1, 2, 3, 4)
    s.tick = 123456
    s.wireless_remote = bytes(range(40, 80))
    s.bit_flag, s.adc_reel, s.temperature_ntc1, s.temperature_ntc2 = 0x81, 1.25, 33, 34
    s.power_v, s.power_a = 48.5, 3.75
    s.fan_frequency[:] = (1000, 2000, 3000, 4000)
    s.reserve = 0xCAFEF00D
    return s


def assert_same(a, b, path="msg"):
    assert type(a) is type(b), path
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path
        np.testing.assert_array_equal(a, b, err_msg=path)
    else:
        assert a == b or (a != a and b != b), f"{path}: {a!r} != {b!r}"


# frozen from the messages above (checked against the independent packers below)
GOLDEN_LOWCMD = (
    "00010000feefff5a44332211887766550100000002000000efbe0a00000000bf00000080000000000000c8420000803f"
    "0000000001000000020000000a000000cdccccbe0ad723bc0000003f0000ca420000a03f030000000400000005000000"
    "0a0000009a9999be0ad7a3bc0000803f0000cc420000c03f0600000007000000080000000a000000cdcc4cbe8fc2f5bc"
    "0000c03f0000ce420000e03f090000000a0000000b0000000a000000cdccccbd0ad723bd000000400000d04200000040"
    "0c0000000d0000000e0000000a00000000000000cdcc4cbd000020400000d242000010400f0000001000000011000000"
    "0a000000cdcccc3d8fc275bd000040400000d442000020401200000013000000140000000a000000cdcc4c3e295c8fbd"
    "000060400000d642000030401500000016000000170000000a0000009a99993e0ad7a3bd000080400000d84200004040"
    "18000000190000001a0000000a000000b9d2ff4e00007a460000904000000000000000001b0000001c0000001d000000"
    "010000000000003fcdccccbd0000a0400000dc42000060401e0000001f00000020000000010000009a99193fae47e1bd"
    "0000b0400000de4200007040210000002200000023000000010000003333333f8fc2f5bd0000c0400000e04200008040"
    "24000000250000002600000001000000cdcc4c3fb81e05be0000d0400000e24200008840270000002800000029000000"
    "010000006666663f295c0fbe0000e0400000e442000090402a0000002b0000002c000000010000000000803f9a9919be"
    "0000f0400000e642000098402d0000002e0000002f00000001000000cdcc8c3f0ad723be000000410000e8420000a040"
    "300000003100000032000000010000009a99993f7b142ebe000008410000ea420000a840330000003400000035000000"
    "010000006666a63fec5138be000010410000ec420000b040360000003700000038000000010000003333b33f5c8f42be"
    "000018410000ee420000b840390000003a0000003b000000a5010203000102030405060708090a0b0c0d0e0f10111213"
    "1415161718191a1b1c1d1e1f20212223242526276465666768696a6b6c6d6e6f07083300efbeaddee583fc4e"
)
GOLDEN_LOWSTATE = (
    "00010000feefff000700000008000000090000000a000000341200005e836c3f000000000000000014efc33ecdcccc3d"
    "cdcc4cbe9a99993e0000003f000080bec3f51c410ad7233c0ad7a33cc3f5483f290b0000000000000000008000000000"
    "000040c00000000000000080000000001e0000000000000000000000010000000a0000000ad7233c0ad7a3bc0000003f"
    "0000c0bf5839343c3108acbc5c8f023f1f000000e803000002000000030000000a0000000ad7a33c0ad723bd0000803f"
    "000000005839b43c31082cbd5c8f823f20000000d007000004000000050000000a0000008fc2f53c8fc275bd0000c03f"
    "0000c03f022b073d250681bd0ad7c33f21000000b80b000006000000070000000a0000000ad7233d0ad7a3bd00000040"
    "000040405839343d3108acbd5c8f024022000000a00f000008000000090000000a000000cdcc4c3dcdccccbd00002040"
    "00009040ae47613d3d0ad7bd3333234023000000881300000a0000000b0000000a0000008fc2753d8fc2f5bd00004040"
    "0000c040022b873d250601be0ad7434024000000701700000c0000000d0000000a000000295c8f3d295c0fbe00006040"
    "0000f0402db29d3d2b8716bee17a644025000000581b00000e0000000f0000000a0000000ad7a33d0ad723be00008040"
    "000010415839b43d31082cbe5c8f824026000000401f000010000000110000000a000000ec51b83dec5138be00009040"
    "0000284183c0ca3d378941be48e19240270000002823000012000000130000000a000000cdcccc3dcdcc4cbe0000a040"
    "00004041ae47e13d3d0a57be3333a340280000001027000014000000150000000a000000ae47e13dae4761be0000b040"
    "00005841d9cef73d448b6cbe1f85b34029000000f82a000016000000170000000a0000008fc2f53d8fc275be0000c040"
    "00007041022b073e250681be0ad7c3402a000000e02e000018000000190000000a000000b81e053eb81e85be0000d040"
    "00008441986e123ea8c68bbef628d4402b000000c83200001a0000001b0000000a000000295c0f3e295c8fbe0000e040"
    "000090412db21d3e2b8796bee17ae4402c000000b03600001c0000001d0000000a0000009a99193e9a9999be0000f040"
    "00009c41c3f5283eae47a1becdccf4402d000000983a00001e0000001f0000000a0000000ad7233e0ad7a3be00000041"
    "0000a8415839343e3108acbe5c8f02412e000000803e000020000000210000000a0000007b142e3e7b14aebe00000841"
    "0000b441ee7c3f3eb4c8b6be52b80a412f0000006842000022000000230000000a000000ec51383eec51b8be00001041"
    "0000c04183c04a3e3789c1be48e11241300000005046000024000000250000000c0000005c8f423e5c8fc2be00001841"
    "0000cc411904563eba49ccbe3d0a1b4131000000384a000026000000270000000102035724faffff4101191a1b1c3c0f"
    "3d0f3e0f3f0f400f410f420f430f440f450f460f470f480f490f4a0f640038ff2c0170fe010002000300040040e20100"
    "28292a2b2c2d2e2f303132333435363738393a3b3c3d3e3f404142434445464748494a4b4c4d4e4f810000000000a03f"
    "212200000000424200007040e803d007b80ba00f0df0feca8eada35e"
)


# ------------------------------------------------------------------ round trips and layout
def test_lowcmd_round_trip():
    m = sample_lowcmd()
    wire = encode_lowcmd(m)
    assert len(wire) == LOWCMD_SIZE == 812
    back = decode_lowcmd(wire)
    m.crc = back.crc
    assert_same(back, m)
    assert encode_lowcmd(back) == wire


def test_lowstate_round_trip():
    s = sample_lowstate()
    wire = encode_lowstate(s)
    assert len(wire) == LOWSTATE_SIZE == 1180
    back = decode_lowstate(wire, check_crc=True)
    s.crc = back.crc
    assert_same(back, s)
    assert encode_lowstate(back) == wire


def test_encode_targets_is_a_full_encode_with_new_targets():
    m = sample_lowcmd()
    enc = LowCmdEncoder(m)
    targets = np.arange(100, dtype=np.float32).reshape(5, 20) * 0.5
    wire = enc.encode_targets(targets)
    m.q, m.dq, m.tau, m.kp, m.kd = targets
    assert wire == encode_lowcmd(m)
    assert decode_lowcmd(wire).sn == (0x11223344, 0x55667788)
    with pytest.raises(EncodeError, match="targets must be"):
        enc.encode_targets(np.zeros((5, 19)))


@settings(max_examples=100, deadline=None, database=None)
@given(st.binary(min_size=LOWSTATE_SIZE - 4, max_size=LOWSTATE_SIZE - 4), st.lists(st.integers(0, 19), min_size=1, max_size=20, unique=True))
def test_core_reader_agrees_with_full_decode(body, slots):
    wire = b"\x00\x01\x00\x00" + body
    full, core = decode_lowstate(wire), LowStateCoreReader(slots).read(wire)
    assert core.tick == full.tick and core.wireless_remote == full.wireless_remote
    expect = np.vstack((full.motor.q, full.motor.dq, full.motor.tau_est))[:, slots]
    assert core.motors.tobytes() == expect.tobytes()
    imu = np.concatenate((full.imu.quaternion, full.imu.gyroscope, full.imu.accelerometer))
    np.testing.assert_array_equal(np.array(core.imu, np.float32), imu)  # as floats: NaNs come back quiet


def test_core_reader_checks_like_decode():
    reader = LowStateCoreReader(range(20))
    wire = encode_lowstate(sample_lowstate())
    with pytest.raises(LengthError):
        reader.read(wire[:-4])
    with pytest.raises(HeaderError):
        reader.read(b"\x00\x02" + wire[2:])
    bad = bytearray(wire)
    bad[200] ^= 1
    assert reader.read(bytes(bad)).tick == 123456
    with pytest.raises(CrcError):
        reader.read(bytes(bad), check_crc=True)


def test_lowcmd_matches_independent_packer_and_offsets():
    m = sample_lowcmd()
    wire = encode_lowcmd(m)
    (crc,) = struct.unpack_from("<I", wire, 4 + 804)
    assert wire == pack_lowcmd_cdr(m, crc)
    body = wire[4:]
    assert body[0:2] == b"\xfe\xef" and body[2] == 0xFF and body[3] == 0x5A
    assert struct.unpack_from("<2I2IH", body, 4) == (0x11223344, 0x55667788, 1, 2, 0xBEEF)
    assert body[22] == 0x0A and body[23] == 0  # motor 0 mode, then its pad byte
    for i in range(20):
        mode_at = 22 if i == 0 else 20 + 36 * i
        assert body[mode_at] == (0x0A if i < 10 else 0x01)
        q, dq, tau, kp, kd = struct.unpack_from("<5f", body, 24 + 36 * i)
        assert (q, dq, tau, kp, kd) == (m.q[i], m.dq[i], m.tau[i], m.kp[i], m.kd[i])
        assert struct.unpack_from("<3I", body, 44 + 36 * i) == tuple(m.motor_reserve[i])
    assert struct.unpack_from("<2f", body, 24 + 36 * 9) == (np.float32(2.146e9), 16000.0)  # idle slot
    assert body[740] == 0xA5 and body[741:744] == b"\x01\x02\x03"
    assert body[744:784] == bytes(range(40)) and body[784:796] == bytes(range(100, 112))
    assert body[796:798] == b"\x07\x08" and body[798] == 0x33
    assert struct.unpack_from("<I", body, 800) == (0xDEADBEEF,)


def test_lowstate_matches_independent_packer_and_offsets():
    s = sample_lowstate()
    wire = encode_lowstate(s)
    (crc,) = struct.unpack_from("<I", wire, 4 + 1172)
    assert wire == pack_lowstate_cdr(s, crc)
    body = wire[4:]
    assert struct.unpack_from("<4f", body, 24) == tuple(s.imu.quaternion)
    assert struct.unpack_from("<3f", body, 40) == tuple(s.imu.gyroscope)
    assert struct.unpack_from("<3f", body, 52) == tuple(s.imu.accelerometer)
    assert struct.unpack_from("<3f", body, 64) == tuple(s.imu.rpy)
    assert body[76] == 41 and body[77] == 0x0B and body[76 + 48 * 19] == 0x0C
    for i in range(20):
        assert struct.unpack_from("<7f", body, 80 + 48 * i) == (
            s.motor.q[i], s.motor.dq[i], s.motor.ddq[i], s.motor.tau_est[i], s.motor.q_raw[i], s.motor.dq_raw[i], s.motor.ddq_raw[i],
        )
        assert body[108 + 48 * i] == 30 + i
        assert struct.unpack_from("<3I", body, 112 + 48 * i) == (1000 * i, 2 * i, 2 * i + 1)
    assert body[1036:1040] == bytes((1, 2, 3, 87)) and struct.unpack_from("<iH", body, 1040) == (-1500, 321)
    assert struct.unpack_from("<4h4h", body, 1080) == (100, -200, 300, -400, 1, 2, 3, 4)
    assert struct.unpack_from("<I", body, 1096) == (123456,)
    assert body[1100:1140] == bytes(range(40, 80)) and body[1140] == 0x81
    assert struct.unpack_from("<f", body, 1144) == (1.25,) and body[1148:1150] == bytes((33, 34))
    assert struct.unpack_from("<2f4HI", body, 1152) == (48.5, 3.75, 1000, 2000, 3000, 4000, 0xCAFEF00D)


def test_golden_bytes():
    assert encode_lowcmd(sample_lowcmd()).hex() == GOLDEN_LOWCMD
    assert encode_lowstate(sample_lowstate()).hex() == GOLDEN_LOWSTATE


# ------------------------------------------------------------------ CRC
def test_crc_check_value():
    assert crc32_mpeg2(b"123456789") == 0x0376E6E7 == crc_mpeg2_bitwise(b"123456789")


@settings(max_examples=200, deadline=None, database=None)
@given(st.binary(max_size=64))
def test_crc_mpeg2_matches_bitwise(data):
    assert crc32_mpeg2(data) == crc_mpeg2_bitwise(data)


@native_le
def test_lowcmd_crc_over_c_struct():
    m = sample_lowcmd()
    c = pack_lowcmd_c(m)
    assert len(c) == 812
    wire = encode_lowcmd(m)
    assert c[28:808] == wire[4 + 24 : 4 + 804]  # from motor 0's q on, C = CDR + 4
    expected = crc_bitwise(words_le(c, 202))
    assert struct.unpack_from("<I", wire, 808) == (expected,) and lowcmd_crc(wire) == expected


@native_le
def test_lowstate_crc_over_c_struct():
    s = sample_lowstate()
    c = pack_lowstate_c(s)
    assert len(c) == 1180
    wire = encode_lowstate(s)
    assert c[84:1176] == wire[4 + 80 : 4 + 1172]
    expected = crc_bitwise(words_le(c, 294))
    assert struct.unpack_from("<I", wire, 4 + 1172) == (expected,) and lowstate_crc(wire) == expected


@settings(max_examples=25, deadline=None, database=None)
@given(st.binary(min_size=LOWCMD_SIZE - 4, max_size=LOWCMD_SIZE - 4))
def test_lowcmd_crc_matches_bitwise_on_random_bodies(body):
    wire = b"\x00\x01\x00\x00" + body
    c = body[:22] + b"\0\0" + body[22:23] + b"\0\0\0" + body[24:]
    assert lowcmd_crc(wire) == crc_bitwise(words_le(c, 202))


# ------------------------------------------------------------------ bad input
def test_encapsulation_cdr2_accepted():
    wire = encode_lowstate(sample_lowstate())
    assert decode_lowstate(b"\x00\x07\x00\x00" + wire[4:]).tick == 123456


@pytest.mark.parametrize("decode, size, name", [(decode_lowcmd, LOWCMD_SIZE, "LowCmd_"), (decode_lowstate, LOWSTATE_SIZE, "LowState_")])
def test_malformed(decode, size, name):
    wire = encode_lowcmd(sample_lowcmd()) if size == LOWCMD_SIZE else encode_lowstate(sample_lowstate())
    with pytest.raises(LengthError, match=f"{name}: length {size - 1} bytes, expected {size} \\(truncated\\)") as e:
        decode(wire[:-1])
    assert e.value.reason == "truncated" and e.value.field == "length" and e.value.value == size - 1
    with pytest.raises(LengthError, match="oversize") as e:
        decode(wire + b"\0")
    assert e.value.reason == "oversize"
    with pytest.raises(HeaderError, match="encapsulation header 00 00 00 00 unknown") as e:
        decode(b"\x00\x00\x00\x00" + wire[4:])
    assert e.value.reason == "header" and isinstance(e.value, ValueError)
    with pytest.raises(LengthError):
        decode(b"")
    with pytest.raises(DecodeError, match="type str"):
        decode("not bytes")


def test_bad_crc():
    wire = bytearray(encode_lowcmd(sample_lowcmd()))
    wire[4 + 24] ^= 0x01  # lowest mantissa bit of motor 0's q
    with pytest.raises(CrcError, match=r"LowCmd_: field crc 0x[0-9a-f]{8}, computed 0x[0-9a-f]{8}") as e:
        decode_lowcmd(bytes(wire))
    assert e.value.reason == "crc" and e.value.field == "crc"
    assert decode_lowcmd(bytes(wire), check_crc=False).q[0] != np.float32(-0.5)
    state = bytearray(encode_lowstate(sample_lowstate()))
    state[4 + 1096] ^= 0x01
    assert decode_lowstate(bytes(state)).tick == 123457  # unchecked by default
    with pytest.raises(CrcError):
        decode_lowstate(bytes(state), check_crc=True)


def test_encode_refuses_bad_fields():
    m = sample_lowcmd()
    m.wireless_remote = bytes(39)
    with pytest.raises(EncodeError, match="wireless_remote must be 40 bytes"):
        encode_lowcmd(m)
    m = sample_lowcmd()
    m.q = np.zeros(19)
    with pytest.raises(EncodeError, match="LowCmd_: cannot encode"):
        encode_lowcmd(m)
    m = sample_lowcmd()
    m.level_flag = 256
    with pytest.raises(EncodeError):
        encode_lowcmd(m)


# ------------------------------------------------------------------ fuzz
def _only_codec_errors(fn, data):
    try:
        fn(data)
    except CodecError:
        pass


@settings(max_examples=300, deadline=None, database=None)
@given(st.binary(max_size=1300))
def test_fuzz_arbitrary_bytes(data):
    for fn in (decode_lowcmd, decode_lowstate, lambda d: decode_lowstate(d, check_crc=True)):
        _only_codec_errors(fn, data)


@settings(max_examples=100, deadline=None, database=None)
@given(st.sampled_from([b"\x00\x01", b"\x00\x07"]), st.binary(min_size=2, max_size=2), st.binary(min_size=LOWSTATE_SIZE - 4, max_size=LOWSTATE_SIZE - 4))
def test_fuzz_well_framed_lowstate_always_decodes(encap, options, body):
    s = decode_lowstate(encap + options + body)
    assert s.motor.q.shape == (20,) and s.motor.q.dtype == np.float32
    again = decode_lowstate(encode_lowstate(s, fill_crc=False))
    assert again.tick == s.tick and again.wireless_remote == s.wireless_remote


@settings(max_examples=100, deadline=None, database=None)
@given(st.binary(min_size=LOWCMD_SIZE - 4, max_size=LOWCMD_SIZE - 4))
def test_fuzz_well_framed_lowcmd(body):
    wire = b"\x00\x01\x00\x00" + body
    _only_codec_errors(decode_lowcmd, wire)  # almost always a CRC error
    m = decode_lowcmd(wire, check_crc=False)
    assert decode_lowcmd(encode_lowcmd(m)).kd.tobytes() == m.kd.tobytes()


finite32 = st.floats(width=32, allow_nan=False)


@settings(max_examples=50, deadline=None, database=None)
@given(st.lists(finite32, min_size=100, max_size=100), st.lists(st.integers(0, 255), min_size=20, max_size=20), st.integers(0, 2**32 - 1))
def test_fuzz_lowcmd_round_trip(floats, modes, sn):
    m = LowCmd()
    m.q[:], m.dq[:], m.tau[:], m.kp[:], m.kd[:] = np.array(floats, np.float32).reshape(5, 20)
    m.mode[:] = modes
    m.sn = (sn, 0)
    back = decode_lowcmd(encode_lowcmd(m))
    m.crc = back.crc
    assert_same(back, m)
