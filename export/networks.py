"""HIM / PIM networks with HIMLoco's state-dict key names, and the deployable modules built from them.

Keys (shapes for an H1 PIM policy, one_step 66, history 6, 96 heights, 19 actions):
`std` (19); `estimator.encoder.{0,2,4}` (128, 492) (64, 128) (19, 64); `estimator.target.{0,2,4}`
(128, 66) (64, 128) (16, 64); `estimator.proto.weight` (32, 16); `actor.{0,2,4,6}` (512, 181)
(256, 512) (128, 256) (19, 128); `critic.{0,2,4,6}` (..., critic_obs) ... (1, 128).
Blind HIM is the same with no heights: estimator input = history, actor input = one_step + 3 + latent."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pimd.errors import ContractError

HistoryOrder = Literal["newest_first", "newest_last"]
VELOCITY_DIM = 3  # the estimator's first outputs: base linear velocity estimate
PREFIXES = ("estimator.encoder", "estimator.target", "actor", "critic")


class Mlp(nn.Sequential):
    """Linear layers with ELU between them (none after the last): keys 0, 2, 4, ..."""

    def __init__(self, sizes: tuple[int, ...]):
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            if i:
                layers.append(nn.ELU())
            layers.append(nn.Linear(a, b))
        super().__init__(*layers)


def split_estimate(out: Tensor, vel_dim: int = VELOCITY_DIM) -> tuple[Tensor, Tensor]:
    """Encoder output -> (velocity estimate, L2-normalised latent). (TorchScript cannot read the
    global, so scripted callers pass `vel_dim`.)"""
    return out[:, :vel_dim], F.normalize(out[:, vel_dim:], dim=-1)


@dataclass(frozen=True)
class PimDims:
    """Every size of the network; `from_state_dict` reads them back from a checkpoint."""

    one_step: int
    history_length: int
    n_actions: int
    critic_obs: int
    n_heights: int = 0  # 0: blind HIM
    latent: int = 16
    n_prototypes: int = 32
    estimator_hidden: tuple[int, ...] = (128, 64)
    target_hidden: tuple[int, ...] = (128, 64)
    actor_hidden: tuple[int, ...] = (512, 256, 128)
    critic_hidden: tuple[int, ...] = (512, 256, 128)

    @property
    def perceptive(self) -> bool:
        return self.n_heights > 0

    @property
    def estimator_in(self) -> int:
        return self.history_length * self.one_step + self.n_heights

    @property
    def actor_in(self) -> int:
        return self.one_step + self.n_heights + VELOCITY_DIM + self.latent


class HimEstimator(nn.Module):
    """encoder: (history [+ heights]) -> velocity + latent; target: next one-step obs -> latent;
    proto: the prototypes of the swapped-assignment loss (the trainer renormalises them)."""

    def __init__(self, dims: PimDims):
        super().__init__()
        self.encoder = Mlp((dims.estimator_in, *dims.estimator_hidden, VELOCITY_DIM + dims.latent))
        self.target = Mlp((dims.one_step, *dims.target_hidden, dims.latent))
        self.proto = nn.Embedding(dims.n_prototypes, dims.latent)

    def forward(self, estimator_input: Tensor) -> tuple[Tensor, Tensor]:
        return split_estimate(self.encoder(estimator_input))

    def encode_target(self, next_obs: Tensor) -> Tensor:
        return F.normalize(self.target(next_obs), dim=-1)


class PimActorCritic(nn.Module):
    """The trainable policy: estimator, actor (mean action), critic, learned action std."""

    def __init__(self, dims: PimDims, history_order: HistoryOrder = "newest_first", init_std: float = 1.0):
        super().__init__()
        self.dims = dims
        self.history_order = history_order
        self.std = nn.Parameter(torch.full((dims.n_actions,), float(init_std)))
        self.estimator = HimEstimator(dims)
        self.actor = Mlp((dims.actor_in, *dims.actor_hidden, dims.n_actions))
        self.critic = Mlp((dims.critic_obs, *dims.critic_hidden, 1))

    @property
    def current_start(self) -> int:
        """Offset of the newest step inside the flat history."""
        return 0 if self.history_order == "newest_first" else (self.dims.history_length - 1) * self.dims.one_step

    def current_obs(self, obs_history: Tensor) -> Tensor:
        s = self.current_start
        return obs_history[:, s:s + self.dims.one_step]

    def estimator_input(self, obs_history: Tensor, heights: Tensor | None) -> Tensor:
        return obs_history if heights is None else torch.cat([obs_history, heights], dim=1)

    def actor_input(self, obs_history: Tensor, heights: Tensor | None = None) -> Tensor:
        # The estimator is trained by its own loss, not through the policy gradient.
        with torch.no_grad():
            vel, latent = self.estimator(self.estimator_input(obs_history, heights))
        parts = [self.current_obs(obs_history)] + ([] if heights is None else [heights]) + [vel, latent]
        return torch.cat(parts, dim=1)

    def act_inference(self, obs_history: Tensor, heights: Tensor | None = None) -> Tensor:
        return self.actor(self.actor_input(obs_history, heights))

    def distribution(self, obs_history: Tensor, heights: Tensor | None = None) -> torch.distributions.Normal:
        mean = self.act_inference(obs_history, heights)
        return torch.distributions.Normal(mean, self.std.expand_as(mean))

    def evaluate(self, critic_obs: Tensor) -> Tensor:
        return self.critic(critic_obs)

    @classmethod
    def from_state_dict(cls, state: dict[str, Tensor], where: str,
                        history_order: HistoryOrder = "newest_first") -> "PimActorCritic":
        model = cls(dims_from_state_dict(state, where), history_order)
        model.load_state_dict(state, strict=True)
        return model.eval()


# --- reading sizes back from a state dict --------------------------------------------------
def _shape(t: Tensor) -> tuple[int, ...]:
    return tuple(t.shape)


def mlp_sizes(state: dict[str, Tensor], prefix: str, where: str) -> tuple[int, ...]:
    """(in, hidden..., out) of the Mlp stored under `prefix`, checking the chain of shapes."""
    idx = set()
    for key in state:
        if key.startswith(prefix + "."):
            rest = key[len(prefix) + 1:].split(".")
            if len(rest) != 2 or not rest[0].isdigit() or rest[1] not in ("weight", "bias"):
                raise ContractError(f"{where}: unexpected key '{key}' (an MLP stores '{prefix}.<even index>.weight/bias')")
            idx.add(int(rest[0]))
    if not idx:
        raise ContractError(f"{where}: missing key '{prefix}.0.weight'")
    want = list(range(0, 2 * len(idx), 2))
    if sorted(idx) != want:
        raise ContractError(f"{where}: '{prefix}' has layers {sorted(idx)}; expected Linear layers at {want} with ELU between")
    sizes: list[int] = []
    for i in want:
        wk, bk = f"{prefix}.{i}.weight", f"{prefix}.{i}.bias"
        for k in (wk, bk):
            if k not in state:
                raise ContractError(f"{where}: missing key '{k}'")
        w, b = state[wk], state[bk]
        if w.dim() != 2 or _shape(b) != (w.shape[0],):
            raise ContractError(f"{where}: key '{wk}' has shape {_shape(w)} and '{bk}' {_shape(b)}: not a Linear layer")
        if sizes and w.shape[1] != sizes[-1]:
            raise ContractError(f"{where}: key '{wk}' has shape {_shape(w)}: its input {w.shape[1]} does not fit "
                                f"the previous layer's output {sizes[-1]}")
        if not sizes:
            sizes.append(int(w.shape[1]))
        sizes.append(int(w.shape[0]))
    return tuple(sizes)


def dims_from_state_dict(state: dict[str, Tensor], where: str) -> PimDims:
    """All sizes from the shapes: one_step from the target's input, latent from its output,
    heights from the actor's input, history length from the encoder's input."""
    for key in state:
        if key not in ("std", "estimator.proto.weight") and not key.startswith(tuple(p + "." for p in PREFIXES)):
            raise ContractError(f"{where}: unexpected key '{key}' (not a HIM/PIM actor-critic key)")
    for key in ("std", "estimator.proto.weight"):
        if key not in state:
            raise ContractError(f"{where}: missing key '{key}'")
    enc = mlp_sizes(state, "estimator.encoder", where)
    tgt = mlp_sizes(state, "estimator.target", where)
    act = mlp_sizes(state, "actor", where)
    crit = mlp_sizes(state, "critic", where)
    one_step, latent = tgt[0], tgt[-1]
    n_actions = act[-1]
    if enc[-1] != VELOCITY_DIM + latent:
        raise ContractError(f"{where}: key 'estimator.encoder.{2 * (len(enc) - 2)}.weight' has {enc[-1]} outputs: "
                            f"expected {VELOCITY_DIM} + latent {latent} (from 'estimator.target')")
    proto = state["estimator.proto.weight"]
    if proto.dim() != 2 or proto.shape[1] != latent:
        raise ContractError(f"{where}: key 'estimator.proto.weight' has shape {_shape(proto)}: expected (n, latent {latent})")
    if _shape(state["std"]) != (n_actions,):
        raise ContractError(f"{where}: key 'std' has shape {_shape(state['std'])}: expected ({n_actions},) for the actor's {n_actions} outputs")
    if crit[-1] != 1:
        raise ContractError(f"{where}: key 'critic.{2 * (len(crit) - 2)}.weight' has {crit[-1]} outputs: expected 1")
    n_heights = act[0] - one_step - VELOCITY_DIM - latent
    if n_heights < 0:
        raise ContractError(f"{where}: key 'actor.0.weight' has shape {_shape(state['actor.0.weight'])}: actor input {act[0]} "
                            f"< one_step {one_step} + {VELOCITY_DIM} + latent {latent}")
    hist = enc[0] - n_heights
    if hist < one_step or hist % one_step:
        raise ContractError(f"{where}: key 'estimator.encoder.0.weight' has shape {_shape(state['estimator.encoder.0.weight'])}: "
                            f"input {enc[0]} - {n_heights} heights is not a whole history of one_step {one_step}")
    return PimDims(one_step=one_step, history_length=hist // one_step, n_actions=n_actions, critic_obs=crit[0],
                   n_heights=n_heights, latent=latent, n_prototypes=int(proto.shape[0]),
                   estimator_hidden=enc[1:-1], target_hidden=tgt[1:-1], actor_hidden=act[1:-1], critic_hidden=crit[1:-1])


# --- deployable modules (what the artifacts hold) ------------------------------------------
class _Deployed(nn.Module):
    """The estimator encoder and the actor of a trained model, for export."""

    def __init__(self, model: PimActorCritic):
        super().__init__()
        self.encoder = model.estimator.encoder
        self.actor = model.actor
        self.start = model.current_start
        self.one_step = model.dims.one_step
        self.vel_dim = VELOCITY_DIM

    def current(self, obs_history: Tensor) -> Tensor:
        return obs_history[:, self.start:self.start + self.one_step]


class BlindPolicy(_Deployed):
    """forward(obs_history [B, H*one_step]) -> raw actions [B, n]."""

    def forward(self, obs_history: Tensor) -> Tensor:
        vel, latent = split_estimate(self.encoder(obs_history), self.vel_dim)
        return self.actor(torch.cat([self.current(obs_history), vel, latent], dim=1))


class PerceptivePolicy(_Deployed):
    """forward(obs_history [B, H*one_step], heights [B, n_heights]) -> raw actions [B, n]."""

    def forward(self, obs_history: Tensor, heights: Tensor) -> Tensor:
        vel, latent = split_estimate(self.encoder(torch.cat([obs_history, heights], dim=1)), self.vel_dim)
        return self.actor(torch.cat([self.current(obs_history), heights, vel, latent], dim=1))


class StandPolicy(nn.Module):
    """Zero raw actions (= hold the default pose) for any input, NaN included."""

    def __init__(self, n_actions: int):
        super().__init__()
        self.n_actions = n_actions

    def forward(self, obs_history: Tensor) -> Tensor:
        # Shaped from the input so the graph keeps obs_history and a dynamic batch.
        return torch.zeros_like(obs_history[:, :self.n_actions])


def deployable(model: PimActorCritic) -> nn.Module:
    """The inference network of `model` (sharing its weights), eval mode."""
    return (PerceptivePolicy(model) if model.dims.perceptive else BlindPolicy(model)).eval()
