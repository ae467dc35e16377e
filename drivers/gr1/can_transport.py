"""MIT-mode CAN actuators through python-can: SocketCAN on a robot (``interface: socketcan``),
an slcan serial adapter (pimd-emulate presents one on a pseudo-terminal), or python-can's
``virtual`` bus in tests. Several buses; each motor names its bus, id and motor model (ranges).

The protocol has no read request: a motor answers every command with its state. With ``poll``
on, each tick ``request_state`` re-sends each motor the last command it got (the same targets:
harmless) and the answers are this tick's state, collected by ``wait`` / ``finish`` like the FSA
transport's; ``send`` then sends the new command, whose answers arrive after the tick and are
dropped at the next ``request_state``. With ``poll`` off the answers to ``send`` are the next
tick's state (a tick with no command before it polls). Replies are matched by the motor id in
their first data byte.

Each bus's python-can calls run on its own thread (:class:`BusWorker`): the control thread only
queues frames and handles what arrived. python-can's slcan interface spends tens of
microseconds per byte, which would otherwise be spent inside the tick.

Between two ticks a bus's inbox holds at most what the bus can carry in one 20 ms tick at its
bitrate (about 160 frames at 1 Mbit/s), as a controller's receive queue is bounded: frames past
that are dropped, counted (``inbox_dropped``) and noted as ``inbox_overflow`` (a babbling node,
a stalled control thread).

Nothing here raises after ``open``: lost replies, unknown ids, wrong lengths and error frames
are counted and noted (``can:<joint>`` / ``can:<bus>``); a failed send or receive is a
``bus_error``, which makes safety damp. Lines about a missing reply say what came instead.
"""
from __future__ import annotations

import collections
import math
import os
import select
import threading
import time
from collections.abc import Callable, Iterable

import can
import numpy as np

from pimd.drivers.gr1.config import CanTransportConfig
from pimd.drivers.gr1.faults import FaultLog
from pimd.drivers.gr1.fsa_transport import MotorReadings, tally
from pimd.drivers.gr1.mit_can import (ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, POSITION_BITS, REPLY_LENGTH, SET_ZERO,
                                      TORQUE_BITS, VELOCITY_BITS, pack_command)
from pimd.errors import PimdError

BusFactory = Callable[..., can.BusABC]
POLL_SLICE_S = 0.0005  # a bus without a file descriptor (virtual) is polled this often
IDLE_WAIT_S = 0.1  # a worker with nothing to do wakes this often to notice a stop
CLOSE_FLUSH_S = 0.5  # close(): how long queued frames (exit motor mode) may take to go out
TICK_S = 0.02  # the control period (policies run at 50 Hz): the inbox's window
FRAME_BITS = 125  # a standard-id frame with 8 data bytes and typical bit stuffing, with its inter-frame space
_FIELDS = ("position", "velocity", "kp", "kd", "torque")
_BITS = np.array([16, 12, 12, 12, 12])
_TOP = (1 << _BITS) - 1


class CanTransportError(PimdError):
    """A bus could not be opened, or motors did not answer when entering motor mode."""


def inbox_limit(bitrate: int) -> int:
    """Frames a bus at ``bitrate`` carries in one tick, at most."""
    return max(1, math.ceil(bitrate * TICK_S / FRAME_BITS))


