"""GR-1's CAN face for ``pimd-emulate --transport can``: each CAN bus of the robot config is
presented as an slcan (Lawicel) serial adapter on its own pseudo-terminal, the way USB-CAN
adapters appear on a robot; the driver opens the slave side with python-can's ``slcan``
interface. Behind each adapter the bus's MIT-mode motors (ids and ranges from the config), and
the emulated IMU (over UDP, :mod:`imu`, or as HiPNUC frames on a pty, :mod:`hipnuc_face`).

Motors emulated: out of motor mode -> no torque; enter / exit motor mode; set zero (the present
position becomes 0); in motor mode a command sets the PD law tau = kp (p - q) + kd (v - dq) + t.
Every frame for a motor is answered with its state, on id ``REPLY_ID`` with the motor id in the
first byte. Lines that do not parse are counted and answered with BEL, as an adapter would.
"""
from __future__ import annotations

import os
import threading
import time

import numpy as np

from pimd.drivers.base import JointCommand
from pimd.drivers.gr1.config import load_can_config
from pimd.drivers.gr1.errors import ProtocolError
from pimd.drivers.gr1.face_common import AnkleSpace, EmulatedMotors, ImuKind, MotorFace, make_imu_face
from pimd.drivers.gr1.imu import ImuServer
from pimd.drivers.gr1.mit_can import MitSpecial, pack_reply, special_frame, unpack_command
from pimd.drivers.gr1.pty_port import PtyPort
from pimd.drivers.gr1.slcan import ERROR, SlcanFrame, command_reply, encode_frame, parse_line

REPLY_ID = 0x000  # the host's id: where MIT motors answer
USB_FRAME_S = 0.001  # a USB adapter moves data once per (full-speed) USB frame: so does this one
MAX_LINE = 64  # an slcan line is at most 27 characters; longer is garbage


