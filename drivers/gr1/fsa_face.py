"""GR-1's FSA face for ``pimd-emulate --transport fsa-udp``: every actuator an FSA fast-protocol
server on its own loopback port, plus the emulated IMU (over UDP, :mod:`imu`, or as HiPNUC
frames on a pty, :mod:`hipnuc_face`).

Actuator behaviour emulated (units and direction from the robot config, like the driver's):
disabled -> no torque; enable / disable / clear fault; modes: position (v1: the actuator's own
position loop, taken to be tuned like the robot's stand gains; setpoint, velocity and current
feed-forward), velocity, current, PD (v2: gains set by PD_GAINS, in the config's units);
entering a position or PD mode holds the present position. A v1 actuator knows no v2 command
(PD mode, setpoint and gains, the 0x1D read): it is counted as rejected, not obeyed, not answered. Reads answer with the newest
state, error reads with 0. A request that does not decode is counted and not answered.
"""
from __future__ import annotations

import math
import os
import selectors
import socket
import struct
import threading

import numpy as np

from pimd.drivers.base import JointCommand
from pimd.drivers.gr1.config import load_fsa_config
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.face_common import AnkleSpace, EmulatedMotors, ImuKind, MotorFace, make_imu_face
from pimd.drivers.gr1.fsa_protocol import FsaCommand, decode_request, encode_error_reply
from pimd.drivers.gr1.imu import ImuServer

_DEG = math.pi / 180.0
_READ_PVC = bytes((FsaCommand.READ_PVC,))
_READ_PVCT = bytes((FsaCommand.READ_PVCT,))
_PVC = struct.Struct(">Bfff")
_PVCT = struct.Struct(">Bffff")
_MODES = (FsaCommand.POSITION_MODE, FsaCommand.VELOCITY_MODE, FsaCommand.TORQUE_MODE, FsaCommand.CURRENT_MODE,
          FsaCommand.PD_MODE)
_V2_ONLY = frozenset((FsaCommand.PD_MODE, FsaCommand.PD_SETPOINT, FsaCommand.PD_GAINS, FsaCommand.READ_PVCT))


