"""Scripted GR-1 actuators for driver tests: the FSA face with faults injected per actuator (a
real UDP server on loopback), and MIT-mode motors on python-can virtual buses."""
from __future__ import annotations

import collections
import itertools
import socket
import struct
import threading

import can
import numpy as np
import pytest

from pimd.drivers.base import ImuState, RobotState
from pimd.drivers.gr1.ankle import AnkleGeometry
from pimd.drivers.gr1.config import load_can_config
from pimd.drivers.gr1.fsa_face import FsaFace
from pimd.drivers.gr1.fsa_protocol import decode_request, encode_error_reply
from pimd.drivers.gr1.imu import ImuServer
from pimd.drivers.gr1.motor_space import MotorSpace
from pimd.drivers.gr1.mit_can import SET_ZERO, MitSpecial, pack_reply, special_frame, unpack_command
from pimd.robot_config import load_robot_config

UPRIGHT = ImuState(quat=np.array([1.0, 0.0, 0.0, 0.0]), gyro=np.zeros(3), acc=np.array([0.0, 0.0, 9.81]))
_channels = itertools.count()


@pytest.fixture
def gr1():
    return load_robot_config("gr1")


def still_state(robot, q: dict | None = None) -> RobotState:
    """The robot standing still in its default pose (``q`` overrides joints), upright."""
    names = robot.joint_names
    pose = {**robot.default_pose, **(q or {})}
    return RobotState(0.0, np.array([pose[j] for j in names]), np.zeros(len(names)), np.zeros(len(names)), UPRIGHT)


@pytest.fixture
def make_state():
    return still_state


class FaultyFsaFace(FsaFace):
    """The FSA face serving a robot standing still; ``inject(joint, kinds)`` makes that actuator
    answer its next read requests wrongly, one kind per request: ``silent``, ``short``, ``long``,
    ``nan``, ``garbled`` (finite but absurd numbers), ``stranger`` (the reply comes from an
    address that is no actuator). ``silence(joint)``: no reply until ``speak(joint)``."""

    def __init__(self, robot, firmware: str | None = None):
        super().__init__(robot, firmware=firmware)
        self.faults: dict[int, collections.deque] = collections.defaultdict(collections.deque)
        self.silent: set[int] = set()
        self.injected = 0
        self.stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stranger.bind(("127.0.0.1", 0))
        self.requests_seen: list[tuple[int, bytes]] = []  # (actuator, datagram), every one
        self.error_codes: dict[int, int] = {}  # actuator -> what it answers to READ_ERROR

    def inject(self, joint: str, kinds) -> None:
        with self.motors.lock:
            self.faults[self.motors.joints.index(joint)].extend(kinds)

    def pending(self) -> int:
        with self.motors.lock:
            return sum(len(q) for q in self.faults.values())

    def silence(self, joint: str) -> None:
        with self.motors.lock:
            self.silent.add(self.motors.joints.index(joint))

    def speak(self, joint: str) -> None:
        with self.motors.lock:
            self.silent.discard(self.motors.joints.index(joint))

    def _serve_actuator(self, i: int, sock: socket.socket) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(256)
            except (BlockingIOError, InterruptedError):
                return
            with self.motors.lock:
                self.requests_seen.append((i, data))
                # 0x1D (the v2 read) goes through the face's firmware check on a v1 actuator: unanswered
                is_read = data == b"\x1a" or data == b"\x1d" and self._v2
                fault = self.faults[i].popleft() if is_read and self.faults[i] else None
                if is_read and i in self.silent:
                    fault = "silent"
                good = self._read_reply(i, data == b"\x1d") if is_read else None
                if data == b"\x1b" and i in self.error_codes:
                    good = encode_error_reply(self.error_codes[i])
                elif not is_read:
                    good = self._request(i, decode_request(data))
            if fault is not None:
                self.injected += 1
            if fault == "silent" or good is None:
                continue
            out, via = good, sock
            if fault == "short":
                out = good[:-3]
            elif fault == "long":
                out = good + b"\x00\x00"
            elif fault == "nan":
                out = good[:5] + struct.pack(">f", float("nan")) + good[9:]
            elif fault == "garbled":
                out = good[:1] + struct.pack(">f", 3.0e25) + good[5:]
            elif fault == "stranger":
                via = self.stranger
            via.sendto(out, addr)

    def close(self) -> None:
        super().close()
        self.stranger.close()


@pytest.fixture
def fsa_face(gr1):
    made = []

    def make(firmware: str | None = None, robot=None, state: RobotState | None = None) -> FaultyFsaFace:
        r = robot or gr1
        face = FaultyFsaFace(r, firmware)
        endpoints = face.open()
        face.publish(state or still_state(r))
        face.endpoints = {"robot": "gr1", "transport": "fsa-udp", **endpoints}
        made.append(face)
        return face

    yield make
    for f in made:
        f.close()


