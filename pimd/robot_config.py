"""Robot configuration (config/robots/<robot>.yaml): hardware joints, limits, poses, gains,
sensors, safety thresholds and transport settings, validated on load."""
from __future__ import annotations

import dataclasses
import importlib.resources
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pimd.errors import ConfigError
from pimd.input_files import read_text
from pimd.scheduling import SchedulingConfig
from pimd.typed_config import check_fields, from_dict, parse_yaml

ROBOTS = ("h1", "gr1")
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class JointLimits:
    lower: float
    upper: float
    velocity: float
    effort: float

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, finite=("lower", "upper"), positive=("velocity", "effort"))
        if not self.lower < self.upper:
            raise ConfigError(f"{where}: field '{path}': lower {self.lower} is not below upper {self.upper}")


# past these an observation is no policy's but a typo's, and its buffers would fill the memory
MAX_GRID_SIDE, MAX_HISTORY = 100, 100
MAX_OVERRUN_WINDOW = 3000  # ticks (a minute at 50 Hz): beyond it a window sees nothing a streak would not


@dataclass(frozen=True)
class HeightGridConfig:
    """The policy's height samples: nx along x over length_x by ny along y over length_y,
    centred on the base in a gravity- and yaw-aligned frame; value =
    clip(z_terrain - z_base - offset, -clip, clip) * scale."""

    nx: int = 12
    ny: int = 8
    length_x: float = 1.2
    length_y: float = 0.8
    offset: float = -1.0
    scale: float = 1.0
    clip: float = 1.0

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("nx", "ny"), positive=("length_x", "length_y", "scale", "clip"),
                     finite=("offset",))
        for name in ("nx", "ny"):  # a typo's 10**6 would fill the memory before anything else could say so
            if getattr(self, name) > MAX_GRID_SIDE:
                raise ConfigError(f"{where}: field '{path}.{name}': {getattr(self, name)} is more than {MAX_GRID_SIDE} "
                                  "samples (PIM samples 12 x 8)")


@dataclass(frozen=True)
class PolicyConfig:
    """Defaults for the policy contract a trainer writes for this robot."""

    joints: tuple[str, ...]
    kp: dict[str, float]
    kd: dict[str, float]
    action_scale: float
    action_clip: float = 100.0
    history_length: int = 6
    history_order: Literal["newest_first", "newest_last"] = "newest_first"
    heights: HeightGridConfig = field(default_factory=HeightGridConfig)

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, positive=("kp", "action_scale", "action_clip"), nonneg=("kd",),
                     count=("history_length",))
        if self.history_length > MAX_HISTORY:
            raise ConfigError(f"{where}: field '{path}.history_length': {self.history_length} is more than "
                              f"{MAX_HISTORY} steps (HIMLoco and PIM keep 6)")
        p = f"{path}.joints" if path else "joints"
        if not self.joints:
            raise ConfigError(f"{where}: field '{p}': empty (the policy needs at least one joint to command)")
        dup = next((j for i, j in enumerate(self.joints) if j in self.joints[:i]), None)
        if dup is not None:  # two actions would command one joint
            raise ConfigError(f"{where}: field '{p}': joint '{dup}' listed twice")


@dataclass(frozen=True)
class StandConfig:
    """Gains and timing of the daemon's own modes (stand-up, hold, damp)."""

    kp: dict[str, float]
    kd: dict[str, float]
    standup_s: float = 2.0
    damping_kd: float = 8.0
    # a policy trained around another pose than default_pose starts walking after a ramp to its own
    # pose (stand gains) this long; the stand itself keeps default_pose, which a position hold can keep
    walk_ramp_s: float = 0.4

    def validate(self, where: str, path: str) -> None:
        # damping is kp 0 and kd > 0: a zero or negative kd there is a limp or an unstable robot
        check_fields(self, where, path, positive=("kp", "standup_s", "damping_kd", "walk_ramp_s"), nonneg=("kd",))


@dataclass(frozen=True)
class ModelConfig:
    file: str  # relative to config/models/, or an absolute path to any MJCF with these joint names
    base_body: str
    foot_bodies: tuple[str, ...]


@dataclass(frozen=True)
class SensorMount:
    body: str
    pos: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, finite3=("pos", "rpy"))


MONITORS = ("state_stale", "nan", "joint_limit", "joint_velocity", "torque_saturation", "fall_tilt", "base_height",
            "perception_stale", "perception_invalid", "odometry_jump", "odometry_velocity", "overrun_streak", "overrun_window",
            "driver_fault",
            "heartbeat_lost", "estop", "tick_exception", "malformed")
