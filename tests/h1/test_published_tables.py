"""H1 against Unitree's published figures, each written out here on its own (shared/facts/unitree-h1.md),
not taken from pimd: the motor index table (the driver, its config and the emulator face share one
table, so a swapped slot would pass every other test), checked in the config and through the wire
both ways; and LowState_'s CRC over the C struct (declared with ctypes field by field, so the C
compiler's layout rules place it), with Unitree's crc32_core written from the published algorithm,
which is why the driver checks it by default."""
from __future__ import annotations

import ctypes
import struct
import sys

import numpy as np
import pytest

from pimd.drivers.base import JointCommand
from pimd.drivers.h1.cdr import lowstate_crc
from pimd.drivers.h1.driver import H1_MOTOR_SLOTS, H1ZenohConfig, make_driver

# The facts' "Motor index map (LowCmd/LowState arrays)", as printed there.
PUBLISHED_INDEX = {
    0: "right hip roll", 1: "right hip pitch", 2: "right knee", 3: "left hip roll", 4: "left hip pitch",
    5: "left knee", 6: "torso", 7: "left hip yaw", 8: "right hip yaw", 9: None, 10: "left ankle", 11: "right ankle",
    12: "right shoulder pitch", 13: "right shoulder roll", 14: "right shoulder yaw", 15: "right elbow",
    16: "left shoulder pitch", 17: "left shoulder roll", 18: "left shoulder yaw", 19: "left elbow",
}


def urdf_name(published: str | None) -> str | None:
    """The URDF joint of a published entry ('torso (waist yaw)' is the URDF's torso_joint)."""
    return None if published is None else published.replace(" ", "_") + "_joint"


EXPECTED_SLOTS = tuple(urdf_name(PUBLISHED_INDEX[i]) for i in range(20))

native_le = pytest.mark.skipif(sys.byteorder != "little", reason="the C struct's words are read little-endian")


def crc32_core(words) -> int:
    """Unitree's crc32_core from the facts: init 0xFFFFFFFF, poly 0x04C11DB7, each word MSB first."""
    crc, poly = 0xFFFFFFFF, 0x04C11DB7
    for word in words:
        bit = 1 << 31
        for _ in range(32):
            crc = ((crc << 1) ^ poly) & 0xFFFFFFFF if crc & 0x80000000 else (crc << 1) & 0xFFFFFFFF
            if word & bit:
                crc ^= poly
            bit >>= 1
    return crc


# LowState_ as a C struct, its fields in the facts' order and types.
class IMUState(ctypes.Structure):
    _fields_ = [("quaternion", ctypes.c_float * 4), ("gyroscope", ctypes.c_float * 3),
                ("accelerometer", ctypes.c_float * 3), ("rpy", ctypes.c_float * 3), ("temperature", ctypes.c_uint8)]


class MotorState(ctypes.Structure):
    _fields_ = [("mode", ctypes.c_uint8), ("q", ctypes.c_float), ("dq", ctypes.c_float), ("ddq", ctypes.c_float),
                ("tau_est", ctypes.c_float), ("q_raw", ctypes.c_float), ("dq_raw", ctypes.c_float),
                ("ddq_raw", ctypes.c_float), ("temperature", ctypes.c_uint8), ("lost", ctypes.c_uint32),
                ("reserve", ctypes.c_uint32 * 2)]


class BmsState(ctypes.Structure):
    _fields_ = [("version_high", ctypes.c_uint8), ("version_low", ctypes.c_uint8), ("status", ctypes.c_uint8),
                ("soc", ctypes.c_uint8), ("current", ctypes.c_int32), ("cycle", ctypes.c_uint16),
                ("bq_ntc", ctypes.c_uint8 * 2), ("mcu_ntc", ctypes.c_uint8 * 2), ("cell_vol", ctypes.c_uint16 * 15)]


class LowStateC(ctypes.Structure):
    _fields_ = [("head", ctypes.c_uint8 * 2), ("level_flag", ctypes.c_uint8), ("frame_reserve", ctypes.c_uint8),
                ("sn", ctypes.c_uint32 * 2), ("version", ctypes.c_uint32 * 2), ("bandwidth", ctypes.c_uint16),
                ("imu_state", IMUState), ("motor_state", MotorState * 20), ("bms_state", BmsState),
                ("foot_force", ctypes.c_int16 * 4), ("foot_force_est", ctypes.c_int16 * 4), ("tick", ctypes.c_uint32),
                ("wireless_remote", ctypes.c_uint8 * 40), ("bit_flag", ctypes.c_uint8), ("adc_reel", ctypes.c_float),
                ("temperature_ntc1", ctypes.c_uint8), ("temperature_ntc2", ctypes.c_uint8), ("power_v", ctypes.c_float),
                ("power_a", ctypes.c_float), ("fan_frequency", ctypes.c_uint16 * 4), ("reserve", ctypes.c_uint32),
                ("crc", ctypes.c_uint32)]


