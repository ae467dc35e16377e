"""Typed settings of the GR-1 transports (``transports.fsa-udp`` / ``transports.can`` of the
robot config), with the keys of an endpoints file (``pimd-emulate --write-endpoints``) merged
on top.

Joint keys are hardware joint names; an ankle's two motors sit in its two slots (``*_ankle_pitch``
= upper motor, ``*_ankle_roll`` = lower motor). Every motor maps to the joint (or ankle motor)
angle as ``motor_rad = direction * (joint_rad - offset)``.
"""
from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from pimd.drivers.gr1.mit_can import MitRanges
from pimd.errors import ConfigError
from pimd.typed_config import from_dict

FSA_TRANSPORT = "fsa-udp"
CAN_TRANSPORT = "can"


def _fail(where: str, path: str, name: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}: field '{path + '.' if path else ''}{name}': {msg}")


def _positive(where: str, path: str, obj, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (math.isfinite(v) and v > 0):
            raise _fail(where, path, name, f"must be a finite number > 0, got {v!r}")


def _direction(where: str, path: str, direction: int) -> None:
    if direction not in (1, -1):
        raise _fail(where, path, "direction", f"must be 1 or -1, got {direction!r}")


@dataclass(frozen=True)
class ImuLinkConfig:
    """Where the IMU comes from. ``hipnuc``: the robot's USB serial IMU at ``device``; its
    ``baudrate`` is not in the facts: a 500 Hz stream of 82-byte frames needs 460800 or more
    (921600 assumed; check the unit's setting). ``udp``: pimd-emulate's IMU server (base frame
    already)."""

    kind: Literal["hipnuc", "udp"] = "hipnuc"
    device: str = "/dev/ttyUSB0"
    baudrate: int = 921600
    ip: str = "127.0.0.1"
    port: int = 0

    def validate(self, where: str, path: str = "") -> None:
        if self.kind == "hipnuc":
            if not self.device:
                raise _fail(where, path, "device", "the HiPNUC serial port is required, got ''")
            if self.baudrate <= 0:
                raise _fail(where, path, "baudrate", f"must be positive, got {self.baudrate!r}")
        if self.kind == "udp":
            _check_ip(where, path, self.ip)
            if not 0 < self.port < 65536:
                raise _fail(where, path, "port", f"must be 1..65535 for the udp IMU, got {self.port!r}")


def _check_ip(where: str, path: str, ip: str, name: str = "ip") -> None:
    try:
        ipaddress.IPv4Address(ip)
    except ValueError:
        raise _fail(where, path, name, f"{ip!r} is not an IPv4 address") from None


# -- FSA over UDP ----------------------------------------------------------------------------

@dataclass(frozen=True)
class FsaActuatorConfig:
    ip: str
    torque_constant: float  # N*m per A at the output
    port: int = 2335  # fast binary protocol
    direction: int = 1
    offset: float = 0.0  # rad

    def validate(self, where: str, path: str = "") -> None:
        _check_ip(where, path, self.ip)
        if not 0 < self.port < 65536:
            raise _fail(where, path, "port", f"must be 1..65535, got {self.port!r}")
        _positive(where, path, self, "torque_constant")
        _direction(where, path, self.direction)
        if not math.isfinite(self.offset):
            raise _fail(where, path, "offset", f"must be a finite number, got {self.offset!r}")


@dataclass(frozen=True)
class FsaTransportConfig:
    """``firmware`` v1: position mode (the actuator's own position-loop gains apply; joints
    commanded with kp 0 go to current mode with the damping computed here each tick); v2: PD
    mode, the commanded kp/kd sent as PD gains (times ``pd_kp_scale`` / ``pd_kd_scale``: the
    firmware's gain units per N*m/rad and N*m*s/rad)."""

    actuators: dict[str, FsaActuatorConfig]
    firmware: Literal["v1", "v2"] = "v1"
    bind_ip: str = "0.0.0.0"
    reply_timeout_s: float = 0.006  # per tick: replies later than this count as lost
    loss_limit: int = 5  # consecutive lost ticks of one actuator: timeout_streak (safety damps)
    error_poll_ticks: int = 50  # read error codes (and re-send modes) every this many ticks
    discovery_timeout_s: float = 0.2
    discovery_tries: int = 3
    stop_damping_s: float = 0.5  # stop(): damping this long before disabling
    pd_kp_scale: float = 1.0
    pd_kd_scale: float = 1.0
    imu: ImuLinkConfig = field(default_factory=ImuLinkConfig)

    def validate(self, where: str, path: str = "") -> None:
        _check_ip(where, path, self.bind_ip, "bind_ip")
        _positive(where, path, self, "reply_timeout_s", "discovery_timeout_s", "stop_damping_s", "pd_kp_scale",
                  "pd_kd_scale")
        for name in ("loss_limit", "error_poll_ticks", "discovery_tries"):
            if getattr(self, name) < 1:
                raise _fail(where, path, name, f"must be at least 1, got {getattr(self, name)!r}")
        seen: dict[tuple[str, int], str] = {}
        for joint, a in self.actuators.items():
            other = seen.setdefault((a.ip, a.port), joint)
            if other != joint:
                raise _fail(where, path, f"actuators.{joint}", f"{a.ip}:{a.port} is also {other}'s address")
        loopback = {j: ipaddress.IPv4Address(a.ip).is_loopback for j, a in self.actuators.items()}
        if len(set(loopback.values())) > 1:  # e.g. an endpoints file naming only some actuators
            local = next(j for j, v in loopback.items() if v)
            remote = next(j for j, v in loopback.items() if not v)
            n_local = sum(loopback.values())
            raise _fail(where, path, "actuators", f"mixes loopback ({local}: {self.actuators[local].ip}) and "
                        f"robot addresses ({remote}: {self.actuators[remote].ip}); {n_local} of {len(loopback)} on "
                        "loopback: all must be one or the other (an endpoints file names every actuator)")


# -- MIT-mode CAN ----------------------------------------------------------------------------

@dataclass(frozen=True)
class CanBusConfig:
    """Arguments of ``can.Bus``; ``options`` go through as keywords (slcan: sleep_after_open,
    timeout)."""

    interface: str
    channel: str
    bitrate: int = 1_000_000
    options: dict[str, Any] = field(default_factory=dict)

    def validate(self, where: str, path: str = "") -> None:
        if not self.interface or not self.channel:
            raise _fail(where, path, "channel", f"interface and channel are required, got {self.interface!r}, {self.channel!r}")
        if self.bitrate <= 0:
            raise _fail(where, path, "bitrate", f"must be positive, got {self.bitrate!r}")

    def bus_kwargs(self) -> dict[str, Any]:
        kw = {"interface": self.interface, "channel": self.channel, **self.options}
        if self.interface != "virtual":
            kw["bitrate"] = self.bitrate
        return kw


@dataclass(frozen=True)
class MitMotorModel:
    """One motor model's wire ranges; ``reply_field`` says what the reply's 12-bit field holds.
    The command's feed-forward field is always torque (N*m, over ``torque``); a reply field that
    holds current spans ``current`` (A) and reads as torque through ``torque_constant``."""

    position: tuple[float, float]
    velocity: tuple[float, float]
    kp: tuple[float, float]
    kd: tuple[float, float]
    torque: tuple[float, float]
    reply_field: Literal["torque", "current"] = "torque"
    torque_constant: float = 1.0  # N*m per A, for reply_field current
    current: tuple[float, float] | None = None  # A: the reply field's range, for reply_field current

    def validate(self, where: str, path: str = "") -> None:
        self.ranges().validate(where, path)
        _positive(where, path, self, "torque_constant")
        if self.reply_field == "current" and self.current is None:
            raise _fail(where, path, "current", "required with reply_field current: the reply field's range in A")
        if self.current is not None:
            lo, hi = self.current
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise _fail(where, path, "current", f"must be (min, max) with min < max, got {self.current!r}")

    def ranges(self) -> MitRanges:
        """The command frame's ranges."""
        return MitRanges(position=self.position, velocity=self.velocity, kp=self.kp, kd=self.kd, torque=self.torque)

    def reply_ranges(self) -> MitRanges:
        """The reply frame's ranges: its third field over ``current`` when it holds current."""
        field = self.current if self.reply_field == "current" else self.torque
        return MitRanges(position=self.position, velocity=self.velocity, kp=self.kp, kd=self.kd, torque=field)


@dataclass(frozen=True)
class CanMotorConfig:
    bus: str
    id: int  # standard 11-bit id of the command frame; replies carry it in data[0]
    model: str
    direction: int = 1
    offset: float = 0.0

    def validate(self, where: str, path: str = "") -> None:
        if not 0 < self.id <= 0xFF:  # the reply has one byte for it
            raise _fail(where, path, "id", f"must be 1..255, got {self.id!r}")
        _direction(where, path, self.direction)
        if not math.isfinite(self.offset):
            raise _fail(where, path, "offset", f"must be a finite number, got {self.offset!r}")


@dataclass(frozen=True)
class CanTransportConfig:
    """``poll``: each tick re-send every motor its last command for a fresh answer (twice the
    bus traffic); off: a tick's state is the answers to the previous tick's commands (one tick
    older; for links that cannot carry twice the frames, such as slcan through python-can)."""

    buses: dict[str, CanBusConfig]
    models: dict[str, MitMotorModel]
    motors: dict[str, CanMotorConfig]
    poll: bool = True
    reply_timeout_s: float = 0.006
    loss_limit: int = 5
    discovery_timeout_s: float = 0.2
    discovery_tries: int = 3
    stop_damping_s: float = 0.5
    imu: ImuLinkConfig = field(default_factory=ImuLinkConfig)

    def validate(self, where: str, path: str = "") -> None:
        _positive(where, path, self, "reply_timeout_s", "discovery_timeout_s", "stop_damping_s")
        for name in ("loss_limit", "discovery_tries"):
            if getattr(self, name) < 1:
                raise _fail(where, path, name, f"must be at least 1, got {getattr(self, name)!r}")
        seen: dict[tuple[str, int], str] = {}
        for joint, m in self.motors.items():
            if m.bus not in self.buses:
                raise _fail(where, path, f"motors.{joint}.bus", f"unknown bus {m.bus!r} (known: {', '.join(self.buses)})")
            if m.model not in self.models:
                raise _fail(where, path, f"motors.{joint}.model", f"unknown model {m.model!r} (known: {', '.join(self.models)})")
            other = seen.setdefault((m.bus, m.id), joint)
            if other != joint:
                raise _fail(where, path, f"motors.{joint}.id", f"id {m.id} on {m.bus} is also {other}'s")


def merge(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``, mappings merged key by key (an endpoints file names only
    the addresses; the torque constants and ranges stay the robot config's)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def transport_settings(robot, name: str, endpoints: dict | None) -> tuple[dict, str, str]:
    """(settings, where, path) for ``transports.<name>`` of the robot config with the
    endpoints file on top: what ``from_dict`` needs to build and name errors."""
    data = robot.transports.get(name)
    where = robot.source or f"{robot.robot} robot config"
    if data is None:
        raise ConfigError(f"{where}: field 'transports.{name}': missing")
    if endpoints:
        data = merge(data, {k: v for k, v in endpoints.items() if k not in ("robot", "transport")})
        where = f"{where} + endpoints file"
    return data, where, f"transports.{name}"


def check_joints(where: str, path: str, what: str, keys, joints: tuple[str, ...]) -> None:
    """Every hardware joint has exactly one motor entry."""
    keys = set(keys)
    for j in keys - set(joints):
        raise _fail(where, path, f"{what}.{j}", "not a hardware joint")
    for j in joints:
        if j not in keys:
            raise _fail(where, path, f"{what}.{j}", "missing")


def load_fsa_config(robot, endpoints: dict | None = None) -> FsaTransportConfig:
    data, where, path = transport_settings(robot, FSA_TRANSPORT, endpoints)
    cfg = from_dict(FsaTransportConfig, data, where, path)
    check_joints(where, path, "actuators", cfg.actuators, robot.joint_names)
    return cfg


def load_can_config(robot, endpoints: dict | None = None) -> CanTransportConfig:
    data, where, path = transport_settings(robot, CAN_TRANSPORT, endpoints)
    cfg = from_dict(CanTransportConfig, data, where, path)
    check_joints(where, path, "motors", cfg.motors, robot.joint_names)
    return cfg
