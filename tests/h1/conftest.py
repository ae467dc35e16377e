"""A scripted H1 on loopback for daemon-level tests: it stands in for zenoh-bridge-dds and the
robot (publishes ``rt/lowstate`` from a thread, records every ``rt/lowcmd``) and can be told
to send tick 0, go quiet, press remote buttons or send faulty samples."""
from __future__ import annotations

import collections
import json
import socket
import threading
import time

import numpy as np
import pytest
import zenoh

from pimd.drivers.h1.cdr import HEADER_SIZE, POS_STOP_F, LowState, decode_lowcmd, encode_lowstate
from pimd.drivers.h1.driver import H1_MOTOR_SLOTS
from pimd.drivers.h1.remote import RemoteState, encode_remote
from pimd.robot_config import load_robot_config

USED_SLOTS = [i for i, name in enumerate(H1_MOTOR_SLOTS) if name]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def corrupt(payload: bytes, kind: str) -> bytes:
    if kind == "truncated":
        return payload[:-7]
    if kind == "header":
        return b"\x00\x00\x00\x00" + payload[4:]  # big-endian CDR: not what the bridge relays
    body = bytearray(payload)
    body[HEADER_SIZE + 80] ^= 1  # a bit of motor 0's q: still a finite number, only the CRC tells
    return bytes(body)


class FakeH1:
    """``ticking`` False: samples carry tick 0 (robot not ready). ``inject(kinds)``: one fault
    per sample from the next on (a bad sample does not use up a tick number; ``drop`` skips
    one; ``delay`` holds a sample back until after the next)."""

    PERIOD_S = 0.004

    def __init__(self, robot, ticking: bool = True):
        self.port = free_port()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        conf.insert_json5("connect/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.pub = self.session.declare_publisher("rt/lowstate")
        self.lock = threading.Lock()
        self.cmds: list[tuple[float, bytes]] = []
        self.sub = self.session.declare_subscriber("rt/lowcmd", self._on_cmd)
        self.msg = LowState.zeros()
        pose = robot.default_pose
        for slot, name in enumerate(H1_MOTOR_SLOTS):
            if name:
                self.msg.motor.q[slot] = 0.5 * pose[name]  # hanging half-way to the default pose
        self.msg.imu.quaternion[:] = (1.0, 0.0, 0.0, 0.0)
        self.msg.imu.accelerometer[:] = (0.0, 0.0, 9.81)
        self.ticking = ticking
        self.quiet = threading.Event()
        self.remote = RemoteState()
        self.tick = 0
        self.sent_faults = 0
        self._faults: collections.deque[str] = collections.deque()
        self._held: bytes | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def endpoints(self, **extra) -> dict:
        return {"robot": "h1", "transport": "zenoh", "mode": "peer", "connect": [f"tcp/127.0.0.1:{self.port}"],
                "listen": [], **extra}

    def write_endpoints(self, path, **extra) -> str:
        path.write_text(json.dumps(self.endpoints(**extra)))
        return str(path)

    def inject(self, kinds) -> None:
        with self.lock:
            self._faults.extend(kinds)

    def faults_pending(self) -> int:
        with self.lock:
            return len(self._faults)

    def _on_cmd(self, sample) -> None:
        t, payload = time.monotonic(), sample.payload.to_bytes()
        cmd = decode_lowcmd(payload)
        held = (cmd.kp > 0) & (cmd.q != np.float32(POS_STOP_F))
        with self.lock:
            self.cmds.append((t, payload))
            self.msg.motor.q[held] = cmd.q[held]  # ideal position servos: the joints are where they were told

    def commands(self) -> list[tuple[float, bytes]]:
        with self.lock:
            return list(self.cmds)

    def _run(self) -> None:
        next_at = time.monotonic()
        while not self._closed.is_set():
            next_at += self.PERIOD_S
            time.sleep(max(0.0, next_at - time.monotonic()))
            if not self.quiet.is_set():
                self._send_one()

    def _send_one(self) -> None:
        m, ticking = self.msg, self.ticking
        with self.lock:
            m.wireless_remote = encode_remote(self.remote)
            fault = self._faults.popleft() if self._faults and ticking else None
            if fault == "drop":
                self.tick += 1
            m.tick = self.tick + 1 if ticking else 0
            payload = encode_lowstate(m)
        if not ticking:
            self.pub.put(payload)
            return
        if fault in ("truncated", "header", "crc"):
            self.pub.put(corrupt(payload, fault))
        elif fault == "delay":
            self._held, self.tick = payload, self.tick + 1
        else:
            self.pub.put(payload)
            self.tick += 1
            if self._held is not None:
                self.pub.put(self._held)
                self._held = None
        if fault is not None:
            self.sent_faults += 1

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2.0)
        self.session.close()


def gains(payload: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, kp, kd of the fitted motors in a LowCmd_ sample."""
    m = decode_lowcmd(payload)
    return m.q[USED_SLOTS], m.kp[USED_SLOTS], m.kd[USED_SLOTS]


def is_damping(payload: bytes, kd: float = 8.0) -> bool:
    _, kp, kd_ = gains(payload)
    return bool((kp == 0).all() and (kd_ == kd).all())


@pytest.fixture
def h1_robot():
    return load_robot_config("h1")


@pytest.fixture
def fake_h1(h1_robot):
    made = []

    def make(**kw) -> FakeH1:
        f = FakeH1(h1_robot, **kw)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()


@pytest.fixture
def lowcmd_gains():
    return gains


@pytest.fixture
def lowcmd_is_damping():
    return is_damping