def sample(rng) -> dict:
    """Field values of one LowState_: random where the driver does not judge them."""
    return {
        "sn": rng.integers(0, 2**32, 2), "version": rng.integers(0, 2**32, 2), "bandwidth": int(rng.integers(0, 2**16)),
        "quat": (1.0, 0.0, 0.0, 0.0), "gyro": rng.normal(size=3) * 0.1, "acc": (0.1, -0.2, 9.8), "rpy": rng.normal(size=3),
        "imu_temp": int(rng.integers(0, 256)), "mode": rng.integers(0, 256, 20),
        "motor": rng.normal(size=(20, 7)) * 0.3, "motor_temp": rng.integers(0, 256, 20), "lost": rng.integers(0, 2**32, 20),
        "motor_reserve": rng.integers(0, 2**32, (20, 2)), "bms": (3, 4, 5, 90, -1234, 77, (1, 2), (3, 4)),
        "cells": rng.integers(0, 2**16, 15), "feet": rng.integers(-2**15, 2**15, 8), "tick": int(rng.integers(1, 2**32)),
        "remote": rng.integers(0, 256, 40), "bit_flag": 7, "adc_reel": 1.5, "ntc": (30, 31), "power": (48.5, 3.25),
        "fans": rng.integers(0, 2**16, 4), "reserve": int(rng.integers(0, 2**32)),
    }


def c_struct(v: dict) -> LowStateC:
    s = LowStateC()
    s.head[:] = (0xFE, 0xEF)
    s.level_flag = 0xFF
    s.sn[:], s.version[:], s.bandwidth = [int(x) for x in v["sn"]], [int(x) for x in v["version"]], v["bandwidth"]
    imu = s.imu_state
    imu.quaternion[:], imu.gyroscope[:], imu.accelerometer[:], imu.rpy[:] = v["quat"], list(v["gyro"]), v["acc"], list(v["rpy"])
    imu.temperature = v["imu_temp"]
    for i in range(20):
        m = s.motor_state[i]
        m.mode = int(v["mode"][i])
        m.q, m.dq, m.ddq, m.tau_est, m.q_raw, m.dq_raw, m.ddq_raw = (float(x) for x in v["motor"][i])
        m.temperature, m.lost = int(v["motor_temp"][i]), int(v["lost"][i])
        m.reserve[:] = [int(x) for x in v["motor_reserve"][i]]
    b = s.bms_state
    b.version_high, b.version_low, b.status, b.soc, b.current, b.cycle, bq, mcu = v["bms"]
    b.bq_ntc[:], b.mcu_ntc[:], b.cell_vol[:] = bq, mcu, [int(x) for x in v["cells"]]
    s.foot_force[:], s.foot_force_est[:] = [int(x) for x in v["feet"][:4]], [int(x) for x in v["feet"][4:]]
    s.tick, s.wireless_remote[:], s.bit_flag, s.adc_reel = v["tick"], [int(x) for x in v["remote"]], v["bit_flag"], v["adc_reel"]
    s.temperature_ntc1, s.temperature_ntc2 = v["ntc"]
    s.power_v, s.power_a = v["power"]
    s.fan_frequency[:], s.reserve = [int(x) for x in v["fans"]], v["reserve"]
    return s


def cdr_wire(v: dict, crc: int) -> bytes:
    """The same values at the facts' CDR body offsets, behind the encapsulation header."""
    body = bytearray(1176)
    struct.pack_into("<2BBB2I2IH", body, 0, 0xFE, 0xEF, 0xFF, 0, *map(int, v["sn"]), *map(int, v["version"]), v["bandwidth"])
    struct.pack_into("<4f3f3f3fB", body, 24, *v["quat"], *v["gyro"], *v["acc"], *v["rpy"], v["imu_temp"])
    for i in range(20):
        struct.pack_into("<B", body, 77 if i == 0 else 76 + 48 * i, int(v["mode"][i]))
        struct.pack_into("<7f", body, 80 + 48 * i, *v["motor"][i])
        struct.pack_into("<B", body, 108 + 48 * i, int(v["motor_temp"][i]))
        struct.pack_into("<I2I", body, 112 + 48 * i, int(v["lost"][i]), *map(int, v["motor_reserve"][i]))
    vh, vl, st, soc, cur, cyc, bq, mcu = v["bms"]
    struct.pack_into("<4BiH2B2B15H", body, 1036, vh, vl, st, soc, cur, cyc, *bq, *mcu, *map(int, v["cells"]))
    struct.pack_into("<8h", body, 1080, *map(int, v["feet"]))
    struct.pack_into("<I", body, 1096, v["tick"])
    body[1100:1140] = bytes(int(x) for x in v["remote"])
    struct.pack_into("<B", body, 1140, v["bit_flag"])
    struct.pack_into("<f", body, 1144, v["adc_reel"])
    struct.pack_into("<2B", body, 1148, *v["ntc"])
    struct.pack_into("<2f", body, 1152, *v["power"])
    struct.pack_into("<4H", body, 1160, *map(int, v["fans"]))
    struct.pack_into("<II", body, 1168, v["reserve"], crc)
    return b"\x00\x01\x00\x00" + bytes(body)


def c_crc(s: LowStateC) -> int:
    raw = bytes(s)
    n = len(raw) // 4 - 1  # every word but the crc itself
    return crc32_core(struct.unpack(f"<{n}I", raw[:4 * n]))