class ImuThread:
    """The emulated IMU's server on its own thread (the FSA face has one; CAN tests need one)."""

    def __init__(self, imu: ImuState = UPRIGHT):
        self.server = ImuServer()
        self.server.set(imu)
        self.quiet = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def endpoint(self) -> dict:
        ip, port = self.server.address
        return {"kind": "udp", "ip": ip, "port": port}

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            if select.select([self.server.sock], [], [], 0.05)[0]:
                if self.quiet.is_set():
                    try:
                        self.server.sock.recv(64)
                    except BlockingIOError:
                        pass
                else:
                    self.server.serve()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.close()


@pytest.fixture
def imu_thread():
    made = []

    def make(**kw) -> ImuThread:
        t = ImuThread(**kw)
        made.append(t)
        return t

    yield make
    for t in made:
        t.close()


class FakeCanMotors:
    """MIT-mode motors on python-can virtual buses (one per configured bus), answering every
    frame with a still state. ``inject(joint, kinds)``: the next answers of that motor go wrong,
    one kind per frame: ``silent``, ``short``, ``long``, ``wrong_id`` (another id in the first
    byte), ``error_frame`` (an error frame instead)."""

    def __init__(self, robot, positions: dict[str, float] | None = None):
        self.cfg = load_can_config(robot)
        self.joints = robot.joint_names
        tag = next(_channels)
        self.channels = {name: f"gr1-test-{tag}-{name}" for name in self.cfg.buses}
        self.buses = {name: can.Bus(interface="virtual", channel=ch) for name, ch in self.channels.items()}
        self.by_id = {(m.bus, m.id): j for j, m in self.cfg.motors.items()}
        pose = {**robot.default_pose, **(positions or {})}
        q = np.array([pose[j] for j in self.joints])
        zero = np.zeros(len(q))
        motor_q = MotorSpace(self.joints, AnkleGeometry.for_variant(robot.variant)).state_to_motors(q, zero, zero).q
        self.position = dict(zip(self.joints, motor_q.tolist()))  # motor side (direction 1, offset 0 in the config)
        self.motor_mode: dict[str, bool] = dict.fromkeys(self.joints, False)
        self.commands: dict[str, list] = collections.defaultdict(list)
        self.zeroed: list[str] = []
        self.faults: dict[str, collections.deque] = collections.defaultdict(collections.deque)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._serve, args=(name,), daemon=True) for name in self.buses]
        for t in self._threads:
            t.start()

    def endpoints(self, **extra) -> dict:
        return {"robot": "gr1", "transport": "can", "imu": extra.pop("imu"),
                "buses": {name: {"interface": "virtual", "channel": ch} for name, ch in self.channels.items()}, **extra}

    def inject(self, joint: str, kinds) -> None:
        with self.lock:
            self.faults[joint].extend(kinds)

    def _serve(self, name: str) -> None:
        bus = self.buses[name]
        while not self._stop.is_set():
            msg = bus.recv(0.05)
            if msg is None:
                continue
            joint = self.by_id.get((name, msg.arbitration_id))
            if joint is None:
                continue
            m = self.cfg.motors[joint]
            ranges = self.cfg.models[m.model].ranges()
            data = bytes(msg.data)
            with self.lock:
                special = special_frame(data)
                if special is MitSpecial.ENTER_MOTOR_MODE:
                    self.motor_mode[joint] = True
                elif special is MitSpecial.EXIT_MOTOR_MODE:
                    self.motor_mode[joint] = False
                elif data == SET_ZERO:
                    self.zeroed.append(joint)
                    self.position[joint] = 0.0
                else:
                    self.commands[joint].append(unpack_command(ranges, data))
                fault = self.faults[joint].popleft() if self.faults[joint] else None
                reply = pack_reply(ranges, m.id, self.position[joint], 0.0, 0.0)
            if fault == "silent":
                continue
            if fault == "short":
                reply = reply[:4]
            elif fault == "long":
                reply = reply + b"\x00\x00"
            elif fault == "wrong_id":
                reply = bytes([200]) + reply[1:]
            if fault == "error_frame":
                out = can.Message(arbitration_id=0x20000080, is_error_frame=True, data=bytes(8), is_extended_id=True)
            else:
                out = can.Message(arbitration_id=0, data=reply, is_extended_id=False)
            bus.send(out)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        for bus in self.buses.values():
            bus.shutdown()


@pytest.fixture
def can_motors(gr1):
    made = []

    def make(**kw) -> FakeCanMotors:
        m = FakeCanMotors(gr1, **kw)
        made.append(m)
        return m

    yield make
    for m in made:
        m.close()