class CanFace(MotorFace):
    def __init__(self, robot, ankles: AnkleSpace = "joint", imu: ImuKind = "udp"):
        self.cfg = load_can_config(robot)
        self.motors = EmulatedMotors(robot, ankles)
        joints = self.motors.joints
        self.n = n = len(joints)
        motors = [self.cfg.motors[j] for j in joints]
        self.bus_names = tuple(dict.fromkeys(m.bus for m in motors))
        self._index = {(m.bus, m.id): i for i, m in enumerate(motors)}
        self._ranges = [self.cfg.models[m.model].ranges() for m in motors]
        self._reply_ranges = [self.cfg.models[m.model].reply_ranges() for m in motors]
        models = [self.cfg.models[m.model] for m in motors]
        self._tau_scale = np.array([mdl.torque_constant if mdl.reply_field == "current" else 1.0 for mdl in models])
        self._sign = np.array([float(m.direction) for m in motors])
        self._offset = np.array([m.offset for m in motors])
        self._ids = [m.id for m in motors]
        self.motor_mode = np.zeros(n, dtype=bool)
        self.zero = np.zeros(n)  # motor-side position that reads as 0 after SET_ZERO
        self.target = np.zeros((n, 5))  # p, v, kp, kd, t: motor side
        self._changed = False
        self.adapters: list[PtyPort] = []
        self.imu = make_imu_face(imu)
        self._imu_udp = isinstance(self.imu, ImuServer)  # served from this face's thread
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.counts = dict.fromkeys(("frames", "replies", "commands", "enter", "exit", "zero", "rejected_lines",
                                     "unknown_ids", "adapter_commands"), 0)
        self.last_error = ""

    def open(self) -> dict:
        for name in self.bus_names:
            self.adapters.append(PtyPort(name))
        self._thread = threading.Thread(target=self._serve, name="gr1-can-face", daemon=True)
        self._thread.start()
        if not self._imu_udp:
            self.imu.start()
        # python-can reads slcan one byte per read call: pyserial's VTIME port class makes that one
        # system call each, and answers to the previous tick's commands (no poll) halve the frames
        return {"poll": False,
                "buses": {a.name: {"interface": "slcan", "channel": f"alt://{a.path}?class=VTIMESerial",
                                   "options": {"sleep_after_open": 0.0, "timeout": 0.0}} for a in self.adapters},
                "imu": self.imu.endpoint()}

    # -- serving -------------------------------------------------------------------------------
    def _serve(self) -> None:
        """Every USB frame: whatever the host wrote meanwhile, at once. Polled, not woken by the
        host's writes: a woken server would preempt the host in the middle of its burst."""
        next_at = time.monotonic()
        while not self._stop.is_set():
            next_at = max(next_at + USB_FRAME_S, time.monotonic())
            time.sleep(max(0.0, next_at - time.monotonic()))
            for a in self.adapters:
                self._serve_adapter(a)
            if self._imu_udp:
                self.imu.serve()

    def _serve_adapter(self, a: PtyPort) -> None:
        try:
            data = os.read(a.master, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: nobody has the port open right now
            return
        *lines, a.buffer = (a.buffer + data).split(b"\r")
        if len(a.buffer) > MAX_LINE:
            a.buffer = b""
            lines.append(b"\x00")  # counted as a garbled line below
        out = []
        with self.motors.lock:
            for line in lines:
                out.append(self._line(a.name, line))
        a.write(b"".join(out))

    def _line(self, bus: str, line: bytes) -> bytes:
        """The adapter's answer to one line (lock held)."""
        try:
            parsed = parse_line(line)
        except ProtocolError as e:
            self.counts["rejected_lines"] += 1
            self.last_error = f"{bus}: {e}"
            return ERROR
        if not isinstance(parsed, SlcanFrame):
            self.counts["adapter_commands"] += 1
            return command_reply(parsed)
        self.counts["frames"] += 1
        i = self._index.get((bus, parsed.can_id))
        if i is None or parsed.remote or parsed.extended:
            self.counts["unknown_ids"] += 1  # another node's frame: no answer
            return b""
        try:
            self._frame(i, parsed.data)
        except ProtocolError as e:
            self.counts["rejected_lines"] += 1
            self.last_error = f"{bus} id {parsed.can_id}: {e}"
            return b""
        self.counts["replies"] += 1
        return encode_frame(REPLY_ID, self._reply(i))

    def _frame(self, i: int, data: bytes) -> None:
        special = special_frame(data) if len(data) == 8 else None
        if special is MitSpecial.ENTER_MOTOR_MODE:
            self.motor_mode[i] = True
            self.target[i] = 0.0
            self.counts["enter"] += 1
        elif special is MitSpecial.EXIT_MOTOR_MODE:
            self.motor_mode[i] = False
            self.counts["exit"] += 1
        elif special is MitSpecial.SET_ZERO:
            self.zero[i] += self._position(i)
            self.counts["zero"] += 1
        else:
            c = unpack_command(self._ranges[i], data)
            self.counts["commands"] += 1
            if not self.motor_mode[i]:
                return
            self.target[i] = (c.position, c.velocity, c.kp, c.kd, c.torque)
        self._changed = True

    def _position(self, i: int) -> float:
        return float(self._sign[i] * (self.motors.q[i] - self._offset[i]) - self.zero[i])

    def _reply(self, i: int) -> bytes:
        m, s = self.motors, float(self._sign[i])
        return pack_reply(self._reply_ranges[i], self._ids[i], self._position(i), s * float(m.dq[i]),
                          s * float(m.tau[i]) / float(self._tau_scale[i]))

    # -- the emulator's side -------------------------------------------------------------------
    def poll(self) -> JointCommand | None:
        with self.motors.lock:
            if not self._changed:
                return None
            self._changed = False
            on = self.motor_mode.astype(float)
            p, v, kp, kd, t = self.target.T
            s = self._sign
            q = s * (p + self.zero) + self._offset
            return self.motors.joint_command(q, s * v * on, kp * on, kd * on, s * t * on)

    def stats(self) -> dict:
        with self.motors.lock:
            return {**self.counts, **self.imu.stats(), "motor_mode_at_exit": int(self.motor_mode.sum()),
                    "max_tilt_controlled": round(self.motors.max_tilt_controlled, 4),
                    "bytes_dropped": sum(a.dropped for a in self.adapters), "last_error": self.last_error}

    def close(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._thread = None
        for a in self.adapters:
            a.close()
        self.imu.close()


def make_face(robot, args=None) -> CanFace:
    """``pimd-emulate --robot gr1 --transport can``: one slcan pty per configured bus, the
    closed-chain ankle model behind them, the IMU per ``--imu``."""
    return CanFace(robot, ankles="motor", imu=getattr(args, "imu", None) or "udp")