class FsaFace(MotorFace):
    def __init__(self, robot, ip: str = "127.0.0.1", ankles: AnkleSpace = "joint", firmware: str | None = None,
                 imu: ImuKind = "udp"):
        self.cfg = load_fsa_config(robot)
        self.firmware = firmware or self.cfg.firmware
        self._v2 = self.firmware == "v2"
        self.ip = ip
        self.motors = EmulatedMotors(robot, ankles)
        joints = self.motors.joints
        n = self.n = len(joints)
        acts = [self.cfg.actuators[j] for j in joints]
        self._sign = np.array([float(a.direction) for a in acts])
        self._offset = np.array([a.offset for a in acts])
        self._kt = np.array([a.torque_constant for a in acts])
        self._loop_kp = np.array([robot.stand.kp[j] for j in joints])  # the position loops' own gains
        self._loop_kd = np.array([robot.stand.kd[j] for j in joints])
        self.enabled = np.zeros(n, dtype=bool)
        self.mode: list[FsaCommand | None] = [None] * n
        self.setpoint_deg = np.zeros(n)
        self.velocity_dps = np.zeros(n)
        self.current_a = np.zeros(n)  # feed-forward in position / velocity mode, setpoint in current mode
        self.pd_gains = np.zeros((n, 2))
        self._changed = False
        self.socks: list[socket.socket] = []
        self._slot: dict[int, int] = {}
        self.imu = make_imu_face(imu, ip)
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.counts = dict.fromkeys(("requests", "replies", "rejected", "setpoints", "enables", "disables",
                                     "clear_faults", "mode_changes"), 0)
        self.last_error = ""

    # -- serving -------------------------------------------------------------------------------
    def open(self) -> dict:
        for i in range(self.n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((self.ip, 0))
            s.setblocking(False)
            self.socks.append(s)
            self._slot[s.fileno()] = i
            self._sel.register(s, selectors.EVENT_READ, i)
        if isinstance(self.imu, ImuServer):
            self._sel.register(self.imu.sock, selectors.EVENT_READ, "imu")
        else:
            self.imu.start()
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._thread = threading.Thread(target=self._serve, name="gr1-fsa-face", daemon=True)
        self._thread.start()
        return {"firmware": self.firmware,
                "actuators": {j: {"ip": s.getsockname()[0], "port": s.getsockname()[1]} for j, s in zip(self.motors.joints, self.socks)},
                "imu": self.imu.endpoint()}

    def _serve(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._sel.select(timeout=0.2):
                if key.data == "imu":
                    self.imu.serve()
                elif key.data != "wake":
                    self._serve_actuator(key.data, key.fileobj)

    def _serve_actuator(self, i: int, sock: socket.socket) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(256)
            except (BlockingIOError, InterruptedError):
                return
            with self.motors.lock:
                self.counts["requests"] += 1
                if data == _READ_PVC or (data == _READ_PVCT and self._v2):  # the tick's hot path: no request object
                    reply = self._read_reply(i, data == _READ_PVCT)
                else:
                    try:
                        reply = self._request(i, decode_request(data))
                    except ProtocolError as e:
                        self.counts["rejected"] += 1
                        self.last_error = f"{self.motors.joints[i]}: {e}"
                        continue
            if reply is not None:
                sock.sendto(reply, addr)
                self.counts["replies"] += 1

    def _request(self, i: int, req) -> bytes | None:
        """One request to actuator i (lock held); the reply, if the request has one."""
        c = req.command
        m = self.motors
        if c in _V2_ONLY and not self._v2:  # v1 firmware does not know it: no effect, no answer
            self.counts["rejected"] += 1
            self.last_error = f"{m.joints[i]}: FSA 0x{int(c):02X} {c.name.lower()} is v2 firmware, this actuator runs v1"
            return None
        if c is FsaCommand.READ_ERROR:
            return encode_error_reply(0)
        self._changed = True
        if c is FsaCommand.ENABLE:
            self.enabled[i] = True
            self.counts["enables"] += 1
        elif c is FsaCommand.DISABLE:
            self.enabled[i] = False
            self.counts["disables"] += 1
        elif c is FsaCommand.CLEAR_FAULT:
            self.counts["clear_faults"] += 1
        elif c in _MODES:
            if c is not self.mode[i]:
                self.counts["mode_changes"] += 1
                self.setpoint_deg[i] = self._sign[i] * (m.q[i] - self._offset[i]) / _DEG  # hold where it is
                self.velocity_dps[i] = self.current_a[i] = 0.0
            self.mode[i] = c
        else:
            self.counts["setpoints"] += 1
            if c is FsaCommand.POSITION_SETPOINT:
                self.setpoint_deg[i], self.velocity_dps[i], self.current_a[i] = req.values
            elif c is FsaCommand.VELOCITY_SETPOINT:
                self.velocity_dps[i], self.current_a[i] = req.values
            elif c is FsaCommand.CURRENT_SETPOINT:
                self.current_a[i] = req.values[0]
            elif c is FsaCommand.PD_SETPOINT:
                self.setpoint_deg[i] = req.values[0]
            elif c is FsaCommand.PD_GAINS:
                self.pd_gains[i] = req.values
        return None

    def _read_reply(self, i: int, with_torque: bool) -> bytes:
        m, s = self.motors, float(self._sign[i])
        pos = s * (float(m.q[i]) - float(self._offset[i])) / _DEG
        vel = s * float(m.dq[i]) / _DEG
        torque = s * float(m.tau[i])
        current = torque / float(self._kt[i])
        if with_torque:
            return _PVCT.pack(FsaCommand.READ_PVCT, pos, vel, current, torque)
        return _PVC.pack(FsaCommand.READ_PVC, pos, vel, current)

    # -- the emulator's side -------------------------------------------------------------------
    def poll(self) -> JointCommand | None:
        """The actuators' present control laws as one command, when a request changed them."""
        with self.motors.lock:
            if not self._changed:
                return None
            self._changed = False
            n, s = self.n, self._sign
            q, dq, kp, kd, tau = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
            for i in range(n):
                mode = self.mode[i]
                if not self.enabled[i] or mode is None:
                    continue
                if mode is FsaCommand.PD_MODE:
                    q[i] = s[i] * self.setpoint_deg[i] * _DEG + self._offset[i]
                    kp[i] = self.pd_gains[i, 0] / self.cfg.pd_kp_scale
                    kd[i] = self.pd_gains[i, 1] / self.cfg.pd_kd_scale
                    continue
                if mode is FsaCommand.TORQUE_MODE:  # no torque setpoint in the fast protocol: no torque
                    continue
                tau[i] = s[i] * self.current_a[i] * self._kt[i]
                if mode is FsaCommand.POSITION_MODE:
                    q[i] = s[i] * self.setpoint_deg[i] * _DEG + self._offset[i]
                    kp[i], kd[i] = self._loop_kp[i], self._loop_kd[i]
                if mode in (FsaCommand.POSITION_MODE, FsaCommand.VELOCITY_MODE):
                    dq[i] = s[i] * self.velocity_dps[i] * _DEG
                    kd[i] = self._loop_kd[i]
            return self.motors.joint_command(q, dq, kp, kd, tau)

    def stats(self) -> dict:
        with self.motors.lock:
            return {**self.counts, **self.imu.stats(),
                    "enabled_at_exit": int(self.enabled.sum()), "max_tilt_controlled": round(self.motors.max_tilt_controlled, 4),
                    "last_error": self.last_error}

    def close(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=2.0)
        self._thread = None
        for s in self.socks:
            s.close()
        self.socks = []
        self.imu.close()
        self._sel.close()
        os.close(self._wake_r)
        os.close(self._wake_w)


def make_face(robot, args=None) -> FsaFace:
    """``pimd-emulate --robot gr1 --transport fsa-udp``: actuators on free ports of 127.0.0.1,
    the closed-chain ankle model behind them, the IMU per ``--imu``."""
    return FsaFace(robot, ankles="motor", imu=getattr(args, "imu", None) or "udp")
