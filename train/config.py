"""Every knob of a training run, with the seed's (or HIMLoco's) value as the default."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import yaml

from pimd.errors import ConfigError, PimdError
from pimd.train.rewards import REWARD_WEIGHTS
from pimd.typed_config import check_fields, from_dict, to_dict

Range = tuple[float, float]


MatmulPrecision = Literal["fp32", "bf16"]  # train/precision.py
MAX_ENVS = 65536  # a GPU (MuJoCo Warp) batch; a CPU run wants far fewer

@dataclass(frozen=True)
class CommandConfig:
    resample_s: float = 10.0
    lin_x: Range = (-0.5, 1.0)  # m/s
    lin_y: Range = (-0.4, 0.4)
    yaw: Range = (-1.0, 1.0)  # rad/s
    standing_fraction: float = 0.1  # share of commands that are exactly zero
    min_speed: float = 0.1  # smaller planar commands become zero (legged_gym)

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, positive=("resample_s",), nonneg=("min_speed",), unit=("standing_fraction",),
                     range=("lin_x", "lin_y", "yaw"))


@dataclass(frozen=True)
class RandomizationConfig:
    friction: Range = (0.4, 1.25)
    added_mass: Range = (-1.0, 3.0)  # kg on the base
    motor_strength: Range = (0.9, 1.1)  # scales kp and kd per joint
    push_interval_s: Range = (4.0, 10.0)
    push_force: float = 150.0  # N, horizontal, on the base
    push_duration_s: Range = (0.1, 0.3)
    delay_substeps: tuple[int, int] = (0, 5)  # physics steps (2 ms) the new targets wait
    joint_noise: float = 0.02  # rad, initial pose spread
    init_velocity: float = 0.0  # m/s, initial planar base velocity spread

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, nonneg=("push_force", "joint_noise", "init_velocity"), range=("added_mass",),
                     nonneg_range=("friction", "push_duration_s", "delay_substeps"),
                     positive_range=("motor_strength", "push_interval_s"))


@dataclass(frozen=True)
class ObsNoiseConfig:
    """Uniform noise in physical units (HIMLoco's levels), scaled like the observation."""

    ang_vel: float = 0.2
    gravity: float = 0.05
    joint_pos: float = 0.01
    joint_vel: float = 1.5

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, nonneg=("ang_vel", "gravity", "joint_pos", "joint_vel"))


@dataclass(frozen=True)
class HeightNoiseConfig:
    """Elevation-map errors: a per-episode z offset and xy drift of the map, per-step jitter,
    edge dilation (the max over a random radius, as map inflation does at steps) and holes
    (cells the map misses, filled as the daemon's sampler fills them: the lowest measured height
    within its fill square, else the nearest)."""

    z_offset: float = 0.03
    xy_offset: float = 0.03
    jitter: float = 0.01
    dilation_radius: float = 0.04
    dilation_fraction: float = 0.5  # share of episodes with dilation
    hole_probability: float = 0.03  # per cell and step

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, nonneg=("z_offset", "xy_offset", "jitter", "dilation_radius"),
                     unit=("dilation_fraction", "hole_probability"))


