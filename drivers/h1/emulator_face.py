"""H1's wire face for ``pimd-emulate``: the emulated robot as zenoh-bridge-dds would show it.

Publishes ``rt/lowstate`` (CDR, with the IMU moved back onto the torso link, as the real
IMU sits) and takes ``rt/lowcmd`` (CRC checked, like the robot). Motor semantics that the
emulated PD law needs: a position target of PosStopF switches that motor's position
loop off (kp = 0), a velocity target of VelStopF its velocity loop (kd = 0), and mode 0
leaves the motor unpowered.
"""
from __future__ import annotations

import json
import math
import socket
import threading

import numpy as np
import zenoh

from pimd.drivers.base import JointCommand, RobotState
from pimd.drivers.h1.cdr import POS_STOP_F, VEL_STOP_F, CodecError, LowCmd, LowState, decode_lowcmd, encode_lowstate
from pimd.drivers.h1.driver import REJECT_REASONS, WAIST_JOINT, check_slots
from pimd.drivers.h1.remote import RemoteState, encode_remote
from pimd.drivers.wire_emulator import WireFace
from pimd.robot_config import RobotConfig


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class H1ZenohFace(WireFace):
    def __init__(self, robot: RobotConfig, key_prefix: str = "", port: int = 0):
        slots = check_slots(robot.hardware_joints)
        self.joint_names = tuple(n for n in slots if n is not None)
        self._idx = np.array([i for i, n in enumerate(slots) if n is not None])
        self._waist = self.joint_names.index(WAIST_JOINT)
        self.key_prefix = key_prefix
        self.port = port
        self._msg = LowState.zeros()
        self._lock = threading.Lock()
        self._cmd: JointCommand | None = None
        self._session: zenoh.Session | None = None
        self._pub: zenoh.Publisher | None = None
        self._counts = {"lowstate_sent": 0, "lowcmd_received": 0, "lowcmd_applied": 0, "lowcmd_damping": 0}
        self._rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.last_error = ""

    def open(self) -> dict:
        self.port = self.port or _free_port()
        listen = [f"tcp/127.0.0.1:{self.port}"]
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("connect/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        self._session = zenoh.open(conf)
        self._pub = self._session.declare_publisher(f"{self.key_prefix}rt/lowstate", express=True)
        self._session.declare_subscriber(f"{self.key_prefix}rt/lowcmd", self._on_cmd)
        return {"mode": "peer", "connect": listen, "listen": [], "key_prefix": self.key_prefix}

    def set_remote(self, state: RemoteState) -> None:
        """What the wireless remote shows from the next published sample on."""
        self._msg.wireless_remote = encode_remote(state)

    # ---------------------------------------------------------------- robot -> host
    def publish(self, state: RobotState) -> None:
        m, idx = self._msg, self._idx
        m.tick = (m.tick + 1) & 0xFFFFFFFF or 1  # 0 means "not ready" to a driver
        m.motor.q[idx], m.motor.dq[idx], m.motor.tau_est[idx] = state.q, state.dq, state.tau
        m.motor.q_raw[:], m.motor.dq_raw[:] = m.motor.q, m.motor.dq
        imu = m.imu
        a, rate = float(state.q[self._waist]), float(state.dq[self._waist])
        # pelvis -> torso (inverse of the driver's move): R_t = R_p Rz(a),
        # omega_t = Rz(a)^T (omega_p + (0, 0, rate)), acc_t = Rz(a)^T acc_p
        w, x, y, z = (float(v) for v in state.imu.quat)
        hc, hs = math.cos(0.5 * a), math.sin(0.5 * a)
        tw, tx, ty, tz = w * hc - z * hs, x * hc + y * hs, y * hc - x * hs, z * hc + w * hs
        imu.quaternion[:] = (tw, tx, ty, tz)
        c, s = math.cos(a), math.sin(a)
        gx, gy, gz = (float(v) for v in state.imu.gyro)
        imu.gyroscope[:] = (c * gx + s * gy, -s * gx + c * gy, gz + rate)
        ax, ay, az = (float(v) for v in state.imu.acc)
        imu.accelerometer[:] = (c * ax + s * ay, -s * ax + c * ay, az)
        imu.rpy[:] = (
            math.atan2(2 * (tw * tx + ty * tz), 1 - 2 * (tx * tx + ty * ty)),
            math.asin(max(-1.0, min(1.0, 2 * (tw * ty - tz * tx)))),
            math.atan2(2 * (tw * tz + tx * ty), 1 - 2 * (ty * ty + tz * tz)),
        )
        if self._pub is not None:
            self._pub.put(encode_lowstate(m))
            self._counts["lowstate_sent"] += 1

    # ---------------------------------------------------------------- host -> robot
    def _on_cmd(self, sample: zenoh.Sample) -> None:
        """Checked on arrival, so every bad sample is counted, even one a newer sample would
        have replaced before the physics loop polled."""
        cmd, error = None, None
        try:
            cmd = self._motor_command(decode_lowcmd(sample.payload.to_bytes()))
        except CodecError as e:  # the robot drops a command it cannot trust
            error = (e.reason, str(e))
        except Exception as e:  # a bug must show up in the counters, not die on zenoh's thread
            error = ("internal", f"LowCmd_: {type(e).__name__}: {e}")
        with self._lock:
            self._counts["lowcmd_received"] += 1
            if error is not None:
                self._rejected[error[0]] += 1
                self.last_error = error[1]
                return
            self._cmd = cmd
            if not cmd.kp.any() and (cmd.kd > 0).all():
                self._counts["lowcmd_damping"] += 1

    def _motor_command(self, msg: LowCmd) -> JointCommand:
        """What each motor does with its slot of ``msg`` (hardware order of the used slots)."""
        idx = self._idx
        q, dq, kp, kd, tau = (a[idx].astype(np.float64) for a in (msg.q, msg.dq, msg.kp, msg.kd, msg.tau))
        kp[q == np.float32(POS_STOP_F)] = 0.0
        kd[dq == np.float32(VEL_STOP_F)] = 0.0
        off = msg.mode[idx] == 0
        kp[off], kd[off], tau[off] = 0.0, 0.0, 0.0
        return JointCommand(q=q, dq=dq, kp=kp, kd=kd, tau_ff=tau)

    def poll(self) -> JointCommand | None:
        with self._lock:
            cmd, self._cmd = self._cmd, None
            if cmd is not None:
                self._counts["lowcmd_applied"] += 1
        return cmd

    def stats(self) -> dict:
        """``lowcmd_damping``: commands received with every motor at kp 0 and kd > 0."""
        with self._lock:
            return {**self._counts, "lowcmd_rejected": dict(self._rejected), "last_error": self.last_error}

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session, self._pub = None, None


def make_face(robot: RobotConfig, args=None) -> H1ZenohFace:
    """``pimd-emulate --robot h1``: serves on a free loopback port (see the endpoints file)."""
    return H1ZenohFace(robot)
