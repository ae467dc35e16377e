"""What an operator may send, and the validation every payload goes through before the
daemon sees it: JSON objects only, no unknown fields, finite numbers, velocities clamped
to the configured ranges. Pure functions: no zenoh here, so every rule is easy to test."""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any, Callable

from pimd.errors import ConfigError

MAX_PAYLOAD_BYTES = 1024
MODE_NAMES = ("stand", "walk", "hold", "damp")
COMMAND_TOPICS = ("vel", "mode", "estop", "reset", "heartbeat", "record")
REJECT_REASONS = ("unknown_topic", "oversize", "not_json", "not_object", "unknown_field",
                  "missing_field", "bad_value")


@dataclass(frozen=True)
class VelocityLimits:
    """Allowed command ranges (min, max): m/s forward, m/s left, rad/s yaw."""

    vx: tuple[float, float] = (-0.5, 1.0)
    vy: tuple[float, float] = (-0.3, 0.3)
    wz: tuple[float, float] = (-1.0, 1.0)

    def validate(self, where: str, path: str) -> None:
        for name in ("vx", "vy", "wz"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= 0.0 <= hi):
                raise ConfigError(f"{where}: field '{path}.{name}': range [{lo}, {hi}] must be finite and contain 0")


@dataclass(frozen=True)
class Velocity:
    vx: float
    vy: float
    wz: float
    clamped: bool = False  # the operator asked for more than the limits allow


@dataclass(frozen=True)
class ModeRequest:
    name: str  # one of MODE_NAMES


@dataclass(frozen=True)
class EStop:
    reason: str = ""


@dataclass(frozen=True)
class Reset:
    pass


@dataclass(frozen=True)
class Record:
    on: bool


CONSOLE_ID = re.compile(r"[A-Za-z0-9_.:-]{1,64}")


@dataclass(frozen=True)
class Heartbeat:
    seq: int = 0
    end: bool = False  # the operator console is closing cleanly: stop watching it
    console: str = ""  # which console: each is watched on its own ("" for one that does not say)


OperatorCommand = Velocity | ModeRequest | EStop | Reset | Record


class Rejected(Exception):
    """A payload the daemon refuses; `reason` is one of REJECT_REASONS (a counter key)."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _number(v: Any) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an integer too large for a float
        return False


# topic -> {field: (check, required)}
_FIELDS: dict[str, dict[str, tuple[Callable[[Any], bool], bool]]] = {
    "vel": {"vx": (_number, True), "vy": (_number, True), "wz": (_number, True),
            "seq": (lambda v: isinstance(v, int) and not isinstance(v, bool), False)},
    "mode": {"mode": (lambda v: v in MODE_NAMES, True)},
    "estop": {"reason": (lambda v: isinstance(v, str), False)},
    "reset": {},
    "heartbeat": {"seq": (lambda v: isinstance(v, int) and not isinstance(v, bool), False),
                  "end": (lambda v: isinstance(v, bool), False),
                  "console": (lambda v: isinstance(v, str) and CONSOLE_ID.fullmatch(v) is not None, False)},
    "record": {"on": (lambda v: isinstance(v, bool), True)},
}


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def _fields(topic: str, payload: bytes) -> dict[str, Any]:
    spec = _FIELDS.get(topic)
    if spec is None:
        raise Rejected("unknown_topic", f"no command 'cmd/{topic}' (known: {', '.join(COMMAND_TOPICS)})")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise Rejected("oversize", f"cmd/{topic}: {len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    if not payload.strip():
        data: Any = {}  # an empty payload means "no fields" (estop, reset, heartbeat)
    else:
        try:
            data = json.loads(payload, parse_constant=_refuse_constant)
        except (ValueError, UnicodeDecodeError) as e:
            raise Rejected("not_json", f"cmd/{topic}: {e}") from None
    if not isinstance(data, dict):
        raise Rejected("not_object", f"cmd/{topic}: expected a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(spec))
    if unknown:
        raise Rejected("unknown_field", f"cmd/{topic}: field '{unknown[0]}' (known: {', '.join(spec) or 'none'})")
    for name, (check, required) in spec.items():
        if name not in data:
            if required:
                raise Rejected("missing_field", f"cmd/{topic}: field '{name}' missing")
            continue
        if not check(data[name]):
            raise Rejected("bad_value", f"cmd/{topic}: field '{name}': {data[name]!r:.60}")
    return data


ESTOP_REASON_CHARS = 200  # kept of an e-stop's reason (the log line and the trip)


def parse_command(topic: str, payload: bytes, limits: VelocityLimits) -> OperatorCommand | Heartbeat:
    """`topic` is the key after `<prefix>/cmd/`. Raises Rejected; never anything else. An e-stop is
    never refused: whatever its payload, a message on cmd/estop (that the access rules let through)
    means stop, and only its reason is lost when the payload cannot be read."""
    if topic == "estop":
        try:
            reason = _fields(topic, payload).get("reason", "")
        except Rejected as e:
            return EStop(f"(payload not read: {e.reason})")
        return EStop(reason if len(reason) <= ESTOP_REASON_CHARS else reason[:ESTOP_REASON_CHARS] + "...")
    d = _fields(topic, payload)
    if topic == "vel":
        raw = (float(d["vx"]), float(d["vy"]), float(d["wz"]))
        ranges = (limits.vx, limits.vy, limits.wz)
        v = tuple(min(max(x, lo), hi) for x, (lo, hi) in zip(raw, ranges))
        return Velocity(*v, clamped=v != raw)
    if topic == "mode":
        return ModeRequest(d["mode"])
    if topic == "reset":
        return Reset()
    if topic == "record":
        return Record(d["on"])
    return Heartbeat(d.get("seq", 0), d.get("end", False), d.get("console", ""))


def encode_command(cmd: OperatorCommand | Heartbeat) -> tuple[str, bytes]:
    """(topic, payload) for a command: what `pimd-ctl` sends."""
    if isinstance(cmd, Velocity):
        return "vel", json.dumps({"vx": cmd.vx, "vy": cmd.vy, "wz": cmd.wz}).encode()
    if isinstance(cmd, ModeRequest):
        return "mode", json.dumps({"mode": cmd.name}).encode()
    if isinstance(cmd, EStop):
        return "estop", json.dumps({"reason": cmd.reason} if cmd.reason else {}).encode()
    if isinstance(cmd, Reset):
        return "reset", b"{}"
    if isinstance(cmd, Record):
        return "record", json.dumps({"on": cmd.on}).encode()
    body: dict[str, Any] = {"seq": cmd.seq}
    if cmd.end:
        body["end"] = True
    if cmd.console:
        body["console"] = cmd.console
    return "heartbeat", json.dumps(body).encode()
