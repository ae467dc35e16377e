"""DAgger's student update: the actor's action mean pulled to the teacher's action (mean squared error,
in the student's action space) on the states visited, whoever acted in them. The states of the last
`buffer` samples are kept (DAgger's aggregated data set, bounded): each update draws its minibatches
from all of them, so the student does not forget the states of earlier iterations. The estimator is
not trained here (its own losses train it on the same data), nor the std or the critic."""
from __future__ import annotations

import torch
from torch import Tensor

from pimd.export.networks import PimActorCritic
from pimd.train.config import DaggerConfig


class Distiller:
    def __init__(self, model: PimActorCritic, cfg: DaggerConfig, device: torch.device):
        self.model, self.cfg = model, cfg
        self.opt = torch.optim.Adam(model.actor.parameters(), lr=cfg.learning_rate)
        d = model.dims
        cap = cfg.buffer
        self.data = {"history": torch.zeros(cap, d.history_length * d.one_step, device=device),
                     "heights": torch.zeros(cap, d.n_heights, device=device),
                     "labels": torch.zeros(cap, d.n_actions, device=device),
                     "weight": torch.zeros(cap, device=device)}
        self.size = self.next = 0

    def loss(self, history: Tensor, heights: Tensor, labels: Tensor, weight: Tensor) -> Tensor:
        mu = self.model.act_inference(history, heights if self.model.dims.perceptive else None)
        per = ((mu - labels) ** 2).mean(-1)
        return (per * weight).sum() / weight.sum().clamp_min(1.0)

    def _add(self, batch: dict[str, Tensor]) -> None:
        cap = self.cfg.buffer
        batch = {k: v[-cap:] for k, v in batch.items()}
        n = len(batch["history"])
        idx = (self.next + torch.arange(n, device=batch["history"].device)) % cap
        for k, v in batch.items():
            self.data[k][idx] = v
        self.next, self.size = (self.next + n) % cap, min(cap, self.size + n)

    def update(self, history: Tensor, heights: Tensor, labels: Tensor, weight: Tensor) -> dict[str, float]:
        """`weight` (B,) 1 where the teacher's label is usable. Returns the loss on this iteration's states
        before learning from them (DAgger's measure: how far the student is from the teacher where the student
        goes) and the mean of the last `minibatches` steps' losses (on the buffer)."""
        batch = {"history": history, "heights": heights, "labels": labels, "weight": weight}
        with torch.no_grad():
            before = float(self.loss(history, heights, labels, weight))
        self._add(batch)
        mb = len(history) // self.cfg.minibatches
        fit = []
        for _ in range(self.cfg.epochs * self.cfg.minibatches):
            idx = torch.randint(0, self.size, (mb,), device=history.device)
            loss = self.loss(*(self.data[k].index_select(0, idx) for k in ("history", "heights", "labels", "weight")))
            self.opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.model.actor.parameters(), self.cfg.max_grad_norm)
            self.opt.step()
            fit.append(float(loss.detach()))
        return {"distill_loss": before, "distill_loss_fit": sum(fit[-self.cfg.minibatches:]) / self.cfg.minibatches}

    def get_state(self) -> dict:
        return {"optimizer": self.opt.state_dict(), "size": self.size, "next": self.next,
                **{k: v[:self.size].cpu().clone() for k, v in self.data.items()}}

    def set_state(self, st: dict) -> None:
        self.opt.load_state_dict(st["optimizer"])
        self.size, self.next = int(st["size"]), int(st["next"])
        for k, v in self.data.items():
            v[:self.size] = st[k].to(v.device)