class BusWorker:
    """One bus's I/O: frames queued by the control thread go out in order; frames and errors that
    come in are queued for it (``inbox``: can.Message, or (where, exception)), ``limit`` at most:
    past that they are dropped and counted (``dropped``, written by this thread only)."""

    def __init__(self, name: str, bus: can.BusABC, arrived: threading.Event, limit: int):
        self.name = name
        self.bus = bus
        self.arrived = arrived
        self.limit = limit
        self.dropped = 0
        self.outbox: collections.deque = collections.deque()
        self.inbox: collections.deque = collections.deque()
        try:
            self.fd: int | None = bus.fileno()
        except (NotImplementedError, can.CanError):
            self.fd = None
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._stop = False
        self._thread = threading.Thread(target=self._run, name=f"gr1-can-{name}", daemon=True)
        self._thread.start()

    def send(self, msg: can.Message) -> None:
        self.outbox.append(msg)
        self._wake()

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except BlockingIOError:  # the pipe is full of wake-ups already
            pass

    def flushed(self, deadline: float) -> bool:
        while self.outbox and time.monotonic() < deadline:
            time.sleep(0.001)
        return not self.outbox

    def stop(self) -> None:
        self._stop = True
        self._wake()
        self._thread.join(timeout=2.0)
        os.close(self._wake_r)
        os.close(self._wake_w)

    def _run(self) -> None:
        while not self._stop:
            while self.outbox:
                msg = self.outbox.popleft()
                try:
                    self.bus.send(msg)
                except Exception as e:  # noqa: BLE001 - see _receive
                    self._put(("send", e))
            self._receive(0.0)
            if self.outbox or self._stop:
                continue
            if self.fd is None:
                self._receive(POLL_SLICE_S)
                continue
            try:
                ready, _, _ = select.select([self.fd, self._wake_r], [], [], IDLE_WAIT_S)
            except (OSError, ValueError) as e:
                self._put(("select", e))
                time.sleep(IDLE_WAIT_S)
                continue
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 4096)
                except BlockingIOError:
                    pass

    def _receive(self, timeout: float) -> None:
        while True:
            try:
                msg = self.bus.recv(timeout)
            except Exception as e:  # noqa: BLE001 - anything escaping ends this thread and with it the bus
                # python-can's parsers raise more than CanError on garbled input (slcan: ValueError on bad
                # hex, IndexError on a cut line): a bus_error for safety, and the worker carries on
                self._put(("receive", e))
                return
            if msg is None:
                return
            self._put(msg)
            timeout = 0.0

    def _put(self, item) -> None:
        if len(self.inbox) >= self.limit:  # a full receive queue loses the new frame, as a controller's does
            self.dropped += 1
            return
        self.inbox.append(item)
        self.arrived.set()


