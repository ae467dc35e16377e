"""The operator bus: commands in, state out, over zenoh under `pimd/<robot>/`.

    cmd/vel        {"vx": m/s, "vy": m/s, "wz": rad/s}   clamped to the configured limits
    cmd/mode       {"mode": "stand" | "walk" | "hold" | "damp"}
    cmd/estop      {} or {"reason": "..."}                 latched damp
    cmd/reset      {}                                      the only way out of a latched trip
    cmd/record     {"on": true | false}
    cmd/heartbeat  {"seq": n, "console": id[, "end": true]} a console is alive (end: it is closing)
    state/status, state/robot                              JSON, a few times a second
    alive                                                  liveliness token while the daemon runs

Samples arrive on zenoh's threads; they are validated there and queued, and the control
loop drains the queue once per tick with `poll()`, which never blocks and never raises.
Who may publish commands is decided by zenoh's access rules (config/zenoh/), not here.

Each console is watched on its own (by the id in its heartbeats): one that stops without its
closing heartbeat trips `heartbeat_lost` even while another is alive, and one closing cleanly
ends only its own watch. Walking and moving need a watching console: a walk request, or a
non-zero velocity, while no console is watched (or one is lost) is refused, so a one-shot
`pimd-ctl mode walk` or a script on cmd/vel alone cannot set the robot walking with nobody at a
console that could stop it.
"""
from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter, deque
from typing import Any, Callable, Protocol

import numpy as np
import zenoh

from pimd.drivers.base import JointCommand
from pimd.errors import PimdError
from pimd.modes import Mode
from pimd.operator_commands import (EStop, Heartbeat, ModeRequest, OperatorCommand, Record, Rejected, Reset,
                                    Velocity, parse_command)
from pimd.operator_config import Keys, OperatorBusConfig, daemon_zenoh_config
from pimd.safety import Reaction

log = logging.getLogger("pimd.operator")
LOG_EVERY_S = 1.0  # at most one log line per rejection reason per second: a flood must not flood the journal
MAX_CONSOLES = 8  # consoles watched at once; a heartbeat from one more is refused (counted consoles_full)


