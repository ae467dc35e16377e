"""What the two GR-1 emulator faces share: the emulated robot seen from its motors.

pimd-emulate runs the closed-chain ankle model (``ankles="motor"``): its cranks are the actuated
joints, so its state and commands are in motor space at the ankle slots, like the robot's, and
pass through. With the serial-ankle model (``ankles="joint"``: tests, benches) the ankle slots
are joint space and are mapped here (inverse, J, J^-T one way; forward and the diagonal of
J^T K J the other), so that the driver's own mapping runs either way.
"""
from __future__ import annotations

import math
import threading
from typing import Literal

import numpy as np

from pimd.drivers.base import JointCommand, RobotState
from pimd.drivers.emulator import Emulator
from pimd.drivers.wire_emulator import WireFace
from pimd.drivers.gr1.ankle import AnkleGeometry
from pimd.drivers.gr1.closed_chain import closed_chain_emulator
from pimd.drivers.gr1.hipnuc_face import HipnucPty
from pimd.drivers.gr1.imu import ImuServer
from pimd.drivers.gr1.motor_space import MotorSpace
from pimd.terrain import Terrain

AnkleSpace = Literal["joint", "motor"]
ImuKind = Literal["udp", "hipnuc"]  # pimd-emulate --imu: the UDP link, or HiPNUC frames on a serial pty


def make_imu_face(kind: ImuKind, ip: str = "127.0.0.1") -> ImuServer | HipnucPty:
    """The emulated IMU's end for a face: an ImuServer (the face serves it from its own
    thread), or a HipnucPty (a thread of its own, from ``start``)."""
    return HipnucPty() if kind == "hipnuc" else ImuServer(ip)


def tilt(quat: np.ndarray) -> float:
    """Angle between the base z axis and the vertical, from a (w, x, y, z) orientation."""
    w, x, y, z = (float(v) for v in quat)
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


class EmulatedMotors:
    def __init__(self, robot, ankles: AnkleSpace = "joint"):
        self.robot = robot
        self.joints = robot.joint_names
        self.n = len(self.joints)
        self.ankles = ankles
        self.space = MotorSpace(self.joints, AnkleGeometry.for_variant(robot.variant or "T1"))
        self.lock = threading.Lock()
        self.q = np.zeros(self.n)
        self.dq = np.zeros(self.n)
        self.tau = np.zeros(self.n)
        self.max_tilt_controlled = 0.0  # while any motor holds a position (kp > 0)
        self.controlled = False

    def set_state(self, state: RobotState) -> None:
        if self.ankles == "joint":
            q, dq, tau = self.space.state_to_motors(state.q, state.dq, state.tau)[:3]
        else:
            q, dq, tau = state.q, state.dq, state.tau
        with self.lock:
            self.q, self.dq, self.tau = q, dq, tau
            if self.controlled:
                self.max_tilt_controlled = max(self.max_tilt_controlled, tilt(state.imu.quat))

    def make_emulator(self, terrain: Terrain) -> Emulator:
        """The MuJoCo robot whose state this side expects: closed-chain ankles for "motor"."""
        if self.ankles == "motor":
            return closed_chain_emulator(self.robot, terrain)
        return Emulator(self.robot, terrain)

    def joint_command(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray, tau: np.ndarray) -> JointCommand:
        """Motor-space PD targets -> what the emulator applies."""
        self.controlled = bool((kp > 0).any())
        if self.ankles == "joint":
            q, dq, kp, kd, tau, _ = self.space.command_from_motors(q, dq, kp, kd, tau)
        return JointCommand(q=q, dq=dq, kp=kp, kd=kd, tau_ff=tau)


class MotorFace(WireFace):
    """What the GR-1 faces share: the emulated motors (`self.motors`) and IMU link (`self.imu`)."""

    motors: EmulatedMotors

    def make_emulator(self, terrain: Terrain) -> Emulator:
        return self.motors.make_emulator(terrain)

    def publish(self, state: RobotState) -> None:
        self.motors.set_state(state)
        self.imu.set(state.imu)