# -- the motor index table ---------------------------------------------------------------------

def test_the_config_and_the_drivers_default_are_the_published_table(h1_robot):
    assert h1_robot.hardware_joints == EXPECTED_SLOTS
    assert H1_MOTOR_SLOTS == EXPECTED_SLOTS


@native_le
def test_state_arrives_at_the_joint_of_its_published_slot(h1_robot):
    """A LowState_ built here, slot i holding q = 0.01 (i + 1): each joint reads its slot's value."""
    v = sample(np.random.default_rng(1))
    v["motor"][:, 0] = 0.01 * (np.arange(20) + 1)
    v["motor"][6, 1] = 0.0  # the waist at rest: the IMU's move to the pelvis stays simple
    d = make_driver(h1_robot)
    d.ingest_lowstate(cdr_wire(v, c_crc(c_struct(v))), 0.0)
    s = d.read()
    assert s is not None and sum(d.stats()["rejected"].values()) == 0
    for slot, joint in enumerate(EXPECTED_SLOTS):
        if joint is not None:
            assert s.q[d.joint_names.index(joint)] == pytest.approx(0.01 * (slot + 1), abs=1e-7), (slot, joint)


def test_commands_leave_in_the_published_slots(h1_robot, fake_h1):
    """kp = 10 + slot for each joint, sent over zenoh: each slot of the LowCmd_ read back at the
    facts' offsets (kp at body 36 + 36 i) carries its own joint's; slot 9 stays idle."""
    import time

    fake = fake_h1()
    d = make_driver(h1_robot, fake.endpoints())
    d.start()
    try:
        names = d.joint_names
        kp = np.array([10.0 + EXPECTED_SLOTS.index(j) for j in names])
        cmd = JointCommand(q=np.zeros(len(names)), dq=np.zeros(len(names)), kp=kp, kd=np.ones(len(names)),
                           tau_ff=np.zeros(len(names)))
        end = time.monotonic() + 10
        while time.monotonic() < end:
            d.write(cmd)
            sent = [p for _, p in fake.commands() if struct.unpack_from("<f", p, 4 + 36 + 36 * 0)[0] == 10.0]
            if sent:
                break
            time.sleep(0.01)
        assert sent, "no LowCmd_ with the test's gains arrived"
        wire = sent[-1]
        for slot, joint in enumerate(EXPECTED_SLOTS):
            (kp_slot,) = struct.unpack_from("<f", wire, 4 + 36 + 36 * slot)
            (q_slot,) = struct.unpack_from("<f", wire, 4 + 24 + 36 * slot)
            if joint is None:
                assert kp_slot == 0.0 and q_slot == pytest.approx(2.146e9), slot
            else:
                assert kp_slot == 10.0 + slot, (slot, joint)
    finally:
        d.stop()


# -- LowState_'s CRC ---------------------------------------------------------------------------

def test_the_c_struct_is_the_sdks_1180_bytes():
    assert ctypes.sizeof(IMUState) == 56 and ctypes.sizeof(MotorState) == 48 and ctypes.sizeof(BmsState) == 44
    assert ctypes.sizeof(LowStateC) == 1180 and LowStateC.crc.offset == 1176
    assert (LowStateC.imu_state.offset, LowStateC.motor_state.offset, LowStateC.bms_state.offset) == (24, 80, 1040)


def crc32_mpeg2_bytes(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for byte in data:
        for k in range(7, -1, -1):
            top = bool(crc & 0x80000000) ^ bool(byte >> k & 1)
            crc = ((crc << 1) ^ 0x04C11DB7 if top else crc << 1) & 0xFFFFFFFF
    return crc


def test_the_tests_crc_is_the_published_one():
    """The facts: crc32_core over words is CRC-32/MPEG-2 over the words written big endian, whose
    check value over "123456789" is 0x0376E6E7."""
    assert crc32_mpeg2_bytes(b"123456789") == 0x0376E6E7
    words = np.random.default_rng(3).integers(0, 2**32, 50)
    assert crc32_core(words.tolist()) == crc32_mpeg2_bytes(struct.pack(">50I", *words.tolist()))


@native_le
@pytest.mark.parametrize("seed", range(5))
def test_lowstate_crc_equals_the_c_structs(seed):
    v = sample(np.random.default_rng(100 + seed))
    expected = c_crc(c_struct(v))
    wire = cdr_wire(v, expected)
    assert lowstate_crc(wire) == expected


@native_le
def test_the_driver_checks_lowstate_crc_by_default(h1_robot):
    assert H1ZenohConfig().check_state_crc
    v = sample(np.random.default_rng(7))
    good = cdr_wire(v, c_crc(c_struct(v)))
    bad = bytearray(good)
    bad[4 + 1100] ^= 0x01  # one bit of the wireless remote: nothing the driver judges but the CRC
    d = make_driver(h1_robot)
    d.ingest_lowstate(bytes(bad), 0.0)
    assert d.read() is None
    d.ingest_lowstate(good, 0.0)
    assert d.read() is not None
    assert d.stats()["rejected"]["crc"] == 1 and d.stats()["accepted"] == 1
