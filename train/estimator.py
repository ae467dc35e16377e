"""Training the (perceptive) internal model: velocity regression plus HIMLoco's swapped-assignment
contrastive loss between the estimator's latent and the target network's latent of the next
step, over prototypes balanced by Sinkhorn-Knopp. Runs after the PPO update, on the collected
trajectories, with the mirrored copy of every sample when `mirror` is on (the seed's augmentation)."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from pimd.export.networks import HimEstimator
from pimd.train.config import EstimatorConfig
from pimd.train.mirror import LIN_SIGNS, Mirror


@torch.no_grad()
def sinkhorn(scores: Tensor, eps: float, iters: int) -> Tensor:
    """Soft assignments (B, K) with equal prototype usage over the batch."""
    q = torch.exp(scores / eps).T
    k, b = q.shape
    q /= q.sum()
    for _ in range(iters):
        q /= q.sum(dim=1, keepdim=True)
        q /= k
        q /= q.sum(dim=0, keepdim=True)
        q /= b
    return (q * b).T


def swap_loss(est: HimEstimator, latent: Tensor, next_target: Tensor, cfg: EstimatorConfig) -> Tensor:
    z_s = F.normalize(latent, dim=-1)
    z_t = est.encode_target(next_target)
    with torch.no_grad():
        est.proto.weight.data = F.normalize(est.proto.weight.data, dim=-1)
    s_s, s_t = z_s @ est.proto.weight.T, z_t @ est.proto.weight.T
    q_s, q_t = sinkhorn(s_s, cfg.sinkhorn_eps, cfg.sinkhorn_iters), sinkhorn(s_t, cfg.sinkhorn_eps, cfg.sinkhorn_iters)
    log_s, log_t = F.log_softmax(s_s / cfg.temperature, dim=-1), F.log_softmax(s_t / cfg.temperature, dim=-1)
    return -0.5 * (q_s * log_t + q_t * log_s).mean()


class EstimatorTrainer:
    """Trains one estimator; `uses_heights` False gives blind HIM (history only)."""

    def __init__(self, est: HimEstimator, cfg: EstimatorConfig, mirror: Mirror, uses_heights: bool):
        self.est, self.cfg, self.mirror, self.uses_heights = est, cfg, mirror, uses_heights
        self.opt = torch.optim.Adam(est.parameters(), lr=cfg.learning_rate, fused=True)
        o = len(mirror.step_perm)
        self.target_perm = np.concatenate([mirror.step_perm[3:] - 3, [o - 3, o - 2, o - 1]])
        self.target_sign = np.concatenate([mirror.step_sign[3:], LIN_SIGNS])

    def inputs(self, history: Tensor, heights: Tensor) -> Tensor:
        return torch.cat([history, heights], dim=1) if self.uses_heights else history

    def _mirrored(self, history, heights, vel, target):
        m = self.mirror
        return (m.history(history), m.heights(heights), vel * torch.tensor(LIN_SIGNS, dtype=vel.dtype, device=vel.device),
                Mirror._apply(target, self.target_perm, self.target_sign))

    def update(self, history: Tensor, heights: Tensor, next_vel: Tensor, next_target: Tensor) -> dict[str, float]:
        if self.cfg.mirror:
            mh, mhe, mv, mt = self._mirrored(history, heights, next_vel, next_target)
            history, heights = torch.cat([history, mh]), torch.cat([heights, mhe])
            next_vel, next_target = torch.cat([next_vel, mv]), torch.cat([next_target, mt])
        x = self.inputs(history, heights)
        n, mb = len(x), len(x) // self.cfg.minibatches
        vel_sum = swap_sum = 0.0
        count = 0
        for _ in range(self.cfg.epochs):
            order = torch.randperm(n, device=x.device)
            for i in range(self.cfg.minibatches):
                idx = order[i * mb:(i + 1) * mb]
                out = self.est.encoder(x.index_select(0, idx))  # 2x faster than x[idx] on these rows
                vel_loss = F.mse_loss(out[:, :3], next_vel[idx])
                sw = swap_loss(self.est, out[:, 3:], next_target.index_select(0, idx), self.cfg)
                loss = vel_loss + sw
                self.opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.est.parameters(), self.cfg.max_grad_norm)
                self.opt.step()
                vel_sum, swap_sum, count = vel_sum + float(vel_loss.detach()), swap_sum + float(sw.detach()), count + 1
        return {"vel_loss": vel_sum / count, "swap_loss": swap_sum / count}

    @torch.no_grad()
    def velocity_error(self, history: Tensor, heights: Tensor, true_vel: Tensor) -> float:
        """RMS velocity-estimate error, m/s (inputs on any device)."""
        dev = self.est.proto.weight.device
        vel, _ = self.est(self.inputs(history.to(dev), heights.to(dev)))
        return float(torch.sqrt(torch.mean(torch.sum((vel - true_vel.to(dev)) ** 2, dim=1))))
