"""The emulated FSA actuator knows only its firmware's commands (facts, fourier-gr1.md: GR-1
ships with v1, position / velocity / current; v2 adds the PD mode 0x09 / 0x0E / 0xA1 and the
0x1D read). Requests hand-built with struct, answered over real UDP on loopback."""
from __future__ import annotations

import socket
import struct

import numpy as np
import pytest

from pimd.drivers.base import ImuState, RobotState
from pimd.drivers.gr1.fsa_face import FsaFace
from pimd.robot_config import load_robot_config


@pytest.fixture
def served():
    faces = []

    def make(firmware: str):
        robot = load_robot_config("gr1")
        face = FsaFace(robot, firmware=firmware)
        endpoints = face.open()
        n = len(robot.joint_names)
        face.publish(RobotState(stamp=0.0, q=np.full(n, 0.1), dq=np.zeros(n), tau=np.zeros(n),
                                imu=ImuState(quat=np.array([1.0, 0, 0, 0]), gyro=np.zeros(3), acc=np.array([0, 0, 9.81]))))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(5.0)  # bounds a lost reply; no answer is told apart by order, not by waiting
        faces.append((face, sock))
        first = endpoints["actuators"][robot.joint_names[0]]
        return face, sock, (first["ip"], first["port"])

    yield make
    for face, sock in faces:
        sock.close()
        face.close()


def _answer(sock: socket.socket, addr, request: bytes) -> bytes:
    sock.sendto(request, addr)
    return sock.recvfrom(256)[0]


@pytest.mark.parametrize("firmware", ["v1", "v2"])
def test_the_pvct_read_is_answered_by_v2_only(served, firmware):
    """An actuator serves its requests in order: the first reply after a 0x1D then a 0x1A is
    the 0x1D's on v2, the 0x1A's on v1 (which has no 0x1D)."""
    face, sock, addr = served(firmware)
    sock.sendto(b"\x1d", addr)
    first = _answer(sock, addr, b"\x1a")
    if firmware == "v2":
        assert len(first) == 17 and first[0] == 0x1D
        first = sock.recvfrom(256)[0]
    assert len(first) == 13 and first[0] == 0x1A, first.hex()
    assert face.counts["rejected"] == (firmware == "v1")


@pytest.mark.parametrize("firmware", ["v1", "v2"])
def test_pd_mode_holds_on_v2_only(served, firmware):
    """A driver set to v2 talking to a v1 robot gets no torque from PD mode: the emulated v1
    actuator took the PD mode and held the joint, so the mismatch never showed."""
    face, sock, addr = served(firmware)
    for req in (b"\x01", b"\x09", struct.pack(">Bff", 0xA1, 100.0, 5.0), struct.pack(">Bf", 0x0E, 10.0)):
        sock.sendto(req, addr)
    assert _answer(sock, addr, b"\x1a")[0] == 0x1A  # served in order: the requests above are in
    cmd = face.poll()
    assert cmd is not None
    assert (cmd.kp[0] > 0) == (firmware == "v2"), cmd.kp[0]
