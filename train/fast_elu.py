"""ELU for training on CPU: torch's ELU kernel computes expm1, which this CPU build does not
vectorise (about 3.5x the cost of exp); the actor and critic spend a sixth of the PPO update in
it. Same function (within 1e-7 of F.elu), exp-based, one saved tensor for the backward pass, and two
allocations where the sum of exp(x) - 1 and max(x, 0) took four (the PPO update 1.48 -> 1.44 s)."""
from __future__ import annotations

import torch
from torch import Tensor, nn


class _Elu(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor) -> Tensor:
        e = torch.clamp(x, max=0.0).exp_()  # exp(x) below 0, 1 above
        ctx.save_for_backward(e)
        out = e - 1.0  # exp(x) - 1 >= x below 0 and 0 above: the larger of it and x is the ELU
        return torch.maximum(out, x, out=out)

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:
        (e,) = ctx.saved_tensors  # d elu / dx = exp(min(x, 0))
        return grad * e


class FastElu(nn.Module):
    def forward(self, x: Tensor) -> Tensor:
        return _Elu.apply(x)


def use_fast_elu(model: nn.Module) -> nn.Module:
    """Replace every nn.ELU (alpha 1) in `model` in place; parameters and state-dict keys are unchanged."""
    for name, child in model.named_children():
        if isinstance(child, nn.ELU) and child.alpha == 1.0:
            setattr(model, name, FastElu())
        else:
            use_fast_elu(child)
    return model