@dataclass(frozen=True)
class EnvConfig:
    num_envs: int = 64
    terrain: Literal["flat", "curriculum"] = "flat"
    terrain_levels: int = 10
    init_level_max: int = 2
    episode_s: float = 20.0
    # the first episodes time out after a random share of episode_s (HIMLoco's init_at_random_ep_len), so that
    # time-outs and command changes do not hit the whole batch in one iteration
    random_initial_episode_len: bool = True
    physics_dt: float = 0.002
    physics: Literal["mujoco", "warp"] = "mujoco"  # CPU MuJoCo's rollout, or MuJoCo Warp (a GPU; '.[warp]')
    nthread: int = 2  # mujoco's threads
    warp_device: str = "cuda:0"  # warp's: "cuda:0", ... or "cpu" (exact but slow: tests)
    warp_nconmax: int = 96  # contacts per world (shared pool) and constraint rows per world (a cap)
    warp_njmax: int = 512
    only_positive_rewards: bool = True
    feet_contact_threshold: float = 1.0  # N
    commands: CommandConfig = field(default_factory=CommandConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    obs_noise: ObsNoiseConfig = field(default_factory=ObsNoiseConfig)
    height_noise: HeightNoiseConfig = field(default_factory=HeightNoiseConfig)
    reward_weights: dict[str, float] = field(default_factory=lambda: dict(REWARD_WEIGHTS))
    soft_pos_limit: float = 0.9  # share of the joint range outside which the limit term counts

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("num_envs", "terrain_levels", "nthread", "warp_nconmax", "warp_njmax"),
                     counts0=("init_level_max",), positive=("episode_s", "physics_dt"),
                     nonneg=("feet_contact_threshold",), share=("soft_pos_limit",), finite=("reward_weights",))
        if self.num_envs > MAX_ENVS:  # 10**11 spent minutes copying models, then crashed the process
            p = f"{path}.num_envs" if path else "num_envs"
            raise ConfigError(f"{where}: field '{p}': {self.num_envs} is more than {MAX_ENVS}")
        for name in self.reward_weights:
            if name not in REWARD_WEIGHTS:
                p = f"{path}.reward_weights" if path else "reward_weights"
                raise ConfigError(f"{where}: field '{p}.{name}': not a reward term (known: {', '.join(REWARD_WEIGHTS)})")


@dataclass(frozen=True)
class PpoConfig:
    """rsl_rl / HIMLoco PPO."""

    steps_per_env: int = 24
    # HIMLoco's 5. With 2 (and estimator.epochs 2) a 2-core run collects 1.4x the samples per second, but
    # over two seeds of 83 one-core minutes it learnt no faster: docs/runs/gr1_epochs_compare.png
    epochs: int = 5
    minibatches: int = 4
    gamma: float = 0.99
    lam: float = 0.95
    learning_rate: float = 1e-3
    schedule: Literal["adaptive", "fixed"] = "adaptive"  # rsl_rl's: adapt the rate to hold desired_kl, or keep it
    desired_kl: float = 0.01
    clip: float = 0.2
    entropy_coef: float = 0.001  # HIMLoco 0.01: at this small std it drove std up faster than balance was learnt
    value_coef: float = 1.0
    max_grad_norm: float = 1.0
    # HIMLoco uses 1.0. Exploration noise alone topples a standing GR-1 on low-friction draws: mean episode
    # 1.7 s at 0.3 (a 146-iteration run learnt nothing), 3.8 s at 0.1 (runs rose): see docs/runs
    init_std: float = 0.1
    min_std: float = 0.05
    sym_policy_coef: float = 1.0
    sym_value_coef: float = 1.0

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("steps_per_env", "epochs", "minibatches"), unit=("lam",),
                     share=("gamma",), positive=("learning_rate", "desired_kl", "clip", "max_grad_norm", "init_std"),
                     nonneg=("entropy_coef", "value_coef", "min_std", "sym_policy_coef", "sym_value_coef"))


@dataclass(frozen=True)
class EstimatorConfig:
    """HIMLoco's estimator training; `mirror` adds the mirrored copy of every sample."""

    learning_rate: float = 1e-3
    max_grad_norm: float = 10.0
    epochs: int = 5
    minibatches: int = 4
    temperature: float = 3.0
    sinkhorn_eps: float = 0.05
    sinkhorn_iters: int = 3
    mirror: bool = True
    shadow_him: bool = False  # also train a blind HIM estimator on the same data (comparison)

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("epochs", "minibatches", "sinkhorn_iters"),
                     positive=("learning_rate", "max_grad_norm", "temperature", "sinkhorn_eps"))


