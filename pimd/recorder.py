"""Recording to MCAP: robot state, observations, actions, joint commands, heights, operator
commands and safety events, one JSON channel per stream with a JSON schema (Foxglove shows
them as they are). Files rotate at a size cap, and only the newest `max_files` are kept.

The tick only copies numbers into a bounded buffer; a writer thread encodes and writes. A
full buffer (slow disk) drops the message and counts it: the tick never waits on the disk."""
from __future__ import annotations

import itertools
import json
import logging
import math
import os
import re
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal

from mcap.writer import CompressionType, Writer

from pimd.errors import ConfigError

log = logging.getLogger("pimd.recorder")

_NUMS = {"type": "array", "items": {"type": ["number", "null"]}}  # null: a NaN or Inf was recorded


def _schema(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object",
            "properties": {"t": {"type": "number", "description": "loop time, s"}, **properties}}


# channel topic -> JSON schema of its messages
CHANNELS: dict[str, dict[str, Any]] = {
    "/state": _schema("pimd.State", "Robot state as read from the driver, hardware joint order (metadata 'pimd': joints)", {
        "seq": {"type": "integer"}, "q": _NUMS, "dq": _NUMS, "tau": _NUMS,
        "imu": {"type": "object", "properties": {"quat": _NUMS, "gyro": _NUMS, "acc": _NUMS}}}),
    "/observation": _schema("pimd.Observation", "Newest one-step policy observation, scaled and clipped, contract order",
                            {"obs": _NUMS}),
    "/action": _schema("pimd.Action", "Policy action (clipped), policy joint order (metadata 'pimd': policy_joints)",
                       {"action": _NUMS}),
    "/joint_command": _schema("pimd.JointCommand", "Command written to the driver, hardware joint order", {
        "q": _NUMS, "dq": _NUMS, "kp": _NUMS, "kd": _NUMS, "tau_ff": _NUMS}),
    "/heights": _schema("pimd.Heights", "Height samples given to the policy, encoded as the contract says",
                        {"heights": _NUMS}),
    "/command": _schema("pimd.Command", "Operating mode and the velocity command", {
        "mode": {"type": "string"}, "vx": {"type": "number"}, "vy": {"type": "number"}, "wz": {"type": "number"},
        "reaction": {"type": ["string", "null"]}}),
    "/safety": _schema("pimd.SafetyEvent", "Safety trips, resets and mode changes", {
        "kind": {"type": "string", "enum": ["trip", "reset", "mode"]}, "tick": {"type": "integer"},
        "monitor": {"type": "string"}, "value": {"type": "number"}, "threshold": {"type": "number"},
        "reaction": {"type": "string"}, "mode": {"type": "string"}, "message": {"type": "string"}}),
}