DEFAULT_REACTIONS = {m: "damp" for m in MONITORS} | {
    "perception_stale": "stop", "perception_invalid": "stop", "odometry_jump": "stop", "odometry_velocity": "stop",
    "heartbeat_lost": "stop"}


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the safety monitors; `reactions` overrides DEFAULT_REACTIONS per monitor
    (warn: log only; stop: zero velocity command and hold; damp: kp 0, kd > 0)."""

    state_timeout_s: float = 0.1
    max_tilt_rad: float = 0.8
    base_height_min: float = 0.5  # m, base above the lowest foot (forward kinematics)
    soft_limit_margin: float = 0.02  # rad inside the hard joint limits: where targets are clamped
    joint_limit_margin: float = 0.05  # rad beyond the hard limits: a measured position there trips
    joint_velocity_factor: float = 1.2  # |dq| above this times the velocity limit trips
    torque_saturation_fraction: float = 0.98  # of the effort limit ...
    torque_saturation_ticks: int = 25  # ... for this many consecutive ticks
    perception_max_age_s: float = 0.5
    perception_min_valid: float = 0.5  # fraction of valid height samples
    odometry_jump_m: float = 0.25
    # the odometry's horizontal velocity this far from the stance foot's for this many ticks in a row:
    # a registration sliding along (slow drift makes no jump). On the emulated H1 standing the two were at
    # most 0.29 m/s apart in lockstep (bench/odometry_velocity.py), 0.32 over the wire, and up to 0.92 (21
    # ticks above 0.75) over the wire with CPU-bound processes on both cores (the odometry's velocity, not the
    # legs': late frames), never above 1.0
    odometry_velocity_error_mps: float = 1.0
    odometry_velocity_ticks: int = 25
    overrun_streak_ticks: int = 5
    # late ticks scattered rather than in a row: this many late wake-ups in the last overrun_window_ticks
    overrun_window_late: int = 25
    overrun_window_ticks: int = 250
    heartbeat_timeout_s: float = 0.5
    reactions: dict[str, Literal["warn", "stop", "damp"]] = field(default_factory=dict)

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, positive=("state_timeout_s", "max_tilt_rad", "joint_velocity_factor",
                                                  "perception_max_age_s", "odometry_jump_m", "heartbeat_timeout_s",
                                                  "odometry_velocity_error_mps"),
                     nonneg=("base_height_min", "soft_limit_margin", "joint_limit_margin"),
                     share=("torque_saturation_fraction",), unit=("perception_min_valid",),
                     count=("torque_saturation_ticks", "overrun_streak_ticks", "overrun_window_late",
                            "overrun_window_ticks", "odometry_velocity_ticks"))
        if not self.overrun_window_late <= self.overrun_window_ticks <= MAX_OVERRUN_WINDOW:
            name = "overrun_window_late" if self.overrun_window_late > self.overrun_window_ticks else "overrun_window_ticks"
            raise ConfigError(f"{where}: field '{path}.{name}': {getattr(self, name)}: the window needs "
                              f"overrun_window_late <= overrun_window_ticks <= {MAX_OVERRUN_WINDOW} (got "
                              f"{self.overrun_window_late} late of {self.overrun_window_ticks})")
        for name in self.reactions:
            if name not in MONITORS:
                raise ConfigError(f"{where}: field '{path}.reactions.{name}': unknown monitor (known: {', '.join(MONITORS)})")
        self.check_reactions(where, path)

    def check_reactions(self, where: str, path: str = "safety") -> None:
        """The reactions that cannot be softened: refused before anything moves."""
        if self.reaction("estop") == "warn":
            raise ConfigError(f"{where}: field '{path}.reactions.estop': 'warn' would make an operator's e-stop a log "
                              "line that stops nothing (use stop or damp)")
        if self.reaction("tick_exception") != "damp":  # the loop damps on an error in its tick, whatever this says
            raise ConfigError(f"{where}: field '{path}.reactions.tick_exception': "
                              f"{self.reaction('tick_exception')!r}: an error in the tick always damps (damp only)")

    def reaction(self, monitor: str) -> str:
        return self.reactions.get(monitor, DEFAULT_REACTIONS[monitor])


@dataclass(frozen=True)
class VariantConfig:
    model_file: str
    limits: dict[str, JointLimits] = field(default_factory=dict)  # the joints whose limits differ from `limits`


@dataclass(frozen=True)
class RobotConfig:
    robot: Literal["h1", "gr1"]
    model: ModelConfig
    hardware_joints: tuple[str | None, ...]  # hardware slot order; None = unused slot
    limits: dict[str, JointLimits]
    default_pose: dict[str, float]
    policy: PolicyConfig
    stand: StandConfig
    safety: SafetyConfig
    nominal_base_height: float
    lidar: SensorMount | None = None
    variant: str | None = None
    variants: dict[str, VariantConfig] = field(default_factory=dict)
    transports: dict[str, dict[str, Any]] = field(default_factory=dict)
    scheduling: SchedulingConfig = field(default_factory=SchedulingConfig)  # the processes beside the loop
    source: str = ""

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Hardware joints in hardware order, unused slots skipped."""
        return tuple(j for j in self.hardware_joints if j is not None)

    @property
    def model_path(self) -> Path:
        p = Path(self.model.file)
        return p if p.is_absolute() else models_dir() / p

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, positive=("nominal_base_height",), finite=("default_pose",))
        names = self.joint_names
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise ConfigError(f"{where}: field 'hardware_joints': joint '{dup}' listed twice")
        known = set(names)

        def need(field_name: str, mapping: dict, required: tuple[str, ...]) -> None:
            for key in mapping:
                if key not in known:
                    raise ConfigError(f"{where}: field '{field_name}.{key}': not a hardware joint")
            for key in required:
                if key not in mapping:
                    raise ConfigError(f"{where}: field '{field_name}.{key}': missing")

        need("limits", self.limits, names)
        for vname, v in self.variants.items():
            need(f"variants.{vname}.limits", v.limits, ())
        need("default_pose", self.default_pose, names)
        need("stand.kp", self.stand.kp, names)
        need("stand.kd", self.stand.kd, names)
        for j in self.policy.joints:
            if j not in known:
                raise ConfigError(f"{where}: field 'policy.joints': '{j}' is not a hardware joint")
        need("policy.kp", self.policy.kp, self.policy.joints)
        need("policy.kd", self.policy.kd, self.policy.joints)
        m = self.safety.soft_limit_margin
        j = min(self.limits, key=lambda j: self.limits[j].upper - self.limits[j].lower)
        lim = self.limits[j]
        if not lim.lower + m < lim.upper - m:  # targets are clamped to [lower + m, upper - m]
            raise ConfigError(f"{where}: field 'safety.soft_limit_margin': {m} leaves no room inside joint '{j}''s "
                              f"limits [{lim.lower}, {lim.upper}] (it is taken off both ends, in rad)")
        for j, q in self.default_pose.items():
            lim = self.limits[j]
            if not lim.lower <= q <= lim.upper:
                raise ConfigError(f"{where}: field 'default_pose.{j}': {q} outside the limits [{lim.lower}, {lim.upper}]")
        if self.variant is not None and self.variant not in self.variants:
            raise ConfigError(f"{where}: field 'variant': unknown variant '{self.variant}' (known: {', '.join(self.variants)})")


