"""The trainer's matmul precision: float32 (the default), or bfloat16 hidden layers (opt-in, native devices only).

With `bf16` every MLP of the trained model (actor, critic, estimator encoder and target) casts its
input and weights to bfloat16 in each hidden layer, and its output layer computes in float32 from the
last hidden activations. The weights, the optimiser, the losses, the PPO ratio and KL stay float32.
The same modules act during collection and are trained in the update, so the log-probabilities PPO
stores are those it recomputes (the ratio starts at 1), and the checkpoint holds float32 weights that
pimd-export exports unchanged; the exported float32 policy differs from the trained one by the
bfloat16 rounding of its hidden activations (`tests/train/test_precision.py` bounds it).

Why opt-in: on a CPU with AMX (or AVX512-BF16) a bfloat16 matmul of the PPO minibatch's layers runs
about 6x as fast as float32 (1.4 -> 0.22 ms for 1536 x 512 x 256 on 2 cores), and a 2-core run trains
on 1.18x the samples per second; but over three seeds of GR-1 on flat ground it learnt less per
iteration (iterations 401-450: mean reward 6.1 vs 7.9), which took back most of that speed
(docs/runs/gr1_precision_compare.png). Without native support bfloat16 is emulated and slower than
float32, so it is refused there."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pimd.errors import PimdError
from pimd.export.networks import Mlp
from pimd.train.config import MatmulPrecision


def native_bf16(device: torch.device) -> str | None:
    """What multiplies bfloat16 natively on `device` (a short name), or None."""
    if device.type == "cuda":
        return "CUDA bf16" if torch.cuda.is_bf16_supported(including_emulation=False) else None
    if torch.cpu._is_amx_tile_supported():
        return "AMX-BF16"
    if torch.cpu._is_avx512_bf16_supported():
        return "AVX512-BF16"
    return None


def check(mode: MatmulPrecision, device: torch.device) -> None:
    """Refuse `bf16` where the device does not multiply it natively (emulated, it is slower than fp32)."""
    if mode == "bf16" and native_bf16(device) is None:
        raise PimdError(f"matmul_precision 'bf16': the {device.type} has no native bfloat16 matmul (AMX, AVX512-BF16 "
                        "or a CUDA GPU from Ampere on) and would emulate it, slower than fp32: use 'fp32'")


class Bf16Linear(nn.Linear):
    """A hidden layer: input, weight and bias in bfloat16 (the gradient reaches the float32 weights)."""

    def forward(self, x: Tensor) -> Tensor:
        return F.linear(x.to(torch.bfloat16), self.weight.to(torch.bfloat16), self.bias.to(torch.bfloat16))


class Fp32Linear(nn.Linear):
    """An output layer after bfloat16 hidden layers: computed in float32."""

    def forward(self, x: Tensor) -> Tensor:
        return F.linear(x.float(), self.weight, self.bias)


def _swapped(layer: nn.Linear, cls: type[nn.Linear]) -> nn.Linear:
    new = cls(layer.in_features, layer.out_features, device="meta")
    new.weight, new.bias = layer.weight, layer.bias  # the same Parameters: optimisers and state-dict keys unchanged
    return new


def use_bf16_hidden(model: nn.Module) -> nn.Module:
    """Make every Mlp in `model` (in place) compute its hidden layers in bfloat16 and its output in float32."""
    for mlp in [m for m in model.modules() if isinstance(m, Mlp)]:
        names = [name for name, child in mlp.named_children() if isinstance(child, nn.Linear)]
        if len(names) < 2:
            continue
        for name in names[:-1]:
            setattr(mlp, name, _swapped(getattr(mlp, name), Bf16Linear))
        setattr(mlp, names[-1], _swapped(getattr(mlp, names[-1]), Fp32Linear))
    return model