@dataclass(frozen=True)
class DaggerConfig:
    """Distillation from a teacher policy (DAgger): the teacher acts with probability beta, which falls
    linearly from beta0 to 0 over decay_iters iterations, the student otherwise; the student's action
    mean is pulled to the teacher's action on the states visited, the newest `buffer` of them
    (train/dagger.py)."""

    teacher: str | None = None  # an exported .onnx with its contract; None: PPO from scratch
    beta0: float = 1.0
    decay_iters: int = 50
    learning_rate: float = 1e-3
    epochs: int = 5
    minibatches: int = 4
    max_grad_norm: float = 1.0
    # samples kept (DAgger's aggregated data, the newest): each update's minibatches are drawn from all of them
    buffer: int = 16384

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, unit=("beta0",), count=("decay_iters", "epochs", "minibatches", "buffer"),
                     positive=("learning_rate", "max_grad_norm"))

    def beta(self, iteration: int) -> float:
        return self.beta0 * max(0.0, 1.0 - iteration / self.decay_iters)


@dataclass(frozen=True)
class TrainConfig:
    robot: Literal["h1", "gr1"] = "gr1"
    variant: str | None = None
    # PD gains the policy is trained with and its contract carries: the config's policy gains, or
    # its (stiffer) stand gains, with which the robot can stand before it has learnt to balance
    gains: Literal["policy", "stand"] = "policy"
    iterations: int = 1500
    seed: int = 0
    action_curriculum_iters: int = 500  # arm and waist ranges widen from 0 to full over these
    save_interval: int = 100
    torch_threads: int = 2
    # where the networks and their updates run: "cpu", or "cuda" / "cuda:N" (written for a GPU machine,
    # not yet run on one). Collection hands them each step's batch, whichever env.physics steps it.
    device: str = "cpu"
    # "bf16": the networks' hidden layers multiply in bfloat16, on devices that do so natively (AMX or AVX512-BF16
    # CPUs, CUDA GPUs from Ampere on): 1.18x the samples/s here, but less learnt per iteration (train/precision.py)
    matmul_precision: MatmulPrecision = "fp32"
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PpoConfig = field(default_factory=PpoConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    dagger: DaggerConfig = field(default_factory=DaggerConfig)

    def validate(self, where: str, path: str) -> None:
        check_fields(self, where, path, count=("iterations", "torch_threads"),
                     counts0=("action_curriculum_iters", "save_interval"))
        batch = self.env.num_envs * self.ppo.steps_per_env
        for name, mb in (("ppo.minibatches", self.ppo.minibatches),
                         ("estimator.minibatches", self.estimator.minibatches),
                         ("dagger.minibatches", self.dagger.minibatches)):
            if batch < mb:
                raise ConfigError(f"{where}: field '{name}': {mb} minibatches of a {batch}-sample batch "
                                  f"(env.num_envs x ppo.steps_per_env) leave some empty")


# where a run computes, not what: a resumed run may move (a GPU run continued on a CPU, or on a CPU without native
# bfloat16), and is then exact up to the rounding of the other device, thread count or precision
PLACEMENT = ("device", "torch_threads", "env.nthread", "env.warp_device", "matmul_precision")


def with_overrides(cfg: TrainConfig, items: list[str]) -> TrainConfig:
    """The config with each 'a.b.c=value' applied; the typed loader names any bad field or value."""
    data = to_dict(cfg)
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise PimdError(f"--set {item!r}: expected SECTION.FIELD=VALUE")
        *parents, leaf = key.split(".")
        node = data
        for name in parents:
            if not isinstance(node.get(name), dict):
                raise PimdError(f"--set {item!r}: '{name}' is not a section of the training config")
            node = node[name]
        if leaf not in node:
            raise PimdError(f"--set {item!r}: the training config has no field '{key}'")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise PimdError(f"--set {item!r}: value {raw!r} is not a YAML scalar") from None
        if isinstance(value, str):  # YAML 1.1 reads '1e-4' as a string
            try:
                value = float(value)
            except ValueError:
                pass
        node[leaf] = value
    return from_dict(TrainConfig, data, "--set")
