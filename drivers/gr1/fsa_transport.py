"""Fourier FSA actuators over UDP (fast binary protocol), all of them through one socket.

Per tick: ``request_state`` sends every actuator its read request, ``take`` handles whatever
has arrived (non-blocking; True once every actuator answered), ``finish`` closes the tick at
its deadline and returns the readings, marking who did not answer; ``send`` sends setpoints.
Replies are matched to actuators by source address; one that arrives after its tick's deadline
is dropped as stale (the next tick asks again). A state reply longer than its layout is taken,
its trailing bytes ignored and counted (``trailing``), as Fourier's SDK reads the first 13 bytes
of a 0x1A reply; lines about a missing reply say what came from that actuator instead. Values are SI in motor space (see
:mod:`motor_space`): degrees, amperes and the actuator's direction/offset stay in here.

Nothing here raises after ``open``: bad datagrams, lost replies and actuator error codes are
counted and noted in the FaultLog, source ``fsa:<joint>``.
"""
from __future__ import annotations

import collections
import math
import socket
import struct
import time
from typing import NamedTuple

import numpy as np

from pimd.drivers.gr1.config import FsaTransportConfig
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.fsa_protocol import FsaCommand, decode_error_reply, encode_request
from pimd.drivers.gr1.polling import wait_readable
from pimd.errors import PimdError

_DEG = math.pi / 180.0
_ERROR_LENGTH = 5
# Datagrams one take() handles at most: far above a tick's two per actuator, so a flood (a stranger,
# a babbling actuator) ends the tick at its deadline instead of keeping the control loop reading
DRAIN_BASE, DRAIN_PER_ACTUATOR = 64, 8
# Beyond these a reply that decoded to finite numbers is still garbage (random bytes read as float32).
PLAUSIBLE = {"position_deg": 1e4, "velocity_dps": 1e5, "current_a": 1e3, "torque_nm": 1e4}

# The tick's own encoders and decoders: the layouts of fsa_protocol, without its per-call checks
# and labels (the driver hands over finite values; replies are checked here).
_POSITION_SETPOINT = struct.Struct(">Bfff")
_CURRENT_SETPOINT = struct.Struct(">Bf")
_PD_SETPOINT = struct.Struct(">Bf")
_PD_GAINS = struct.Struct(">Bff")
_PVC = struct.Struct(">Bfff")
_PVCT = struct.Struct(">Bffff")
_SETPOINTS = {FsaCommand.POSITION_SETPOINT: _POSITION_SETPOINT, FsaCommand.CURRENT_SETPOINT: _CURRENT_SETPOINT,
              FsaCommand.PD_SETPOINT: _PD_SETPOINT, FsaCommand.PD_GAINS: _PD_GAINS}

_MODE = {FsaCommand.POSITION_MODE: encode_request(FsaCommand.POSITION_MODE),
         FsaCommand.CURRENT_MODE: encode_request(FsaCommand.CURRENT_MODE),
         FsaCommand.PD_MODE: encode_request(FsaCommand.PD_MODE)}


def tally(seen: collections.Counter) -> str:
    """'9-byte reply x3, error code 0' (most frequent first, at most four kinds)."""
    parts = [f"{what} x{n}" if n > 1 else what for what, n in seen.most_common(4)]
    return ", ".join(parts) + (" ..." if len(seen) > 4 else "")


class FsaTransportError(PimdError):
    """The actuators could not be brought up (no reply in discovery, socket not bound)."""


class MotorReadings(NamedTuple):
    """Motor space, hardware order. Entries not ``fresh`` this tick hold the last good values."""

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    fresh: np.ndarray  # bool


