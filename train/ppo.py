"""PPO (rsl_rl / HIMLoco style) with a privileged critic and the seed's symmetry losses.

The estimator is frozen here: its outputs for the stored observations are computed once per
update (also for the mirrored observations) and the actor is trained on them."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from pimd.export.networks import PimActorCritic
from pimd.train.config import PpoConfig
from pimd.train.mirror import Mirror


@dataclass
class Storage:
    """One iteration of T steps by N envs, kept as (T, N, ...) tensors."""

    history: Tensor
    heights: Tensor
    critic: Tensor
    actions: Tensor
    rewards: Tensor
    dones: Tensor
    timeouts: Tensor
    values: Tensor
    log_probs: Tensor
    mu: Tensor
    sigma: Tensor
    next_vel: Tensor
    next_target: Tensor
    returns: Tensor
    advantages: Tensor
    t: int = 0

    @classmethod
    def empty(cls, T: int, N: int, hist: int, nh: int, crit: int, n: int, one_step: int,
              device: torch.device | str = "cpu") -> "Storage":
        def z(*shape):
            return torch.zeros(*shape, device=device)
        return cls(z(T, N, hist), z(T, N, nh), z(T, N, crit), z(T, N, n), z(T, N), z(T, N), z(T, N), z(T, N), z(T, N),
                   z(T, N, n), z(T, N, n), z(T, N, 3), z(T, N, one_step), z(T, N), z(T, N))

    def flat(self, name: str) -> Tensor:
        x = getattr(self, name)
        return x.reshape(-1, *x.shape[2:])


_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def log_prob(a: Tensor, mu: Tensor, sigma: Tensor) -> Tensor:
    """Log density of the diagonal Gaussian, summed over actions (torch.distributions' arithmetic, without
    its per-call validation and object set-up, which cost more than the sum itself on a 128-env batch)."""
    return (-((a - mu) ** 2) / (2 * sigma ** 2) - sigma.log() - _HALF_LOG_2PI).sum(-1)


class PPO:
    def __init__(self, model: PimActorCritic, cfg: PpoConfig, mirror: Mirror):
        self.model, self.cfg, self.mirror = model, cfg, mirror
        params = [model.std, *model.actor.parameters(), *model.critic.parameters()]
        self.opt = torch.optim.Adam(params, lr=cfg.learning_rate, fused=True)  # one kernel per step, not one per tensor
        self.lr = cfg.learning_rate

    def std(self) -> Tensor:
        return self.model.std.clamp_min(self.cfg.min_std)

    @torch.no_grad()
    def act(self, history: Tensor, heights: Tensor) -> tuple[Tensor, ...]:
        """Sampled actions, their log-probabilities, mean and std. The critic is evaluated later, on the
        whole iteration at once (`values`): nothing during collection needs it."""
        mu = self.model.actor(self.model.actor_input(history, heights))
        sigma = self.std().expand_as(mu)
        a = torch.normal(mu, sigma)
        return a, log_prob(a, mu, sigma), mu, sigma

    @torch.no_grad()
    def values(self, s: Storage) -> None:
        """The critic on every stored step in one batch; time-outs are bootstrapped with it (rsl_rl's
        r += gamma * V(s_t) on the steps that ended by the time limit)."""
        s.values[:] = self.model.critic(s.flat("critic")).reshape(s.values.shape)
        s.rewards += self.cfg.gamma * s.values * s.timeouts

    @torch.no_grad()
    def returns(self, s: Storage, last_values: Tensor) -> None:
        g, lam = self.cfg.gamma, self.cfg.lam
        adv = torch.zeros_like(last_values)
        T = s.rewards.shape[0]
        for t in reversed(range(T)):
            nxt = last_values if t == T - 1 else s.values[t + 1]
            alive = 1.0 - s.dones[t]
            delta = s.rewards[t] + g * nxt * alive - s.values[t]
            adv = delta + g * lam * alive * adv
            s.returns[t] = adv + s.values[t]
        a = s.returns - s.values
        s.advantages[:] = (a - a.mean()) / (a.std() + 1e-8)

    def update(self, s: Storage) -> dict[str, float]:
        c, m, mir = self.cfg, self.model, self.mirror
        hist, hts = s.flat("history"), s.flat("heights")
        with torch.no_grad():  # the frozen estimator, once for the batch and its mirror image
            # rows [0, n) the batch, [n, 2n) its mirror image: one gather per minibatch takes both
            actor_in = torch.cat([m.actor_input(hist, hts), m.actor_input(mir.history(hist), mir.heights(hts))])
        crit = s.flat("critic")
        crit = torch.cat([crit, mir.critic(crit)])
        act, old_lp, old_v = s.flat("actions"), s.flat("log_probs"), s.flat("values")
        old_mu, old_sigma = s.flat("mu"), s.flat("sigma")
        ret, adv = s.flat("returns"), s.flat("advantages")
        n, mb = len(act), len(act) // c.minibatches
        sums = dict.fromkeys(("surrogate", "value", "entropy", "sym_policy", "sym_value", "kl"), 0.0)
        count = 0
        for _ in range(c.epochs):
            order = torch.randperm(n, device=act.device)
            for i in range(c.minibatches):
                idx = order[i * mb:(i + 1) * mb]
                k = len(idx)
                both = torch.cat([idx, idx + n])
                mu_all = m.actor(actor_in[both])
                mu, mu_m = mu_all[:k], mu_all[k:]
                v_all = m.critic(crit[both]).squeeze(-1)
                v, v_m = v_all[:k], v_all[k:]
                sigma = self.std().expand_as(mu)
                logp = log_prob(act[idx], mu, sigma)
                entropy = (0.5 + _HALF_LOG_2PI + sigma.log()).sum(-1).mean()
                with torch.no_grad():
                    os_, om = old_sigma[idx], old_mu[idx]
                    kl = torch.sum(torch.log(sigma / os_) + (os_ ** 2 + (om - mu) ** 2) / (2 * sigma ** 2) - 0.5, -1).mean()
                    if c.schedule == "adaptive":
                        if kl > 2 * c.desired_kl:
                            self.lr = max(1e-5, self.lr / 1.5)
                        elif 0 < kl < c.desired_kl / 2:
                            self.lr = min(1e-2, self.lr * 1.5)
                        for gp in self.opt.param_groups:
                            gp["lr"] = self.lr
                ratio = torch.exp(logp - old_lp[idx])
                a = adv[idx]
                surrogate = torch.max(-a * ratio, -a * ratio.clamp(1 - c.clip, 1 + c.clip)).mean()
                ov = old_v[idx]
                v_clip = ov + (v - ov).clamp(-c.clip, c.clip)
                value_loss = torch.max((v - ret[idx]) ** 2, (v_clip - ret[idx]) ** 2).mean()
                sym_p = F.mse_loss(mir.actions(mu), mu_m)
                sym_v = F.mse_loss(v, v_m)
                loss = (surrogate + c.value_coef * value_loss - c.entropy_coef * entropy
                        + c.sym_policy_coef * sym_p + c.sym_value_coef * sym_v)
                self.opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_([p for g in self.opt.param_groups for p in g["params"]], c.max_grad_norm)
                self.opt.step()
                for key, val in (("surrogate", surrogate), ("value", value_loss), ("entropy", entropy),
                                 ("sym_policy", sym_p), ("sym_value", sym_v), ("kl", kl)):
                    sums[key] += float(val.detach())
                count += 1
        return {k: v / count for k, v in sums.items()}