def configs_dir() -> Path:
    return Path(str(importlib.resources.files("pimd.configs")))


def models_dir() -> Path:
    return configs_dir() / "models"


def load_robot_config(robot: str | Path, variant: str | None = None) -> RobotConfig:
    """`robot` is a bundled name ('h1', 'gr1') or a path to a YAML file."""
    path = Path(robot)
    if str(robot) in ROBOTS:
        path = configs_dir() / "robots" / f"{robot}.yaml"
    elif path.suffix not in (".yaml", ".yml"):
        raise ConfigError(f"unknown robot '{robot}' (known: {', '.join(ROBOTS)}, or a path to a .yaml config)")
    text = read_text(path, "robot config")  # missing, a folder, unreadable, not text: one line each
    cfg = from_dict(RobotConfig, parse_yaml(text, str(path)), str(path))
    if variant is not None:
        if variant not in cfg.variants:
            raise ConfigError(f"{path}: field 'variant': unknown variant '{variant}' (known: {', '.join(cfg.variants) or 'none'})")
        cfg = dataclasses.replace(cfg, variant=variant)
    if cfg.variant is not None:
        v = cfg.variants[cfg.variant]
        limits = {j: v.limits.get(j, lim) for j, lim in cfg.limits.items()}
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, file=v.model_file), limits=limits)
    field_name = f"variants.{cfg.variant}.model_file" if cfg.variant is not None else "model.file"
    if not cfg.model_path.is_file():
        raise ConfigError(f"{path}: field '{field_name}': no model file at {cfg.model_path} (a relative path is taken "
                          f"under the bundled {models_dir()}; give your own model as an absolute path)")
    return dataclasses.replace(cfg, source=str(path))