class CanTransport:
    def __init__(self, joints: tuple[str, ...], cfg: CanTransportConfig, faults: FaultLog,
                 bus_factory: BusFactory = can.Bus):
        self.joints = joints
        self.cfg = cfg
        self.faults = faults
        self._bus_factory = bus_factory
        motors = [cfg.motors[j] for j in joints]
        self.n = n = len(joints)
        self.bus_names = tuple(dict.fromkeys(m.bus for m in motors))
        self._bus_of = [self.bus_names.index(m.bus) for m in motors]
        self._ids = [m.id for m in motors]
        self._index = {(self._bus_of[i], m.id): i for i, m in enumerate(motors)}
        models = [cfg.models[m.model] for m in motors]
        ranges = [mdl.ranges() for mdl in models]
        # per field (rows: position, velocity, kp, kd, torque) and motor: the command's wire range
        self._lo = np.array([[getattr(r, f)[0] for r in ranges] for f in _FIELDS]).reshape(5, n)
        self._hi = np.array([[getattr(r, f)[1] for r in ranges] for f in _FIELDS]).reshape(5, n)
        # the reply's third field: torque over the torque range, or current over the current range
        self._reply_lo = np.array([mdl.reply_ranges().torque[0] for mdl in models])
        self._reply_hi = np.array([mdl.reply_ranges().torque[1] for mdl in models])
        self._tau_scale = np.array([mdl.torque_constant if mdl.reply_field == "current" else 1.0 for mdl in models])
        self._sign = np.array([float(m.direction) for m in motors])
        self._offset = np.array([m.offset for m in motors])
        self._sources = [f"can:{j}" for j in joints]
        self.workers: list[BusWorker] = []
        self._arrived = threading.Event()
        self._last = [pack_command(r, 0.0, 0.0, 0.0, 0.0, 0.0) for r in ranges]  # zero torque
        self.q, self.dq, self.tau = np.zeros(n), np.zeros(n), np.zeros(n)
        self._fresh = np.zeros(n, dtype=bool)
        self._waiting = np.zeros(n, dtype=bool)
        self._commanded = False  # send() since the last finish(): its answers are awaited
        self._dropped_seen = [0] * len(self.bus_names)  # per bus: the worker's drop count already reported
        # what came since the tick's request that was no reply: per motor (its id, wrong length), per bus
        self._heard: list[collections.Counter] = [collections.Counter() for _ in range(n)]
        self._bus_heard: list[collections.Counter] = [collections.Counter() for _ in self.bus_names]
        self.counts = dict.fromkeys(("requests", "replies", "drained", "timeouts", "short", "long", "unknown_id",
                                     "error_frames", "bus_errors", "sent", "command_clamped", "inbox_dropped"), 0)

    # -- lifecycle -----------------------------------------------------------------------------
    def open(self) -> None:
        self._dropped_seen = [0] * len(self.bus_names)
        for name in self.bus_names:
            kw = self.cfg.buses[name].bus_kwargs()
            try:
                bus = self._bus_factory(**kw)
            except (can.CanError, OSError, ValueError) as e:
                self.close(exit_mode=False)
                raise CanTransportError(f"GR-1 CAN: cannot open bus {name} ({kw}): {e}") from None
            self.workers.append(BusWorker(name, bus, self._arrived, inbox_limit(self.cfg.buses[name].bitrate)))
        missing = np.ones(self.n, dtype=bool)
        heard = [collections.Counter() for _ in range(self.n)]
        bus_heard = [collections.Counter() for _ in self.bus_names]
        for _ in range(self.cfg.discovery_tries):
            self._take(stale=True)
            self._forget()
            self._fresh[:] = False
            for i in range(self.n):
                self._send(i, ENTER_MOTOR_MODE)
            self._waiting[:] = True
            self.wait(time.monotonic() + self.cfg.discovery_timeout_s)
            missing &= ~self.finish(quiet=True).fresh
            for mine, theirs in zip((*heard, *bus_heard), (*self._heard, *self._bus_heard)):
                mine += theirs
            if not missing.any():
                break
        if missing.any():
            names = [f"{self.joints[i]} ({self.bus_names[self._bus_of[i]]} id {self._ids[i]}: {tally(heard[i]) or 'nothing'})"
                     for i in np.flatnonzero(missing)]
            buses = "; ".join(f"on {name}: {tally(h)}" for name, h in zip(self.bus_names, bus_heard) if h)
            self.close()
            raise CanTransportError(f"GR-1 CAN: no answer to 'enter motor mode' from {len(names)} of {self.n} motors "
                                    f"after {self.cfg.discovery_tries} tries: {', '.join(names[:6])}{' ...' if len(names) > 6 else ''}"
                                    + (f"; {buses}" if buses else ""))

    def close(self, exit_mode: bool = True) -> None:
        if not self.workers:  # never opened, or closed already
            return
        if exit_mode:
            for _ in range(2):
                for i in range(self.n):
                    self._send(i, EXIT_MOTOR_MODE)
            deadline = time.monotonic() + CLOSE_FLUSH_S
            for w in self.workers:
                w.flushed(deadline)
        for w in self.workers:
            w.stop()
            try:
                w.bus.shutdown()
            except (can.CanError, OSError) as e:
                self.faults.note(f"can:{w.name}", "bus_error", f"CAN {w.name}: shutdown failed: {e}")
        self._take(stale=True)  # errors the workers saw last
        self.workers = []

    def zero(self, joints: Iterable[str]) -> None:
        """Make the named motors' present position their zero (for calibration; never automatic)."""
        for j in joints:
            self._send(self.joints.index(j), SET_ZERO)

    # -- reading -------------------------------------------------------------------------------
    def _forget(self) -> None:
        for h in (*self._heard, *self._bus_heard):
            h.clear()

    def request_state(self) -> None:
        self._fresh[:] = False
        if self._commanded and not self.cfg.poll:
            self._forget()
            return  # the answers to the last commands are this tick's state
        self._forget()
        self._take(stale=True)
        for i in range(self.n):
            self._send(i, self._last[i])
        self._waiting[:] = True
        self.counts["requests"] += self.n

    def take(self) -> bool:
        self._take(stale=False)
        return not self._waiting.any()

    def wait(self, deadline: float) -> bool:
        """Handle replies until all are in or the deadline passes; True if all are in."""
        while True:
            self._arrived.clear()
            if self.take():
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._arrived.wait(remaining)

    def finish(self, quiet: bool = False) -> MotorReadings:
        lost = np.flatnonzero(self._waiting)
        if not quiet:
            self.counts["timeouts"] += len(lost)
            for i in lost:
                b = self._bus_of[i]
                got = tally(self._heard[i]) or "nothing from it"
                if self._bus_heard[b]:
                    got += f"; on the bus: {tally(self._bus_heard[b])}"
                self.faults.note(self._sources[i], "timeout", f"CAN {self.joints[i]}: no reply from id {self._ids[i]} on "
                                 f"{self.bus_names[b]} within {self.cfg.reply_timeout_s * 1e3:.1f} ms ({got})")
        self._waiting[:] = False
        self._commanded = False
        return MotorReadings(self.q, self.dq, self.tau, self._fresh.copy())

    def _take(self, stale: bool) -> None:
        for b, w in enumerate(self.workers):
            inbox = w.inbox
            while inbox:
                item = inbox.popleft()
                if isinstance(item, can.Message):
                    self._handle(b, item, stale)
                else:
                    what, e = item
                    self.counts["bus_errors"] += 1
                    self._bus_heard[b][f"{what} failed: {e}"] += 1
                    self.faults.note(f"can:{w.name}", "bus_error", f"CAN {w.name}: {what} failed: {e}")
            dropped = w.dropped - self._dropped_seen[b]
            if dropped:
                self._dropped_seen[b] = w.dropped
                self.counts["inbox_dropped"] += dropped
                self._bus_heard[b][f"{dropped} frames dropped past the inbox's {w.limit}"] += 1
                self.faults.note(f"can:{w.name}", "inbox_overflow", f"CAN {w.name}: {dropped} frames dropped: more than "
                                 f"the {w.limit} the bus carries in a tick arrived between two reads", float(dropped))

    def _handle(self, b: int, msg: can.Message, stale: bool) -> None:
        bus = self.bus_names[b]
        if msg.is_error_frame:
            self.counts["error_frames"] += 1
            self._bus_heard[b]["error frame"] += 1
            self.faults.note(f"can:{bus}", "error_frame", f"CAN {bus}: error frame (id 0x{msg.arbitration_id:X}, "
                             f"data {bytes(msg.data).hex()})")
            return
        data = bytes(msg.data)
        if msg.is_remote_frame or msg.is_extended_id or not data:  # the protocol's frames have 11-bit ids
            self.counts["unknown_id"] += 1
            what = "remote" if msg.is_remote_frame else "extended-id" if msg.is_extended_id else "empty"
            self._bus_heard[b][f"{what} frame"] += 1
            self.faults.note(f"can:{bus}", "unknown_id", f"CAN {bus}: {what} frame id 0x{msg.arbitration_id:X}, not a reply")
            return
        i = self._index.get((b, data[0]))
        if i is None:
            self.counts["unknown_id"] += 1
            self._bus_heard[b][f"frame naming motor {data[0]}"] += 1
            self.faults.note(f"can:{bus}", "unknown_id", f"CAN {bus}: {len(data)}-byte frame id 0x{msg.arbitration_id:X} "
                             f"names motor {data[0]}, not one on this bus")
            return
        if len(data) != REPLY_LENGTH:
            kind = "short" if len(data) < REPLY_LENGTH else "long"
            self.counts[kind] += 1
            self._heard[i][f"{len(data)}-byte reply"] += 1
            self.faults.note(self._sources[i], kind, f"CAN {self.joints[i]}: {len(data)}-byte reply, expected {REPLY_LENGTH}")
            return
        if stale or not self._waiting[i]:
            self.counts["drained"] += 1
            return
        p = (data[1] << 8) | data[2]
        v = (data[3] << 4) | (data[4] >> 4)
        t = ((data[4] & 0xF) << 8) | data[5]
        lo, hi = self._lo[:, i], self._hi[:, i]
        s = self._sign[i]
        self.q[i] = s * (lo[0] + p * (hi[0] - lo[0]) / ((1 << POSITION_BITS) - 1)) + self._offset[i]
        self.dq[i] = s * (lo[1] + v * (hi[1] - lo[1]) / ((1 << VELOCITY_BITS) - 1))
        t_lo, t_hi = self._reply_lo[i], self._reply_hi[i]
        self.tau[i] = s * (t_lo + t * (t_hi - t_lo) / ((1 << TORQUE_BITS) - 1)) * self._tau_scale[i]
        self._fresh[i] = True
        self._waiting[i] = False
        self.counts["replies"] += 1

    # -- writing -------------------------------------------------------------------------------
    def command_frames(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray,
                       tau: np.ndarray) -> tuple[list[bytes], np.ndarray]:
        """Every motor's 8-byte command frame (motor space, SI, finite), packed as mit_can's
        pack_command packs them, all at once; and which motors had a value beyond their ranges."""
        x = np.array((self._sign * (q - self._offset), self._sign * dq, kp, kd, self._sign * tau))  # t_ff is torque
        clipped = np.clip(x, self._lo, self._hi)
        beyond = (clipped != x).any(axis=0)
        scaled = (clipped - self._lo) * _TOP[:, None] / (self._hi - self._lo)  # float_to_uint's order of operations
        codes = np.minimum(_TOP[:, None], np.floor(scaled + 0.5)).astype(np.int64)
        pc, vc, kc, dc, tc = codes
        special = (pc == 0xFFFF) & (vc == 0xFFF) & (kc == 0xFFF) & (dc == 0xFFF) & (tc >= 0xFFC) & (tc <= 0xFFE)
        tc = np.where(special, np.where(tc < 0xFFE, 0xFFB, 0xFFF), tc)  # never a special frame
        raw = np.stack((pc >> 8, pc & 0xFF, vc >> 4, ((vc & 0xF) << 4) | (kc >> 8), kc & 0xFF,
                        dc >> 4, ((dc & 0xF) << 4) | (tc >> 8), tc & 0xFF), axis=1).astype(np.uint8).tobytes()
        return [raw[8 * i:8 * i + 8] for i in range(self.n)], beyond

    def send(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray, tau: np.ndarray) -> None:
        """One command frame per motor. Values beyond the motor's ranges go out clamped to them,
        and are reported."""
        frames, beyond = self.command_frames(q, dq, kp, kd, tau)
        for i in np.flatnonzero(beyond):
            self.counts["command_clamped"] += 1
            values = (q[i], dq[i], kp[i], kd[i], tau[i])
            self.faults.note(self._sources[i], "command_clamped", f"CAN {self.joints[i]}: command (q, dq, kp, kd, tau) = "
                             f"{tuple(round(float(v), 4) for v in values)} beyond the motor's ranges: clamped")
        self._last = frames
        for i in range(self.n):
            self._send(i, frames[i])
        if not self.cfg.poll:
            self._waiting[:] = True
            self._commanded = True

    def _send(self, i: int, data: bytes) -> None:
        self.workers[self._bus_of[i]].send(can.Message(arbitration_id=self._ids[i], data=data, is_extended_id=False))
        self.counts["sent"] += 1

    def stats(self) -> dict:
        return {"transport": "can", "buses": list(self.bus_names), **self.counts}