class TokenBucket:
    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], float]):
        self.rate, self.burst, self.clock = rate_hz, float(burst), clock
        self.tokens = float(burst)
        self.stamp = clock()

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.stamp) * self.rate)
        self.stamp = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class OperatorBus:
    """`clock` is wall time (operators live in it, even when the loop runs in lockstep)."""

    def __init__(self, cfg: OperatorBusConfig, robot: str, clock: Callable[[], float] = time.monotonic):
        cfg.validate("operator bus settings")
        self.cfg = cfg
        self.keys = Keys(robot)
        self.clock = clock
        self.counts: Counter[str] = Counter()  # received, accepted, heartbeats, rate_limited, queue_full, rejected:<reason>
        self._lock = threading.Lock()
        self._queue: deque[OperatorCommand] = deque()
        self._estop_overflow: EStop | None = None  # an e-stop is never dropped, even from a full queue
        self._buckets: dict[str, TokenBucket] = {}
        self._consoles: dict[str, float] = {}  # console id -> its last heartbeat
        self._velocity_at: tuple[float, bool] | None = None  # (arrival, non-zero)
        self._last_log: dict[str, float] = {}
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._next_state = 0.0

    # --- session ----------------------------------------------------------------
    def open(self) -> "OperatorBus":
        """Raises PimdError: bad settings, unreadable files, or zenoh refusing (port in use)."""
        conf = daemon_zenoh_config(self.cfg)
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as e:
            raise PimdError(f"operator bus: zenoh could not open ({', '.join(self.cfg.listen)}): "
                            f"{' '.join(str(e).split())[:200]}") from None
        self._subscriber = self._session.declare_subscriber(self.keys.commands, self._on_sample)
        self._token = self._session.liveliness().declare_token(self.keys.alive)
        log.info("operator bus on %s (listen %s, access rules %s)", self.keys.base, ", ".join(self.cfg.listen) or "none",
                 self.cfg.access_rules or "none")
        return self

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None
            self._publishers.clear()

    def __enter__(self) -> "OperatorBus":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- zenoh's threads ----------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            self.receive(topic, sample.payload.to_bytes())
        except Exception:  # a bug here must not kill zenoh's callback thread
            log.exception("operator command handling failed")

    def receive(self, topic: str, payload: bytes) -> None:
        """Validate one command sample and queue it (thread-safe, never blocks for long)."""
        self._count("received")
        try:
            cmd = parse_command(topic, payload, self.cfg.limits)
        except Rejected as e:
            self._count(f"rejected:{e.reason}")
            self._log_throttled(e.reason, "refused operator command: %s", e)
            return
        now = self.clock()
        if isinstance(cmd, Heartbeat):
            with self._lock:
                self.counts["heartbeats"] += 1
                full = False
                if cmd.end:
                    self._consoles.pop(cmd.console, None)
                elif cmd.console in self._consoles or len(self._consoles) < MAX_CONSOLES:
                    self._consoles[cmd.console] = now
                else:
                    self.counts["consoles_full"] += 1
                    full = True
            if full:
                self._log_throttled("consoles", "heartbeat from console %r refused: %d consoles are watched already",
                                    cmd.console, MAX_CONSOLES)
            return
        if not isinstance(cmd, EStop) and not self._bucket(topic).take():
            self._count("rate_limited")
            self._log_throttled("rate", "operator command cmd/%s over %.0f Hz: dropped", topic, self.cfg.rate_limit_hz)
            return
        if isinstance(cmd, Velocity):
            if cmd.clamped:
                self._count("clamped")
            self._velocity_at = (now, (cmd.vx, cmd.vy, cmd.wz) != (0.0, 0.0, 0.0))
        full = False
        with self._lock:
            if len(self._queue) < self.cfg.queue_size:
                self._queue.append(cmd)
            elif isinstance(cmd, EStop):
                self._estop_overflow = cmd
            else:
                self.counts["queue_full"] += 1
                full = True
            if not full:
                self.counts["accepted"] += 1
        if full:
            self._log_throttled("queue", "operator command queue full: cmd/%s dropped", topic)

    def _count(self, key: str) -> None:
        with self._lock:
            self.counts[key] += 1

    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def _bucket(self, topic: str) -> TokenBucket:
        b = self._buckets.get(topic)
        if b is None:
            b = self._buckets[topic] = TokenBucket(self.cfg.rate_limit_hz, self.cfg.rate_burst, self.clock)
        return b

    def _log_throttled(self, reason: str, msg: str, *args: Any) -> None:
        now = self.clock()
        if now - self._last_log.get(reason, -LOG_EVERY_S) >= LOG_EVERY_S:
            self._last_log[reason] = now
            log.warning(msg, *args)

    # --- the control loop's side --------------------------------------------------
    def poll(self) -> list[OperatorCommand]:
        """Everything received since the last call, in arrival order. A velocity that was
        not renewed within `velocity_timeout_s` is followed by one zero velocity."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
            if self._estop_overflow is not None:
                out.append(self._estop_overflow)
                self._estop_overflow = None
        v = self._velocity_at
        if v is not None and v[1] and self.clock() - v[0] > self.cfg.velocity_timeout_s:
            self._velocity_at = (v[0], False)
            self._count("velocity_timeouts")
            out.append(Velocity(0.0, 0.0, 0.0))
        return out

    def heartbeat_age(self) -> float | None:
        """Seconds since the last heartbeat of the console heard from longest ago: a console that
        died is not hidden by one still alive. None if no console is watched (none has sent a
        heartbeat yet, or each said it was closing)."""
        with self._lock:
            oldest = min(self._consoles.values(), default=None)
        return None if oldest is None else self.clock() - oldest

    @property
    def consoles(self) -> int:
        with self._lock:
            return len(self._consoles)

    def watched(self, timeout_s: float) -> bool:
        """A console is watching and none is lost: what walking and moving need."""
        age = self.heartbeat_age()
        return age is not None and age <= timeout_s

    def forget_lost_console(self, timeout_s: float) -> float | None:
        """An operator reset acknowledges the consoles whose heartbeats stopped more than `timeout_s`
        ago: they are no longer waited for (else `heartbeat_lost` trips again on the tick after every
        reset, and only a console left running could ever clear it). Live consoles stay watched.
        Returns the age of the longest-silent one forgotten, None if none was."""
        with self._lock:
            now = self.clock()
            lost = {c: now - t for c, t in self._consoles.items() if now - t > timeout_s}
            for c in lost:
                del self._consoles[c]
        return max(lost.values(), default=None)

    def publish_state(self, name: str, data: dict[str, Any]) -> bool:
        """Publish `state/<name>` as JSON; drops (False) rather than waits on a slow network."""
        if self._session is None:
            return False
        try:
            pub = self._publishers.get(name)
            if pub is None:
                pub = self._publishers[name] = self._session.declare_publisher(
                    self.keys.state(name), congestion_control=zenoh.CongestionControl.DROP)
            pub.put(json.dumps(data, default=_jsonable))
            return True
        except zenoh.ZError as e:
            self._count("publish_errors")
            self._log_throttled("publish", "state/%s not published: %s", name, e)
            return False

    def state_due(self) -> bool:
        now = self.clock()
        if now < self._next_state:
            return False
        self._next_state = now + 1.0 / self.cfg.state_rate_hz
        return True


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON serializable")


class RecorderSwitch(Protocol):
    recording: bool

    def set_recording(self, on: bool) -> None: ...


class OperatorLink:
    """What the daemon does with the bus once per tick: `service(loop)` applies the queued
    commands, feeds the heartbeat age to the safety monitor (`heartbeat_lost`), and
    publishes state at `state_rate_hz`. `loop` is a ControlLoop (duck-typed)."""

    def __init__(self, bus: OperatorBus, recorder: RecorderSwitch | None = None):
        self.bus = bus
        self.recorder = recorder

    def service(self, loop) -> None:
        for cmd in self.bus.poll():
            self.apply(loop, cmd)
        loop.safety.check_heartbeat(self.bus.heartbeat_age(), loop.ticks)
        if self.bus.state_due():
            self.bus.publish_state("status", status_payload(loop, self.bus, self.recorder))
            robot = robot_payload(loop)
            if robot is not None:
                self.bus.publish_state("robot", robot)

    def apply(self, loop, cmd: OperatorCommand) -> None:
        moving = (isinstance(cmd, Velocity) and (cmd.vx, cmd.vy, cmd.wz) != (0.0, 0.0, 0.0)
                  or isinstance(cmd, ModeRequest) and cmd.name == "walk")
        if moving and not self.bus.watched(loop.safety.cfg.heartbeat_timeout_s):
            what = "walk" if isinstance(cmd, ModeRequest) else "velocity"
            self.bus._count(f"unwatched_{what}")
            self.bus._log_throttled(f"unwatched_{what}", "operator %s refused: no operator console is watching "
                                    "(heartbeats; pimd-ctl teleop sends them), so nobody could stop the robot", what)
            return
        if isinstance(cmd, Velocity):
            loop.set_velocity(cmd.vx, cmd.vy, cmd.wz)
        elif isinstance(cmd, ModeRequest):
            loop.request(cmd.name)
        elif isinstance(cmd, EStop):
            log.error("e-stop from the operator%s", f": {cmd.reason}" if cmd.reason else "")
            loop.safety.estop("operator", loop.ticks)
            if loop.safety.reaction == Reaction.DAMP:
                damp_now(loop)
        elif isinstance(cmd, Reset):
            age = self.bus.forget_lost_console(loop.safety.cfg.heartbeat_timeout_s)
            if age is not None:
                log.warning("reset: the operator consoles silent for up to %.1f s are no longer waited for "
                            "(heartbeat_lost); a new console's heartbeats are watched", age)
            loop.request("reset")
        elif isinstance(cmd, Record):
            if self.recorder is None:
                log.warning("record %s ignored: no recorder configured", "on" if cmd.on else "off")
            else:
                self.recorder.set_recording(cmd.on)


def damp_now(loop) -> None:
    """Damp on the spot, between ticks: the next tick would damp as well, but the command it
    writes first may still be the walk's (an e-stop that arrived during the tick's wait is polled
    only after the following tick), and an e-stop must not wait two periods."""
    loop.modes.enter(Mode.DAMP, loop.clock.now(), str(loop.safety.latched))
    if loop.state is None:  # no robot heard yet: nothing is commanded (the take-over rule)
        return
    cmd = JointCommand.damping(len(loop.driver.joint_names), loop.robot.stand.damping_kd)
    loop.driver.write(cmd)
    loop.last_command = cmd


def status_payload(loop, bus: OperatorBus, recorder: RecorderSwitch | None) -> dict[str, Any]:
    latched = loop.safety.latched
    age = bus.heartbeat_age()
    return {
        "robot": bus.keys.robot,
        "t": loop.clock.now(),
        "tick": loop.ticks,
        "mode": loop.modes.mode.value,
        "reaction": None if latched is None else latched.reaction.name.lower(),
        "latched": None if latched is None else str(latched),
        "velocity": [float(x) for x in loop.command],
        "overruns": loop.clock.overruns,
        "heartbeat_age": None if age is None else round(age, 3),
        "consoles": bus.consoles,
        "recording": None if recorder is None else recorder.recording,
        "bus": bus.stats(),
    }


def robot_payload(loop) -> dict[str, Any] | None:
    s = loop.state
    if s is None:
        return None
    return {"joints": list(loop.driver.joint_names), "q": s.q, "dq": s.dq, "tau": s.tau,
            "imu": {"quat": s.imu.quat, "gyro": s.imu.gyro, "acc": s.imu.acc}, "seq": s.seq}
