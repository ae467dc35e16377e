"""Unitree H1 driver over zenoh: talks to zenoh-bridge-dds, which relays the robot's DDS
topics ``rt/lowstate`` / ``rt/lowcmd`` as raw CDR samples (no CycloneDDS on this side).

Samples are checked and converted on zenoh's callback thread as they arrive, so every one
is validated and counted (rejected by reason, tick gaps, late ticks); ``read`` hands out the
newest good state once; the full LowState_ is decoded only when ``lowstate()`` asks. Nothing here raises inside the control loop: bad samples, bad commands,
publish failures and silence become :class:`Fault`s from ``poll_faults``.
"""
from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
import zenoh

from pimd.drivers.base import COMMAND_VALUE_MAX, CommandRows, Driver, Fault, ImuState, JointCommand, RobotState
from pimd.drivers.h1.cdr import (
    NUM_MOTORS, CodecError, DecodeError, LowCmd, LowCmdEncoder, LowState, LowStateCore, LowStateCoreReader, decode_lowstate,
)
from pimd.drivers.h1.remote import ModeRequest, RemoteMapping, RemoteState, decode_remote, mode_request, velocity
from pimd.errors import ConfigError, PimdError
from pimd.typed_config import from_dict
from pimd.zenoh_endpoint import FORM as ENDPOINT_FORM, is_endpoint

if TYPE_CHECKING:
    from pimd.robot_config import RobotConfig

log = logging.getLogger("pimd.drivers.h1")

# Hardware slot of each joint (LowCmd/LowState motor index); slot 9 is not fitted.
H1_MOTOR_SLOTS: tuple[str | None, ...] = (
    "right_hip_roll_joint", "right_hip_pitch_joint", "right_knee_joint",
    "left_hip_roll_joint", "left_hip_pitch_joint", "left_knee_joint",
    "torso_joint", "left_hip_yaw_joint", "right_hip_yaw_joint", None,
    "left_ankle_joint", "right_ankle_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint", "right_elbow_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint", "left_elbow_joint",
)
WAIST_JOINT = "torso_joint"  # the IMU sits on the torso, above this joint
WEAK_MOTOR_SLOTS = tuple(range(10, 20))  # ankles and arms: Unitree's SDK drives them in mode 0x01
REJECT_REASONS = ("truncated", "oversize", "header", "crc", "decode", "internal")
RESYNC_AFTER = 10  # consecutive non-advancing ticks that mean the robot restarted its counter
STATE_SOURCE = "h1:lowstate"
CMD_SOURCE = "h1:lowcmd"

# Beyond these a finite value is garbage (LowState_'s CRC goes unchecked by default: a flipped exponent
# bit arrives as a joint at 1e30 rad): rad, rad/s, N m, as the GR-1 driver's FSA bounds (1e4 deg, 1e5 deg/s)
PLAUSIBLE_Q, PLAUSIBLE_DQ, PLAUSIBLE_TAU = 175.0, 1750.0, 1e4
PLAUSIBLE_GYRO, PLAUSIBLE_ACC = 1e3, 1e3  # rad/s, m/s^2: the IMU reads far less (tens of rad/s, a few g)
_PLAUSIBLE_MOTOR = np.array([[PLAUSIBLE_Q], [PLAUSIBLE_DQ], [PLAUSIBLE_TAU]], dtype=np.float32)


class H1TransportError(PimdError):
    """The zenoh session could not be opened (bad endpoint, nothing to connect to)."""


