"""The policy contract: everything a deployed network assumes about its inputs and outputs.

The trainer writes it into checkpoints, the exporter embeds it in every artifact, and the
daemon refuses an artifact whose contract does not fit the robot config."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pimd.errors import ConfigError, ContractError
from pimd.robot_config import HeightGridConfig, RobotConfig
from pimd.typed_config import KINDS, check_fields, from_dict, to_dict

# 2: gait clock, recurrent state, held joints, per-joint action bounds (all optional: a version 1
# artifact reads as a version 2 contract without them)
CONTRACT_VERSION = 2
READABLE_VERSIONS = (1, 2)
# One-step observation terms the observer knows, with their size (n = number of policy joints).
TERM_DIMS = {
    "commands": lambda n: 3,
    "base_ang_vel": lambda n: 3,
    "projected_gravity": lambda n: 3,
    "joint_pos": lambda n: n,
    "joint_vel": lambda n: n,
    "last_action": lambda n: n,
    "gait_clock": lambda n: 2,  # sin, cos of 2 pi t / gait_period, t since walk started
}
# The terms every pimd-trained (HIM/PIM) policy observes; an imported policy may leave some out.
CORE_TERMS = ("commands", "base_ang_vel", "projected_gravity", "joint_pos", "joint_vel", "last_action")
DEFAULT_TERM_SCALES = {
    "commands": (2.0, 2.0, 0.25),
    "base_ang_vel": (0.25,),
    "projected_gravity": (1.0,),
    "joint_pos": (1.0,),
    "joint_vel": (0.05,),
    "last_action": (1.0,),
    "gait_clock": (1.0,),
}


@dataclass(frozen=True)
class Recurrent:
    """Recurrent state the network carries between ticks: ONNX takes it as inputs h_in (and c_in
    for an LSTM), [layers, 1, size], and returns it as h_out (c_out); a TorchScript policy keeps
    it inside and has reset_memory(). Zero at every start of walk."""

    kind: Literal["lstm", "gru"]
    layers: int
    size: int

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("layers", "size"))

    @property
    def state_names(self) -> tuple[str, ...]:
        return ("h",) if self.kind == "gru" else ("h", "c")

    @property
    def inputs(self) -> tuple[str, ...]:
        """The network's state inputs (h_in[, c_in]); `outputs` the same state returned."""
        return tuple(f"{n}_in" for n in self.state_names)

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(f"{n}_out" for n in self.state_names)


@dataclass(frozen=True)
class HeldJoint:
    """A joint of the robot the policy does not drive: held by PD at `target` while it walks
    (unitree_rl_gym's arm_waist_target/kps/kds)."""

    name: str
    target: float
    kp: float
    kd: float

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, finite=("target",), positive=("kp",), nonneg=("kd",))


@dataclass(frozen=True)
class ObsTerm:
    name: str
    dim: int
    scale: tuple[float, ...]  # one value, or one per element

    def scale_vector(self) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.scale, dtype=np.float32), (self.dim,)).copy()


@dataclass(frozen=True)
class HeightGrid:
    """Value of a sample: clip(z_terrain - z_base - offset, +-clip) * scale. A negative scale is
    base minus terrain: legged_gym/HIMLoco's clip(z_base - 0.5 - z_terrain, +-1) * 5 is offset
    -0.5, scale -5."""

    nx: int
    ny: int
    length_x: float
    length_y: float
    offset: float
    scale: float
    clip: float

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("nx", "ny"), positive=("length_x", "length_y", "clip"),
                     finite=("offset", "scale"))
        if self.scale == 0.0:  # every height would read 0: no terrain at all
            raise ConfigError(f"{where}: field '{path + '.' if path else ''}scale': 0.0 is not a finite number != 0")

    @property
    def size(self) -> int:
        return self.nx * self.ny

    def points(self) -> np.ndarray:
        """(nx*ny, 2) sample offsets in the yaw-aligned base frame, cell centres, x-major."""
        xs = (np.arange(self.nx) + 0.5) * self.length_x / self.nx - self.length_x / 2
        ys = (np.arange(self.ny) + 0.5) * self.length_y / self.ny - self.length_y / 2
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        return np.stack([gx.ravel(), gy.ravel()], axis=1)

    def encode(self, terrain_z: np.ndarray, base_z: float) -> np.ndarray:
        rel = np.asarray(terrain_z, dtype=np.float64) - base_z - self.offset
        return (np.clip(rel, -self.clip, self.clip) * self.scale).astype(np.float32)