class FsaTransport:
    def __init__(self, joints: tuple[str, ...], cfg: FsaTransportConfig, faults: FaultLog):
        self.joints = joints
        self.cfg = cfg
        self.faults = faults
        acts = [cfg.actuators[j] for j in joints]
        self.n = n = len(joints)
        self.addresses = [(a.ip, a.port) for a in acts]
        self._index = {addr: i for i, addr in enumerate(self.addresses)}
        self._sources = [f"fsa:{j}" for j in joints]
        self._sign = np.array([float(a.direction) for a in acts])
        self._offset = np.array([a.offset for a in acts])
        self._kt = np.array([a.torque_constant for a in acts])
        self.v2 = cfg.firmware == "v2"
        self._read = encode_request(FsaCommand.READ_PVCT if self.v2 else FsaCommand.READ_PVC)
        self._state_length = 17 if self.v2 else 13
        self._drain_limit = DRAIN_BASE + DRAIN_PER_ACTUATOR * n
        self._layout = _PVCT if self.v2 else _PVC
        self.sock: socket.socket | None = None
        self.q, self.dq, self.tau = np.zeros(n), np.zeros(n), np.zeros(n)
        self._fresh = np.zeros(n, dtype=bool)
        self._waiting = np.zeros(n, dtype=bool)
        self._mode: list[FsaCommand | None] = [None] * n
        self._gains: list[tuple[float, float] | None] = [None] * n
        self.ticks = 0
        self.error_codes: dict[str, int] = {}
        # what came from each actuator since the tick's request that was not its state, and from strangers
        self._heard: list[collections.Counter] = [collections.Counter() for _ in range(n)]
        self._strangers: collections.Counter = collections.Counter()
        self.counts = dict.fromkeys(("requests", "replies", "late", "timeouts", "short", "trailing", "nan",
                                     "implausible", "unknown_source", "error_replies", "sent", "send_errors"), 0)

    # -- lifecycle -----------------------------------------------------------------------------
    def open(self) -> None:
        """Find every actuator (read its state, a few tries), clear faults, select the mode with
        zero torque, enable."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        bind = "127.0.0.1" if self.addresses and self.addresses[0][0].startswith("127.") else self.cfg.bind_ip
        try:
            sock.bind((bind, 0))
        except OSError as e:
            sock.close()
            raise FsaTransportError(f"GR-1 FSA: cannot bind a UDP socket on {bind}: {e}") from None
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock = sock
        missing = np.ones(self.n, dtype=bool)
        heard = [collections.Counter() for _ in range(self.n)]
        strangers: collections.Counter = collections.Counter()
        for _ in range(self.cfg.discovery_tries):
            self.request_state()
            self.wait(time.monotonic() + self.cfg.discovery_timeout_s)
            missing &= ~self.finish(quiet=True).fresh
            for i in range(self.n):
                heard[i] += self._heard[i]
            strangers += self._strangers
            if not missing.any():
                break
        if missing.any():
            names = [f"{self.joints[i]} ({self.addresses[i][0]}:{self.addresses[i][1]}: {tally(heard[i]) or 'nothing'})"
                     for i in np.flatnonzero(missing)]
            others = (f"; from addresses that are no actuator: {tally(strangers)}" if strangers
                      else "; nothing came from any other address" if not any(heard) else "")
            bound = f"{bind}:{sock.getsockname()[1]}"
            self.close(disable=False)
            raise FsaTransportError(f"GR-1 FSA: no state reply from {len(names)} of {self.n} actuators after "
                                    f"{self.cfg.discovery_tries} tries, bound to {bound}: "
                                    f"{', '.join(names[:6])}{' ...' if len(names) > 6 else ''}{others}")
        zero_torque = (self.q, np.zeros(self.n), np.zeros(self.n), np.zeros(self.n), np.zeros(self.n))
        for i in range(self.n):
            self._sendto(i, encode_request(FsaCommand.CLEAR_FAULT))
        self.send(*zero_torque, refresh=True)
        for i in range(self.n):
            self._sendto(i, encode_request(FsaCommand.ENABLE))

    def close(self, disable: bool = True) -> None:
        if self.sock is None:
            return
        if disable:
            for _ in range(2):  # a lost datagram must not leave an actuator powered
                for i in range(self.n):
                    self._sendto(i, encode_request(FsaCommand.DISABLE))
        self.sock.close()
        self.sock = None


    # -- reading -------------------------------------------------------------------------------
    def request_state(self) -> None:
        for h in self._heard:
            h.clear()
        self._strangers.clear()
        self._receive_all(stale=True)  # what came after the last deadline: too old now (told if this tick's is lost)
        poll_errors = self.ticks % self.cfg.error_poll_ticks == 0
        self.ticks += 1
        self._fresh[:] = False
        read_error = encode_request(FsaCommand.READ_ERROR)
        for i in range(self.n):
            self._waiting[i] = self._sendto(i, self._read)
            if poll_errors:
                self._sendto(i, read_error)
        self.counts["requests"] += int(self._waiting.sum())

    def take(self) -> bool:
        self._receive_all(stale=False)
        return not self._waiting.any()

    def wait(self, deadline: float) -> bool:
        """Handle replies until all are in or the deadline passes; True if all are in."""
        while not self.take():
            if not wait_readable([self.sock.fileno()], deadline) and time.monotonic() >= deadline:
                return False
        return True

    def finish(self, quiet: bool = False) -> MotorReadings:
        lost = np.flatnonzero(self._waiting)
        if not quiet:
            self.counts["timeouts"] += len(lost)
            for i in lost:
                got = tally(self._heard[i])
                self.faults.note(self._sources[i], "timeout", f"FSA {self.joints[i]}: no state reply from "
                                 f"{self.addresses[i][0]}:{self.addresses[i][1]} within {self.cfg.reply_timeout_s * 1e3:.1f} ms"
                                 f" ({'it sent: ' + got if got else 'nothing from it'})")
        self._waiting[:] = False
        return MotorReadings(self.q, self.dq, self.tau, self._fresh.copy())

    def _receive_all(self, stale: bool) -> None:
        sock = self.sock
        for _ in range(self._drain_limit):
            try:
                data, addr = sock.recvfrom(128)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self.faults.note("fsa:socket", "receive_error", f"FSA: {e}")
                return
            i = self._index.get(addr)
            if i is None:
                self.counts["unknown_source"] += 1
                self._strangers[f"{len(data)} bytes from {addr[0]}:{addr[1]}"] += 1
                self.faults.note("fsa:socket", "unknown_source", f"FSA: {len(data)}-byte datagram from {addr[0]}:{addr[1]}, "
                                 "not a configured actuator")
                continue
            self._handle(i, data, stale)

    def _handle(self, i: int, data: bytes, stale: bool) -> None:
        src, name = self._sources[i], self.joints[i]
        if len(data) == _ERROR_LENGTH:  # error codes are news whenever they come
            code = decode_error_reply(data)
            self.counts["error_replies"] += 1
            self._heard[i][f"error code {code}"] += 1
            if code != self.error_codes.get(name, 0):
                self.error_codes[name] = code
            if code:
                self.faults.note(src, "error_code", f"FSA {name}: error code {code} (0x{code & 0xFFFFFFFF:08X})", float(code))
            return
        if len(data) < self._state_length:
            self.counts["short"] += 1
            self._heard[i][f"{len(data)}-byte reply"] += 1
            self.faults.note(src, "short", f"FSA {name}: {len(data)}-byte reply, expected {self._state_length} "
                             f"(state) or {_ERROR_LENGTH} (error code)")
            return
        if stale or not self._waiting[i]:
            self.counts["late"] += 1
            self._heard[i]["late or repeated state reply"] += 1
            return
        values = self._layout.unpack_from(data)[1:]
        for field, v in zip(PLAUSIBLE, values):
            if not math.isfinite(v):
                self.counts["nan"] += 1
                self._heard[i][f"state reply with {field} {v!r}"] += 1
                self.faults.note(src, "nan", f"FSA {name}: reply {field} is {v!r}, not a finite number")
                return
            if abs(v) > PLAUSIBLE[field]:
                self.counts["implausible"] += 1
                self._heard[i][f"state reply with {field} {v:.3g}"] += 1
                self.faults.note(src, "implausible", f"FSA {name}: reply {field} {v:.6g} is beyond {PLAUSIBLE[field]:g}: garbled")
                return
        s = self._sign[i]
        self.q[i] = s * values[0] * _DEG + self._offset[i]
        self.dq[i] = s * values[1] * _DEG
        self.tau[i] = s * (values[3] if self.v2 else values[2] * self._kt[i])
        self._fresh[i] = True
        self._waiting[i] = False
        self.counts["replies"] += 1
        if len(data) > self._state_length:
            self.counts["trailing"] += 1

    # -- writing -------------------------------------------------------------------------------
    def send(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray, tau: np.ndarray,
             refresh: bool = False) -> None:
        """Setpoints for every actuator (motor space, SI, finite). v1: kp > 0 -> position mode
        (setpoint, velocity and current feed-forward; the actuator's own gains), kp = 0 -> current
        mode with kd (dq - dq_measured) + tau from this tick's reading. v2: PD gains when they
        change, then the PD setpoint. Modes and gains are re-sent every ``error_poll_ticks``."""
        refresh = refresh or self.ticks % self.cfg.error_poll_ticks == 1
        sign, kt = self._sign, self._kt
        pos_deg = (sign * (q - self._offset) / _DEG).tolist()
        cfg = self.cfg
        if self.v2:
            for i in range(self.n):
                if self._mode[i] is not FsaCommand.PD_MODE or refresh:
                    self._sendto(i, _MODE[FsaCommand.PD_MODE])
                    self._mode[i] = FsaCommand.PD_MODE
                gains = (float(kp[i]) * cfg.pd_kp_scale, float(kd[i]) * cfg.pd_kd_scale)
                if gains != self._gains[i] or refresh:
                    self._setpoint(i, FsaCommand.PD_GAINS, *gains)
                    self._gains[i] = gains
                self._setpoint(i, FsaCommand.PD_SETPOINT, pos_deg[i])
            return
        vel_dps = (sign * dq / _DEG).tolist()
        ff_a = (sign * tau / kt).tolist()
        damp_a = (sign * (kd * (dq - self.dq) + tau) / kt).tolist()
        for i in range(self.n):
            mode = FsaCommand.POSITION_MODE if kp[i] > 0 else FsaCommand.CURRENT_MODE
            if mode is not self._mode[i] or refresh:
                self._sendto(i, _MODE[mode])
                self._mode[i] = mode
            if mode is FsaCommand.POSITION_MODE:
                self._setpoint(i, FsaCommand.POSITION_SETPOINT, pos_deg[i], vel_dps[i], ff_a[i])
            else:
                self._setpoint(i, FsaCommand.CURRENT_SETPOINT, damp_a[i])

    def _setpoint(self, i: int, command: FsaCommand, *values: float) -> None:
        try:
            payload = _SETPOINTS[command].pack(command, *values)
        except (OverflowError, struct.error) as e:  # beyond float32: the actuator keeps its last setpoint
            self.faults.note(self._sources[i], "bad_command", f"FSA {self.joints[i]}: 0x{command:02X} {values!r}: {e}")
            return
        self._sendto(i, payload)

    def _sendto(self, i: int, payload: bytes) -> bool:
        try:
            self.sock.sendto(payload, self.addresses[i])
        except OSError as e:
            self.counts["send_errors"] += 1
            self.faults.note(self._sources[i], "send_error", f"FSA {self.joints[i]}: send to "
                             f"{self.addresses[i][0]}:{self.addresses[i][1]} failed: {e}")
            return False
        self.counts["sent"] += 1
        return True

    def stats(self) -> dict:
        return {"transport": "fsa-udp", "firmware": self.cfg.firmware, **self.counts,
                "error_codes": {k: v for k, v in self.error_codes.items() if v}}