@dataclass(frozen=True)
class H1ZenohConfig:
    mode: Literal["peer", "client"] = "peer"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)  # where zenoh-bridge-dds listens
    listen: tuple[str, ...] = ()  # none: never bind a port unless asked to
    key_prefix: str = ""  # "S/" when the bridge runs with --scope S
    multicast_scouting: bool = False
    state_timeout_s: float = 0.1  # no valid lowstate for longer than this: "stale" fault
    # LowState_'s CRC over its C struct: checked against a ctypes declaration of that struct and the published
    # crc32_core (tests/h1/test_published_tables.py), not yet against a robot's sample: off names the way out
    check_state_crc: bool = True
    motor_mode: int = 0x0A
    weak_motor_mode: int = 0x01  # for WEAK_MOTOR_SLOTS; set to motor_mode to use one mode everywhere
    damping_kd: float = 8.0  # Unitree's exit damping
    stop_damping_s: float = 0.5  # how long stop() keeps sending damping before closing
    stop_period_s: float = 0.02
    remote: RemoteMapping = field(default_factory=RemoteMapping)

    def validate(self, where: str, path: str = "") -> None:
        def fail(name: str, msg: str) -> ConfigError:
            return ConfigError(f"{where}: field '{path + '.' if path else ''}{name}': {msg}")

        for name in ("connect", "listen"):
            for ep in getattr(self, name):
                if not is_endpoint(ep):
                    raise fail(name, f"endpoint {ep!r} is not {ENDPOINT_FORM} (e.g. 'tcp/127.0.0.1:7447')")
        if self.mode == "client" and self.listen:
            raise fail("listen", f"a client cannot listen, got {list(self.listen)!r}")
        if self.mode == "client" and not self.connect:
            raise fail("connect", "a client needs at least one endpoint")
        if not self.connect and not self.listen:
            raise fail("connect", "no connect and no listen endpoints: the bridge could never be reached")
        p = self.key_prefix
        if p and (not p.endswith("/") or p.startswith("/") or "//" in p or any(c in p for c in "*$?#")):
            raise fail("key_prefix", f"{p!r} must be empty or 'scope/' (no leading '/', no wildcards)")
        for name in ("state_timeout_s", "stop_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise fail(name, f"{v!r} must be a finite number > 0")
        for name in ("stop_damping_s", "damping_kd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise fail(name, f"{v!r} must be a finite number >= 0")
        for name in ("motor_mode", "weak_motor_mode"):
            v = getattr(self, name)
            if not 0 <= v <= 0xFF:
                raise fail(name, f"{v!r} must fit in a byte (0..255)")

    @property
    def lowstate_key(self) -> str:
        return f"{self.key_prefix}rt/lowstate"

    @property
    def lowcmd_key(self) -> str:
        return f"{self.key_prefix}rt/lowcmd"

    def zenoh_config(self) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        return conf


def check_slots(slots: Sequence[str | None]) -> tuple[str | None, ...]:
    slots = tuple(slots)
    if len(slots) != NUM_MOTORS:
        raise ConfigError(f"H1Driver: motor slots: expected {NUM_MOTORS} entries (null for an unused slot), got {len(slots)}")
    seen: set[str] = set()
    for i, name in enumerate(slots):
        if name is None:
            continue
        if not isinstance(name, str) or not name:
            raise ConfigError(f"H1Driver: motor slot {i}: {name!r} is not a joint name or null")
        if name in seen:
            raise ConfigError(f"H1Driver: motor slot {i}: joint {name!r} appears twice")
        seen.add(name)
    if WAIST_JOINT not in seen:
        raise ConfigError(f"H1Driver: motor slots: {WAIST_JOINT!r} missing (needed to move the IMU to the pelvis)")
    return slots


class H1Driver(Driver):
    """``slots``: joint name per hardware motor index (20 entries, None where unused).
    ``joint_names`` (and every RobotState/JointCommand array) is the used slots in order."""

    def __init__(self, slots: Sequence[str | None] = H1_MOTOR_SLOTS, config: H1ZenohConfig | None = None):
        slots = check_slots(slots)
        self.config = config if config is not None else H1ZenohConfig()
        self.config.validate("H1Driver config")  # from_dict did this already; direct construction did not
        self.config.remote.validate("H1Driver config", "remote")
        self.slots = slots
        self.joint_names = tuple(n for n in slots if n is not None)
        self._idx = np.array([i for i, n in enumerate(slots) if n is not None])
        self._waist = self.joint_names.index(WAIST_JOINT)
        self._reader = LowStateCoreReader(self._idx)
        cmd = LowCmd.idle(self.config.motor_mode)
        cmd.mode[list(WEAK_MOTOR_SLOTS)] = self.config.weak_motor_mode
        self._encoder = LowCmdEncoder(cmd)
        # rows q, dq, tau, kp, kd per slot; unused slots keep the idle targets for good
        self._targets = np.vstack((cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd))
        self._damping = JointCommand.damping(len(self.joint_names), self.config.damping_kd)
        d = self._damping
        self._damping_rows = np.vstack((d.q, d.dq, d.tau_ff, d.kp, d.kd))
        self._rows = CommandRows(len(self.joint_names), ("q", "dq", "tau_ff", "kp", "kd"))

        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._sub: zenoh.Subscriber | None = None
        self._pub: zenoh.Publisher | None = None
        self._started_at = 0.0
        self._latest: RobotState | None = None
        self._latest_payload: bytes | None = None
        self._latest_msg: LowState | None = None  # decoded from _latest_payload on demand
        self._fresh = False
        self._last_stamp: float | None = None
        self._last_tick: int | None = None
        self._tick_step: int | None = None
        self._late_run = 0
        self._remote: RemoteState | None = None
        self._request: ModeRequest | None = None
        self._operator_velocity = (0.0, 0.0, 0.0)  # last one handed out by poll_operator
        self._counts = dict.fromkeys(
            ("received", "accepted", "tick_zero", "dropped", "late", "resyncs", "sent", "publish_errors", "bad_commands"), 0
        )
        self._rejected = dict.fromkeys(REJECT_REASONS, 0)
        self._pending: dict[tuple[str, str], list] = {}  # (source, kind) -> [count, last message]

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        if self._session is not None:
            return
        cfg = self.config
        try:
            session = zenoh.open(cfg.zenoh_config())
        except zenoh.ZError as e:
            raise H1TransportError(f"H1Driver: cannot open zenoh session ({cfg.mode}, connect {list(cfg.connect)}): {e}") from e
        self._started_at = time.monotonic()
        self._session = session
        self._pub = session.declare_publisher(
            cfg.lowcmd_key, priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.DROP
        )
        self._sub = session.declare_subscriber(cfg.lowstate_key, self._on_sample)

    def stop(self) -> None:
        """Damping for ``stop_damping_s`` (sent every ``stop_period_s``), then close. Nothing is sent
        if no valid rt/lowstate ever arrived: the take-over rule (another controller may hold the
        robot; pimd commands only a robot it has heard)."""
        if self._session is None:
            return
        cfg = self.config
        if not self._counts["accepted"]:
            log.warning("H1 never sent a valid rt/lowstate: no exit damping sent")
            sends = 0
        else:
            sends = int(cfg.stop_damping_s / cfg.stop_period_s + 1e-9) + 1  # at t = 0, period, ..., stop_damping_s
        t0 = time.monotonic()
        for k in range(sends):
            if k:
                time.sleep(max(0.0, t0 + k * cfg.stop_period_s - time.monotonic()))
            self.write(self._damping)
        session, self._session, self._sub, self._pub = self._session, None, None, None
        session.close()

    # ---------------------------------------------------------------- state in
    def _on_sample(self, sample: zenoh.Sample) -> None:
        stamp = time.monotonic()
        try:
            self.ingest_lowstate(sample.payload.to_bytes(), stamp)
        except Exception as e:  # a bug must show up as a fault, not die on zenoh's thread
            self._reject("internal", f"LowState_: {type(e).__name__}: {e}")

    def ingest_lowstate(self, payload: bytes, stamp: float) -> None:
        """Validate one ``rt/lowstate`` sample and make it the newest state (zenoh's
        callback calls this; tests and benchmarks may too)."""
        with self._lock:
            self._counts["received"] += 1
        try:
            core = self._reader.read(payload, self.config.check_state_crc)
            if core.tick == 0:  # robot not ready: Unitree's take-over rule waits for tick != 0
                with self._lock:
                    self._counts["tick_zero"] += 1
                return
            state = self._to_state(core, stamp)
        except CodecError as e:
            self._reject(e.reason, str(e))
            return
        remote = decode_remote(core.wireless_remote)
        with self._lock:
            if not self._advance_tick(core.tick):
                return
            self._counts["accepted"] += 1
            # a button already held when the first sample arrives asks for nothing: only a press does
            request = mode_request(self._remote, remote) if self._remote is not None else None
            if request is not None and self._request is not ModeRequest.DAMP:
                self._request = request
            self._remote = remote
            self._latest, self._fresh, self._last_stamp = state, True, stamp
            self._latest_payload, self._latest_msg = bytes(payload), None  # no-op for zenoh's bytes

    def _advance_tick(self, tick: int) -> bool:
        """Tick bookkeeping (lock held). False for a sample that is not newer than the last."""
        c = self._counts
        if self._last_tick is not None:
            delta = (tick - self._last_tick) & 0xFFFFFFFF
            if delta == 0 or delta >= 1 << 31:
                c["late"] += 1
                self._late_run += 1
                if self._late_run < RESYNC_AFTER:
                    return False
                c["resyncs"] += 1
                self._tick_step = None
                self._add_pending(STATE_SOURCE, "tick_resync", f"LowState_: tick went back to {tick} (last {self._last_tick}): counter restarted")
            else:
                # the nominal step is the smallest advance seen; a larger one means lost samples
                if self._tick_step is None or delta < self._tick_step:
                    self._tick_step = delta
                c["dropped"] += delta // self._tick_step - 1
        self._late_run = 0
        self._last_tick = tick
        return True

    def _to_state(self, core: LowStateCore, stamp: float) -> RobotState:
        block = core.motors
        if not np.isfinite(block).all():  # checked in float32: casting a signalling NaN would warn
            row, col = np.argwhere(~np.isfinite(block))[0]
            name, value = ("q", "dq", "tau_est")[row], block[row, col].item()
            raise DecodeError(f"LowState_: field motor_state[{self._idx[col]}].{name} is {value}", f"motor.{name}", value)
        beyond = np.abs(block) > _PLAUSIBLE_MOTOR
        if beyond.any():
            row, col = np.argwhere(beyond)[0]
            name, value = ("q", "dq", "tau_est")[row], block[row, col].item()
            raise DecodeError(f"LowState_: field motor_state[{self._idx[col]}].{name} is {value:.6g}, beyond "
                              f"{_PLAUSIBLE_MOTOR[row, 0]:g}: garbled", f"motor.{name}", value)
        block = block.astype(np.float64)
        w, x, y, z, gx, gy, gz, ax, ay, az = core.imu
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not abs(norm - 1.0) < 0.1:  # also catches NaN
            raise DecodeError(f"LowState_: field imu.quaternion has norm {norm} ({[w, x, y, z]})", "imu.quaternion", norm)
        if not all(abs(v) <= PLAUSIBLE_GYRO for v in (gx, gy, gz)) or not all(abs(v) <= PLAUSIBLE_ACC for v in (ax, ay, az)):
            raise DecodeError(f"LowState_: field imu gyroscope/accelerometer not finite or beyond {PLAUSIBLE_GYRO:g} rad/s / "
                              f"{PLAUSIBLE_ACC:g} m/s^2 (garbled): {[gx, gy, gz, ax, ay, az]}", "imu", 0.0)
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        # Torso -> pelvis: R_pelvis = R_torso * Rz(q)^T, omega_p = Rz(q) omega_t - (0, 0, dq),
        # acc_p = Rz(q) acc_t (lever-arm terms of the IMU offset are left in: they need
        # the angular acceleration, which is not measured).
        qw, dqw = float(block[0, self._waist]), float(block[1, self._waist])
        hc, hs = math.cos(0.5 * qw), math.sin(0.5 * qw)
        c, s = math.cos(qw), math.sin(qw)
        pelvis = ImuState(
            quat=np.array((w * hc + z * hs, x * hc - y * hs, y * hc + x * hs, z * hc - w * hs)),
            gyro=np.array((c * gx - s * gy, s * gx + c * gy, gz - dqw)),
            acc=np.array((c * ax - s * ay, s * ax + c * ay, az)),
        )
        return RobotState(stamp=stamp, q=block[0], dq=block[1], tau=block[2], imu=pelvis, seq=core.tick)

    def read(self) -> RobotState | None:
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            return self._latest

    def lowstate(self) -> LowState | None:
        """The newest accepted sample, fully decoded (foot force, battery, temperatures...)."""
        with self._lock:
            payload, msg = self._latest_payload, self._latest_msg
        if msg is None and payload is not None:
            msg = decode_lowstate(payload)  # passed the same checks already: cannot fail
            with self._lock:
                if self._latest_payload is payload:
                    self._latest_msg = msg
        return msg

    # ---------------------------------------------------------------- operator input
    def remote(self) -> RemoteState | None:
        """The wireless remote as of the newest accepted sample (None before the first)."""
        return self._remote

    def poll_mode_request(self) -> ModeRequest | None:
        """The latest button request since the last call (damp is never overwritten)."""
        with self._lock:
            request, self._request = self._request, None
        return request

    def velocity_command(self) -> tuple[float, float, float]:
        """(vx, vy, yaw rate) from the sticks; zeros while the state (and so the remote) is stale."""
        remote, last = self._remote, self._last_stamp
        if remote is None or last is None or time.monotonic() - last > self.config.state_timeout_s:
            return (0.0, 0.0, 0.0)
        return velocity(remote, self.config.remote)

    def poll_operator(self) -> list[tuple[str, object]]:
        """The remote as operator input: a button request, and the stick velocity whenever it
        changes (sticks at rest never override a velocity set elsewhere; a stale remote reads
        as centred, so losing it stops the robot)."""
        out: list[tuple[str, object]] = []
        request = self.poll_mode_request()
        if request is not None:
            out.append(("request", request.value))
        v = self.velocity_command()
        if v != self._operator_velocity:
            self._operator_velocity = v
            out.append(("velocity", v))
        return out

    # ---------------------------------------------------------------- command out
    def write(self, cmd: JointCommand) -> None:
        rows = self._rows(cmd)
        if rows is None:
            self._note(CMD_SOURCE, "bad_command", f"LowCmd_: q, dq, tau_ff, kp, kd must be finite numbers within "
                       f"±{COMMAND_VALUE_MAX:g} of shape ({len(self.joint_names)},), got shapes "
                       f"{self._rows.shapes(cmd)}: sent damping")
            with self._lock:
                self._counts["bad_commands"] += 1
            rows = self._damping_rows
        self._targets[:, self._idx] = rows
        payload = self._encoder.encode_targets(self._targets)
        pub = self._pub
        try:
            if pub is None:
                raise RuntimeError("driver not started")
            pub.put(payload)
        except (zenoh.ZError, RuntimeError) as e:
            self._note(CMD_SOURCE, "publish", f"LowCmd_: publish on {self.config.lowcmd_key!r} failed: {e}")
            with self._lock:
                self._counts["publish_errors"] += 1
            return
        with self._lock:
            self._counts["sent"] += 1

    # ---------------------------------------------------------------- faults and counters
    def _add_pending(self, source: str, kind: str, message: str) -> None:
        # lock held by the caller
        entry = self._pending.setdefault((source, kind), [0, ""])
        entry[0] += 1
        entry[1] = message

    def _note(self, source: str, kind: str, message: str) -> None:
        with self._lock:
            self._add_pending(source, kind, message)

    def _reject(self, reason: str, message: str) -> None:
        with self._lock:
            self._rejected[reason] += 1
        self._note(STATE_SOURCE, reason, message)

    def poll_faults(self) -> list[Fault]:
        """One fault per (source, kind) seen since the last call (value = how many, message =
        the last one), plus ``stale`` on every call while no valid lowstate came for longer
        than ``state_timeout_s`` (value = age in seconds; counted from start before the first)."""
        with self._lock:
            pending, self._pending = self._pending, {}
            last = self._last_stamp
        faults = [Fault(src, kind, float(count), msg) for (src, kind), (count, msg) in pending.items()]
        if self._session is not None:
            age = time.monotonic() - (last if last is not None else self._started_at)
            if age > self.config.state_timeout_s:
                what = "no valid rt/lowstate yet" if last is None else "no valid rt/lowstate"
                faults.append(Fault(STATE_SOURCE, "stale", age, f"{what} for {age:.3f} s (timeout {self.config.state_timeout_s} s)"))
        return faults

    def stats(self) -> dict:
        with self._lock:
            return {**self._counts, "rejected": dict(self._rejected), "tick_step": self._tick_step, "last_tick": self._last_tick}


def make_driver(robot: RobotConfig, endpoints: dict | None = None) -> H1Driver:
    """The daemon's factory: ``transports.zenoh`` of the robot config, with the keys of an
    endpoints file (``pimd-emulate --write-endpoints``) on top; damping from ``stand``."""
    data = {"damping_kd": robot.stand.damping_kd, **robot.transports.get("zenoh", {})}
    where, path = robot.source or f"{robot.robot} robot config", "transports.zenoh"
    if endpoints:
        data.update({k: v for k, v in endpoints.items() if k not in ("robot", "transport")})
        where, path = f"{where} + endpoints file", ""
    return H1Driver(robot.hardware_joints, from_dict(H1ZenohConfig, data, where, path))