@dataclass(frozen=True)
class PolicyContract:
    kind: Literal["pim", "him", "stand", "imported"]  # imported: a network pimd-export did not make
    robot: str
    joint_names: tuple[str, ...]
    default_joint_pos: tuple[float, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    action_scale: tuple[float, ...]
    action_clip: float
    obs_terms: tuple[ObsTerm, ...]
    obs_clip: float
    history_length: int
    history_order: Literal["newest_first", "newest_last"]
    heights: HeightGrid | None
    dt: float
    decimation: int
    input_names: tuple[str, ...]
    output_names: tuple[str, ...] = ("actions",)
    version: int = CONTRACT_VERSION
    gait_period: float | None = None  # seconds; with a gait_clock term
    recurrent: Recurrent | None = None
    held_joints: tuple[HeldJoint, ...] = ()
    # per-joint bounds of the raw action (Fourier's clip_actions_lower/upper), inside +-action_clip
    action_lower: tuple[float, ...] | None = None
    action_upper: tuple[float, ...] | None = None

    @property
    def n_actions(self) -> int:
        return len(self.joint_names)

    @property
    def one_step_dim(self) -> int:
        return sum(t.dim for t in self.obs_terms)

    @property
    def obs_history_dim(self) -> int:
        return self.one_step_dim * self.history_length

    @property
    def n_heights(self) -> int:
        return 0 if self.heights is None else self.heights.size

    @property
    def state_inputs(self) -> tuple[str, ...]:
        """The recurrent state's ONNX inputs (h_in, c_in), none for a feed-forward network."""
        return () if self.recurrent is None else self.recurrent.inputs

    def has_term(self, name: str) -> bool:
        return any(t.name == name for t in self.obs_terms)

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-joint (low, high) of the raw action: the bounds where given, else +-action_clip."""
        n, c = self.n_actions, self.action_clip
        low = np.maximum(np.asarray(self.action_lower if self.action_lower is not None else (-c,) * n), -c)
        high = np.minimum(np.asarray(self.action_upper if self.action_upper is not None else (c,) * n), c)
        return low.astype(np.float64), high.astype(np.float64)

    def observation_names(self) -> list[str]:
        """Flat names of one step's elements, e.g. 'joint_pos/left_knee_joint'."""
        names = []
        for t in self.obs_terms:
            if t.dim == self.n_actions and t.name.startswith(("joint_", "last_")):
                names += [f"{t.name}/{j}" for j in self.joint_names]
            else:
                names += [f"{t.name}/{i}" for i in range(t.dim)]
        return names

    def validate(self, where: str, path: str) -> None:
        n = self.n_actions
        for name in ("default_joint_pos", "kp", "kd", "action_scale"):
            if len(getattr(self, name)) != n:
                raise ContractError(f"{where}: contract field '{name}' has {len(getattr(self, name))} values for {n} joints")
        for t in self.obs_terms:
            if t.name not in TERM_DIMS:
                raise ContractError(f"{where}: contract obs term '{t.name}' is unknown (known: {', '.join(TERM_DIMS)})")
            if t.dim != TERM_DIMS[t.name](n):
                raise ContractError(f"{where}: contract obs term '{t.name}' has dim {t.dim}, expected {TERM_DIMS[t.name](n)}")
            if len(t.scale) not in (1, t.dim):
                raise ContractError(f"{where}: contract obs term '{t.name}' has {len(t.scale)} scales for dim {t.dim}")
        names = [t.name for t in self.obs_terms]
        twice = sorted({m for m in names if names.count(m) > 1})
        # pimd's own networks (and the trainer) read every core term; an imported network may skip some
        missing = [m for m in CORE_TERMS if m not in names] if self.kind in ("pim", "him") else []
        if twice or missing:  # the observer fills each term once, in the contract's order
            raise ContractError(f"{where}: contract obs_terms must name each of {', '.join(CORE_TERMS)} once: "
                                + "; ".join(([f"repeated {', '.join(twice)}"] if twice else [])
                                            + ([f"missing {', '.join(missing)}"] if missing else [])))
        if ("gait_clock" in names) != (self.gait_period is not None):
            raise ContractError(f"{where}: contract gait_period {self.gait_period!r} needs a 'gait_clock' obs term "
                                "and the term a gait_period")
        if self.gait_period is not None and not 0 < self.gait_period < math.inf:
            raise ContractError(f"{where}: contract field 'gait_period': {self.gait_period!r} is not a number > 0")
        want_inputs = ("obs_history", "heights") if self.heights is not None else ("obs_history",)
        want_inputs += self.state_inputs
        if tuple(self.input_names) != want_inputs:
            raise ContractError(f"{where}: contract input_names {list(self.input_names)} should be {list(want_inputs)}")
        want_outputs = ("actions",) + (self.recurrent.outputs if self.recurrent else ())
        if tuple(self.output_names) != want_outputs:
            raise ContractError(f"{where}: contract output_names {list(self.output_names)} should be {list(want_outputs)}")
        held = [h.name for h in self.held_joints]
        both = sorted(set(held) & set(self.joint_names)) + sorted({j for j in held if held.count(j) > 1})
        if both:
            raise ContractError(f"{where}: contract joint '{both[0]}' is held and driven, or held twice")
        for name in ("action_lower", "action_upper"):
            v = getattr(self, name)
            if v is not None and (len(v) != n or not all(-math.inf < x < math.inf for x in v)):
                raise ContractError(f"{where}: contract field '{name}' needs {n} finite values, got {list(v)}")
        if self.action_lower is not None and self.action_upper is not None and any(
                lo > hi for lo, hi in zip(self.action_lower, self.action_upper)):
            raise ContractError(f"{where}: contract action_lower is above action_upper for a joint")
        if self.history_length < 1 or self.decimation < 1 or not 0 < self.dt < math.inf:
            raise ContractError(f"{where}: contract history_length/decimation/dt must be positive")
        # the gains and scales go to the motors: a NaN or negative one is no policy to run
        for name, kind in (("kp", "positive"), ("kd", "nonneg"), ("action_scale", "positive"),
                           ("default_joint_pos", "finite")):
            want, ok = KINDS[kind]
            for j, v in zip(self.joint_names, getattr(self, name)):
                if not ok(v):
                    raise ContractError(f"{where}: contract field '{name}' of joint '{j}': {v!r} is not {want}")
        for name in ("action_clip", "obs_clip"):
            if not 0 < getattr(self, name) <= math.inf:  # inf: no clip
                raise ContractError(f"{where}: contract field '{name}': {getattr(self, name)!r} is not a number > 0")
        for t in self.obs_terms:
            if not all(math.isfinite(x) for x in t.scale):
                raise ContractError(f"{where}: contract obs term '{t.name}' has a scale that is not finite: "
                                    f"{list(t.scale)}")
        if self.version not in READABLE_VERSIONS:
            raise ContractError(f"{where}: contract version {self.version} is not supported (this pimd reads "
                                f"{', '.join(map(str, READABLE_VERSIONS))})")

    # --- serialisation -------------------------------------------------------------
    def to_json(self) -> str:
        return json.dumps(to_dict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str, where: str) -> "PolicyContract":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ContractError(f"{where}: embedded contract is not valid JSON: {e}") from None
        return from_dict(cls, data, f"{where} (embedded contract)")

    # --- building and checking -----------------------------------------------------
    @classmethod
    def for_robot(cls, robot: RobotConfig, kind: Literal["pim", "him", "stand"] = "pim", *,
                  gains: Literal["policy", "stand"] = "policy") -> "PolicyContract":
        """The robot config's default contract; `stand` gains for the bundled stand-only policy."""
        pol = robot.policy
        joints = pol.joints
        n = len(joints)
        src = robot.stand if gains == "stand" else pol
        terms = tuple(ObsTerm(name, TERM_DIMS[name](n), DEFAULT_TERM_SCALES[name]) for name in CORE_TERMS)
        heights = None if kind in ("him", "stand") else _grid(pol.heights)
        return cls(
            kind=kind,
            robot=robot.robot,
            joint_names=joints,
            default_joint_pos=tuple(robot.default_pose[j] for j in joints),
            kp=tuple(src.kp[j] for j in joints),
            kd=tuple(src.kd[j] for j in joints),
            action_scale=(pol.action_scale,) * n,
            action_clip=pol.action_clip,
            obs_terms=terms,
            obs_clip=100.0,
            history_length=pol.history_length,
            history_order=pol.history_order,
            heights=heights,
            dt=0.02,
            decimation=10,
            input_names=("obs_history", "heights") if heights is not None else ("obs_history",),
        )

    def check_against(self, robot: RobotConfig, where: str) -> None:
        """Refuse a policy made for another robot or another observation layout."""
        if self.robot != robot.robot:
            raise ContractError(f"{where}: policy is for robot '{self.robot}', config is '{robot.robot}'")
        known = set(robot.joint_names)
        held = [h.name for h in self.held_joints]
        missing = [j for j in (*self.joint_names, *held) if j not in known]
        if missing:
            raise ContractError(f"{where}: policy joint '{missing[0]}' is not a joint of {robot.robot} ({robot.source})")
        # Order may differ (joints are mapped by name); the set may not: what the config's policy
        # joints are, the policy drives or holds
        differ = sorted((set(self.joint_names) | set(held)) ^ set(robot.policy.joints))
        if differ:
            extra = f" and holds {len(held)}" if held else ""
            raise ContractError(f"{where}: policy drives {self.n_actions} joints{extra}, config policy.joints has "
                                f"{len(robot.policy.joints)}; they differ in {differ[:3]}")
        want = robot.policy.heights
        if self.heights is not None and (self.heights.nx, self.heights.ny) != (want.nx, want.ny):
            raise ContractError(f"{where}: policy height grid {self.heights.nx}x{self.heights.ny} does not match "
                                f"the config's {want.nx}x{want.ny}")
        if self.heights is not None and (abs(self.heights.length_x - want.length_x) > 1e-6
                                         or abs(self.heights.length_y - want.length_y) > 1e-6):
            raise ContractError(f"{where}: policy height grid covers {self.heights.length_x}x{self.heights.length_y} m, "
                                f"config {want.length_x}x{want.length_y} m")
        for j, q in (*zip(self.joint_names, self.default_joint_pos), *((h.name, h.target) for h in self.held_joints)):
            lim = robot.limits[j]
            if not lim.lower <= q <= lim.upper:
                raise ContractError(f"{where}: policy default pose {j}={q} is outside the config limits "
                                    f"[{lim.lower}, {lim.upper}]")


def _grid(h: HeightGridConfig) -> HeightGrid:
    return HeightGrid(nx=h.nx, ny=h.ny, length_x=h.length_x, length_y=h.length_y,
                      offset=h.offset, scale=h.scale, clip=h.clip)

# Where artifacts carry the contract (the exporter writes, the runtime reads).
ONNX_CONTRACT_KEY = "pimd_contract"
TORCHSCRIPT_CONTRACT_FILE = "pimd_contract.json"