@dataclass(frozen=True)
class RecorderConfig:
    enabled: bool = False  # record from start-up; `pimd-ctl record on|off` switches at run time
    directory: str = "recordings"  # relative to the working directory (the service's: /var/lib/pimd)
    max_file_mb: float = 256.0  # a file is closed and a new one begun before it passes this
    max_files: int = 20  # older recordings of this robot are deleted
    queue_size: int = 4096  # messages waiting for the writer thread (about 10 s of ticks)
    compression: Literal["zstd", "lz4", "none"] = "zstd"

    def validate(self, where: str, path: str = "") -> None:
        def fail(name: str, msg: str) -> ConfigError:
            return ConfigError(f"{where}: field '{path + '.' if path else ''}{name}': {msg}")

        if not (math.isfinite(self.max_file_mb) and self.max_file_mb >= 0.05):
            raise fail("max_file_mb", f"{self.max_file_mb!r} must be at least 0.05")
        if self.max_files < 1:
            raise fail("max_files", f"{self.max_files!r} must be at least 1")
        if self.queue_size < 16:
            raise fail("queue_size", f"{self.queue_size!r} must be at least 16")
        if not self.directory:
            raise fail("directory", "empty")

    @property
    def max_file_bytes(self) -> int:
        return int(self.max_file_mb * 1024 * 1024)


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class _RotatingWriter:
    """MCAP files `<robot>-<UTC start>-<n>.mcap` in `directory`, each below the size cap."""

    def __init__(self, cfg: RecorderConfig, robot: str, metadata: dict[str, str]):
        self.cfg, self.robot, self.metadata = cfg, robot, metadata
        self.dir = Path(cfg.directory)
        self.cap = cfg.max_file_bytes
        self.chunk = max(4096, min(1 << 20, self.cap // 32))
        # what the summary (schemas, channels, statistics, one index per chunk) may add at finish
        self.reserve = 8192 + 256 * (self.cap // self.chunk + 1)
        self.stem = f"{robot}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"  # UTC: names sort by time
        self.counter = itertools.count()
        self.files: list[Path] = []
        self._f = None
        self._w: Writer | None = None
        self._channels: dict[str, int] = {}

    def open(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        while True:
            path = self.dir / f"{self.stem}-{next(self.counter):03d}.mcap"
            try:
                self._f = open(path, "xb")
                break
            except FileExistsError:  # two sessions started in the same second
                continue
        self.files.append(path)
        w = Writer(self._f, chunk_size=self.chunk, compression=_COMPRESSION[self.cfg.compression])
        w.start(profile="", library="pimd")
        w.add_metadata("pimd", self.metadata)
        self._channels = {}
        for topic, schema in CHANNELS.items():
            sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = w.register_channel(topic, "json", sid)
        self._w = w
        self._prune()

    def _prune(self) -> None:
        mine = re.compile(rf"{re.escape(self.robot)}-\d{{8}}T\d{{6}}Z-\d{{3,}}\.mcap")  # not robot 'h1-b' for 'h1'
        ours = sorted(p for p in self.dir.iterdir() if mine.fullmatch(p.name))
        for old in ours[:-self.cfg.max_files]:
            old.unlink(missing_ok=True)

    def write(self, topic: str, log_time: int, data: bytes) -> None:
        if self._w is None:
            self.open()
        self._w.add_message(self._channels[topic], log_time=log_time, data=data, publish_time=log_time)
        if self._f.tell() + self.chunk + len(data) + self.reserve >= self.cap:
            self.close()

    def close(self) -> None:
        if self._w is not None:
            self._w.finish()
            self._f.close()
            self._w = self._f = None


class _Session:
    """One recording, from `record on` to `record off`: a bounded buffer and its writer
    thread. The tick appends without waking the writer (a wake-up per message made the
    woken thread contend with the tick for the GIL and the CPU); the writer drains the
    buffer every DRAIN_S instead."""

    DRAIN_S = 0.02

    def __init__(self, cfg: RecorderConfig, robot: str, metadata: dict[str, str], on_error: Callable[[str], None],
                 open_now: bool = False):
        self.capacity = cfg.queue_size
        self.buffer: deque[tuple[str, int, dict]] = deque()  # append/popleft are atomic: no lock on the tick
        self.stop = threading.Event()
        self.writer = _RotatingWriter(cfg, robot, metadata)
        self.written = 0
        self.failed = False
        self._on_error = on_error
        if open_now:  # at start-up, before the first deadline: else the writer thread opens it with the first message
            try:
                self.writer.open()
            except (OSError, ValueError) as e:  # as a failed write: recording stops, the daemon runs on
                self.failed = True
                on_error(f"recording stopped: {e}")
        self.policy: int | None = None  # the writer thread's scheduling policy once it runs
        self.thread = threading.Thread(target=self._run, name="pimd-recorder", daemon=True)
        self.thread.start()

    def offer(self, item: tuple[str, int, dict]) -> bool:
        if len(self.buffer) >= self.capacity:
            return False
        self.buffer.append(item)
        return True

    def _run(self) -> None:
        self.policy = _leave_real_time()
        try:
            while True:
                stopping = self.stop.wait(self.DRAIN_S)
                while self.buffer:  # after `off` too: what was offered before still goes to the file
                    self._write(self.buffer.popleft())
                    time.sleep(0)  # hand the GIL to a waiting tick now, not at the 5 ms switch interval
                if stopping:
                    break
            self.writer.close()
        except (OSError, ValueError) as e:  # disk full, directory gone: stop, never take the daemon down
            self.failed = True
            self.buffer.clear()
            self._on_error(f"recording stopped: {e}")
            try:
                self.writer.close()
            except (OSError, ValueError):
                pass

    def _write(self, item: tuple[str, int, dict]) -> None:
        topic, log_time, data = item
        try:
            text = json.dumps(data, separators=(",", ":"), allow_nan=False)
        except ValueError:  # NaN/Inf (what safety trips on): JSON has no such numbers, write null
            text = json.dumps(_finite(data), separators=(",", ":"))
        self.writer.write(topic, log_time, text.encode())
        self.written += 1


def _leave_real_time() -> int | None:
    """Threads inherit the service's SCHED_FIFO; the writer must never compete with the tick.
    Returns the thread's scheduling policy afterwards (None where there is none to ask)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:  # 0: this thread (Linux)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return os.sched_getscheduler(0)
    except (OSError, AttributeError):  # not Linux: nothing to leave
        return None


def _finite(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    return v


class Recorder:
    """`log(topic, t, data)` from the tick (never blocks); `record_tick(loop)` logs one
    ControlLoop tick. `t` is loop time; log times are the wall clock at `record on` plus
    loop time since then, so lockstep runs keep their own time base."""

    def __init__(self, cfg: RecorderConfig, robot: str, metadata: dict[str, str] | None = None,
                 wall_ns: Callable[[], int] = time.time_ns):
        self.cfg, self.robot = cfg, robot
        self.metadata = dict(metadata or {})
        self.wall_ns = wall_ns
        self.dropped = 0
        self.error: str | None = None
        self.sessions: list[_Session] = []  # finished ones kept only for their file lists and counts
        self._session: _Session | None = None
        self._anchor: tuple[float, int] | None = None  # (loop time, wall ns) at the first message
        self._seen: tuple[int, int, bool] | None = None  # trips, mode changes, latched: events already logged
        self._last_state = None
        if cfg.enabled:  # the daemon's start-up: the first file is opened here, before the loop's first deadline
            self.set_recording(True, open_now=True)

    @property
    def recording(self) -> bool:
        s = self._session
        return s is not None and not s.failed

    @property
    def files(self) -> list[Path]:
        """Every file this recorder began, oldest first (the oldest may have been pruned since)."""
        return [p for s in self.sessions for p in s.writer.files]

    @property
    def written(self) -> int:
        return sum(s.written for s in self.sessions)

    def set_recording(self, on: bool, open_now: bool = False) -> None:
        if on == self.recording:
            return
        if on:
            self.error = None
            self._session = _Session(self.cfg, self.robot, self.metadata, self._fail, open_now)
            self.sessions.append(self._session)
            self._anchor = None
            self._seen = None
            log.info("recording to %s", self.cfg.directory)
        else:
            self._session.stop.set()  # the thread finishes the file by itself
            self._session = None
            log.info("recording stopped")

    def _fail(self, message: str) -> None:
        self.error = message
        log.error("%s", message)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop and wait (bounded) for the writer to finish its file: at exit, not in the tick."""
        self.set_recording(False)
        for s in self.sessions:
            s.stop.set()
            s.thread.join(timeout_s)

    def log(self, topic: str, t: float, data: dict[str, Any]) -> bool:
        s = self._session
        if s is None or s.failed:
            return False
        if self._anchor is None:
            self._anchor = (t, self.wall_ns())
        t0, wall0 = self._anchor
        data["t"] = t
        if s.offer((topic, wall0 + int(round((t - t0) * 1e9)), data)):
            return True
        self.dropped += 1
        return False

    # --- one ControlLoop tick -----------------------------------------------------
    def record_tick(self, loop) -> None:
        if not self.recording:
            return
        t = loop.clock.now()
        s = loop.state
        if s is not None and s is not self._last_state:
            self._last_state = s
            self.log("/state", t, {"seq": int(s.seq), "q": s.q.tolist(), "dq": s.dq.tolist(), "tau": s.tau.tolist(),
                                   "imu": {"quat": s.imu.quat.tolist(), "gyro": s.imu.gyro.tolist(),
                                           "acc": s.imu.acc.tolist()}})
        mode = loop.modes.mode.value
        latched = loop.safety.latched
        vx, vy, wz = (float(x) for x in loop.command)
        self.log("/command", t, {"mode": mode, "vx": vx, "vy": vy, "wz": wz,
                                 "reaction": None if latched is None else latched.reaction.name.lower()})
        if mode in ("hold", "walk"):
            ob = loop.observer
            self.log("/observation", t, {"obs": (ob.history[0] if ob.newest_first else ob.history[-1]).tolist()})
        if mode == "walk":
            self.log("/action", t, {"action": loop.observer.last_action.tolist()})
            heights = getattr(loop, "last_heights", None)
            if heights is not None:
                self.log("/heights", t, {"heights": heights.reshape(-1).tolist()})
        c = loop.last_command
        if c is not None:
            self.log("/joint_command", t, {"q": c.q.tolist(), "dq": c.dq.tolist(), "kp": c.kp.tolist(),
                                           "kd": c.kd.tolist(), "tau_ff": c.tau_ff.tolist()})
        self._events(loop, t)

    def _events(self, loop, t: float) -> None:
        trips, modes, latched = loop.safety.trips, loop.modes.history, loop.safety.latched
        if self._seen is None:  # recording just began: only what happens from now on
            self._seen = (len(trips), len(modes), latched is not None)
        n_trips, n_modes, was_latched = self._seen
        for trip in trips[n_trips:]:
            self.log("/safety", t, {"kind": "trip", "tick": trip.tick, "monitor": trip.monitor, "value": trip.value,
                                    "threshold": trip.threshold, "reaction": trip.reaction.name.lower(),
                                    "message": str(trip)})
        for when, mode, why in modes[n_modes:]:
            self.log("/safety", when, {"kind": "mode", "tick": loop.ticks, "mode": mode, "message": why})
        if was_latched and latched is None:
            self.log("/safety", t, {"kind": "reset", "tick": loop.ticks, "message": "operator reset"})
        self._seen = (len(trips), len(modes), latched is not None)


def metadata_of(loop) -> dict[str, str]:
    """The 'pimd' metadata record of each file: what the arrays' indices mean."""
    c = loop.contract
    return {
        "robot": loop.robot.robot,
        "variant": loop.robot.variant or "",
        "joints": json.dumps(list(loop.driver.joint_names)),
        "policy_joints": json.dumps(list(c.joint_names)),
        "policy": str(loop.policy.path),
        "dt": repr(c.dt),
        "observation_terms": json.dumps([[term.name, term.dim] for term in c.obs_terms]),
    }
