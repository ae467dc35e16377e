"""The policy description: what a network that pimd-export did not make expects, in a YAML file a
user writes (docs/policies.md), and the form a Unitree deploy yaml or mjlab's ONNX metadata maps
into. It becomes the network's contract against one robot config."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from pimd.contract import TERM_DIMS, HeldJoint, ObsTerm, PolicyContract, Recurrent
from pimd.errors import ConfigError, ContractError
from pimd.input_files import read_text
from pimd.robot_config import RobotConfig
from pimd.typed_config import check_fields, from_dict, parse_yaml


@dataclass(frozen=True)
class TermSpec:
    name: str  # one of pimd.contract.TERM_DIMS
    scale: tuple[float, ...] = (1.0,)  # one value, or one per element

    def validate(self, where: str, path: str) -> None:
        if self.name not in TERM_DIMS:
            raise ConfigError(f"{where}: field '{path}.name': '{self.name}' is not an observation term pimd supplies "
                              f"(it supplies: {', '.join(TERM_DIMS)})")
        if not all(math.isfinite(x) for x in self.scale):
            raise ConfigError(f"{where}: field '{path}.scale': {list(self.scale)} is not finite")


@dataclass(frozen=True)
class ObservationSpec:
    terms: tuple[TermSpec, ...]
    clip: float = math.inf  # inf: no clip (Unitree's deploy scripts clip nothing)
    history: int = 1  # steps, newest first

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("history",))
        if not 0 < self.clip <= math.inf:
            raise ConfigError(f"{where}: field '{path}.clip': {self.clip!r} is not a number > 0")


@dataclass(frozen=True)
class ActionSpec:
    scale: tuple[float, ...] = (1.0,)  # target = default + scale * clip(action); one value or one per joint
    clip: float = math.inf  # inf: no clip
    lower: tuple[float, ...] | None = None  # per-joint bounds of the raw action, inside +-clip
    upper: tuple[float, ...] | None = None

    def validate(self, where: str, path: str) -> None:
        if not 0 < self.clip <= math.inf:
            raise ConfigError(f"{where}: field '{path}.clip': {self.clip!r} is not a number > 0")


@dataclass(frozen=True)
class HoldSpec:
    target: float
    kp: float
    kd: float


@dataclass(frozen=True)
class PolicyDescription:
    """Joint lists are in the network's action order and name the robot config's joints."""

    joints: tuple[str, ...]
    default_pose: tuple[float, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    observation: ObservationSpec
    action: ActionSpec = ActionSpec()
    hold: dict[str, HoldSpec] = field(default_factory=dict)  # joints the network does not drive
    gait_period: float | None = None  # seconds, for a gait_clock term
    dt: float = 0.02  # the policy's period
    decimation: int = 10  # physics steps per policy step in pimd's emulator (the sim2sim split: 0.002 s x 10)
    robot: str | None = None  # when given, the robot it is for

    def validate(self, where: str, path: str) -> None:
        n = len(self.joints)
        for name in ("default_pose", "kp", "kd"):
            if len(getattr(self, name)) != n:
                raise ConfigError(f"{where}: field '{name}': {len(getattr(self, name))} values for {n} joints")
        if len(self.action.scale) not in (1, n):
            raise ConfigError(f"{where}: field 'action.scale': {len(self.action.scale)} values for {n} joints")
        for name in ("lower", "upper"):
            v = getattr(self.action, name)
            if v is not None and len(v) != n:
                raise ConfigError(f"{where}: field 'action.{name}': {len(v)} values for {n} joints")
        for i, t in enumerate(self.observation.terms):
            if len(t.scale) not in (1, _dim(t.name, n)):
                raise ConfigError(f"{where}: field 'observation.terms[{i}].scale': {len(t.scale)} values for a term "
                                  f"of {_dim(t.name, n)}")
        if not 0 < self.dt < math.inf:
            raise ConfigError(f"{where}: field 'dt': {self.dt!r} is not a number > 0")
        check_fields(self, where, path, count=("decimation",))

    @property
    def one_step_dim(self) -> int:
        return sum(_dim(t.name, len(self.joints)) for t in self.observation.terms)

    def contract(self, robot: RobotConfig, where: str, recurrent: Recurrent | None = None) -> tuple[PolicyContract, list[str]]:
        """The contract on `robot`, and notes for the user: the config's policy joints that the
        description neither drives nor holds are held at the config's default pose with its policy
        gains (a walking robot's gains: H1's are unitree_rl_gym's arm_waist gains; stand gains left
        GR-1's waist too soft for Fourier's walker, trained with a rigid upper body, and it fell)."""
        if self.robot is not None and self.robot != robot.robot:
            raise ContractError(f"{where}: the description is for robot '{self.robot}', not '{robot.robot}'")
        known = set(robot.joint_names)
        for j in (*self.joints, *self.hold):
            if j not in known:
                raise ContractError(f"{where}: joint '{j}' is not a joint of {robot.robot} ({robot.source}); its "
                                    f"joints: {', '.join(robot.joint_names)}")
        hold = [HeldJoint(j, h.target, h.kp, h.kd) for j, h in self.hold.items()]
        filled = [j for j in robot.policy.joints if j not in self.joints and j not in self.hold]
        hold += [HeldJoint(j, robot.default_pose[j], robot.policy.kp[j], robot.policy.kd[j]) for j in filled]
        notes = [f"held at the {robot.robot} config's default pose with its policy gains (the description does not "
                 f"name them): {', '.join(filled)}"] if filled else []
        n = len(self.joints)
        scale = self.action.scale * n if len(self.action.scale) == 1 else self.action.scale
        c = PolicyContract(
            kind="imported", robot=robot.robot, joint_names=self.joints, default_joint_pos=self.default_pose,
            kp=self.kp, kd=self.kd, action_scale=scale, action_clip=self.action.clip,
            obs_terms=tuple(ObsTerm(t.name, _dim(t.name, n), t.scale) for t in self.observation.terms),
            obs_clip=self.observation.clip, history_length=self.observation.history, history_order="newest_first",
            heights=None, dt=self.dt, decimation=self.decimation,
            input_names=("obs_history",) + (() if recurrent is None else recurrent.inputs),
            output_names=("actions",) + (() if recurrent is None else recurrent.outputs),
            gait_period=self.gait_period, recurrent=recurrent, held_joints=tuple(hold),
            action_lower=self.action.lower, action_upper=self.action.upper)
        c.validate(where, "")
        c.check_against(robot, where)
        return c, notes


def _dim(term: str, n: int) -> int:
    return TERM_DIMS[term](n)


def load_description(path: str | Path) -> PolicyDescription:
    where = str(path)
    return from_dict(PolicyDescription, parse_yaml(read_text(path, "--describe"), where), where)
