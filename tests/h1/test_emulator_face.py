"""The H1 wire face of pimd-emulate against the real H1Driver, over zenoh on loopback."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from pimd.drivers.base import ImuState, JointCommand, RobotState
from pimd.drivers.h1.cdr import LowCmd, encode_lowcmd
from pimd.drivers.h1.driver import make_driver
from pimd.drivers.h1.emulator_face import H1ZenohFace
from pimd.drivers.h1.remote import BUTTONS, ModeRequest, RemoteState
from pimd.robot_config import load_robot_config

WAIT_S = 5.0


def wait_for(pred, step=None, timeout=WAIT_S):
    end = time.monotonic() + timeout
    while True:
        if step is not None:
            step()
        value = pred()
        if value or time.monotonic() > end:
            return value
        time.sleep(0.005)


@pytest.fixture
def pair():
    robot = load_robot_config("h1")
    face = H1ZenohFace(robot, key_prefix="emu/")
    endpoints = face.open()
    driver = make_driver(robot, {"robot": "h1", "transport": "zenoh", **endpoints, "stop_damping_s": 0.0})
    driver.start()
    yield face, driver
    driver.stop()
    face.close()


def robot_state(n: int, waist: float) -> RobotState:
    rng = np.random.default_rng(3)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    q = rng.uniform(-1, 1, n)
    q[6] = waist  # torso_joint in hardware order
    return RobotState(stamp=0.0, q=q, dq=rng.uniform(-2, 2, n), tau=rng.uniform(-50, 50, n),
                      imu=ImuState(quat=quat, gyro=rng.normal(size=3), acc=rng.normal(size=3) + (0, 0, 9.81)))


def test_state_round_trip_through_the_torso_imu(pair):
    face, driver = pair
    sent = robot_state(len(driver.joint_names), waist=0.8)
    got = wait_for(driver.read, step=lambda: face.publish(sent))
    assert got is not None and got.seq >= 1
    for name in ("q", "dq", "tau"):
        np.testing.assert_allclose(getattr(got, name), getattr(sent, name), rtol=1e-6, atol=1e-5)
    assert abs(float(np.dot(got.imu.quat, sent.imu.quat))) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(got.imu.gyro, sent.imu.gyro, atol=1e-5)
    np.testing.assert_allclose(got.imu.acc, sent.imu.acc, atol=1e-5)
    torso = driver.lowstate().imu  # what the real IMU would report: yawed by the waist
    w, x, y, z = (float(v) for v in torso.quaternion)
    yaw_t = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    assert float(torso.rpy[2]) == pytest.approx(yaw_t, abs=1e-5)


def test_command_reaches_the_face_by_name(pair):
    face, driver = pair
    n = len(driver.joint_names)
    cmd = JointCommand(q=np.linspace(-1, 1, n), dq=np.full(n, 0.5), kp=np.arange(n) + 10.0, kd=np.full(n, 2.0), tau_ff=np.ones(n))
    got = wait_for(face.poll, step=lambda: driver.write(cmd))
    assert got is not None
    for name in ("q", "dq", "kp", "kd", "tau_ff"):
        np.testing.assert_allclose(getattr(got, name), getattr(cmd, name), rtol=1e-6)
    assert face.stats()["lowcmd_applied"] >= 1


def test_face_drops_bad_crc_and_honours_stop_values(pair):
    face, driver = pair
    pub = driver._session.declare_publisher("emu/rt/lowcmd")
    idle = LowCmd.idle()
    idle.mode[:] = 0x0A
    idle.mode[0] = 0  # right hip roll unpowered
    idle.kp[:], idle.kd[:] = 50.0, 3.0
    idle.q[1] = 0.3  # right hip pitch: a real position target
    good = encode_lowcmd(idle)
    bad = bytearray(good)
    bad[100] ^= 1
    pub.put(bytes(bad))
    assert wait_for(lambda: face.stats()["lowcmd_received"] >= 1)
    assert face.poll() is None and face.stats()["lowcmd_rejected"]["crc"] == 1 and "crc" in face.last_error
    got = wait_for(face.poll, step=lambda: pub.put(good))
    assert got.kp[0] == 0 and got.kd[0] == 0  # mode 0
    assert got.kp[1] == 50.0 and got.q[1] == pytest.approx(0.3)
    assert (got.kp[2:] == 0).all() and (got.kd == 0).all()  # PosStopF / VelStopF switch the loops off


def test_remote_buttons_reach_the_driver(pair):
    face, driver = pair
    state = robot_state(len(driver.joint_names), waist=0.0)
    wait_for(driver.read, step=lambda: face.publish(state))
    face.set_remote(RemoteState(buttons=1 << BUTTONS["start"], ly=1.0))
    assert wait_for(driver.poll_mode_request, step=lambda: face.publish(state)) is ModeRequest.STAND
    assert driver.remote().ly == 1.0
