import torch
import torch.nn.functional as F
from torch import nn

from pimd.export.networks import PimActorCritic, PimDims
from pimd.train.fast_elu import FastElu, use_fast_elu


def test_fast_elu_matches_torch_elu_and_its_gradient():
    x = (torch.randn(4096) * 4).requires_grad_()
    g = torch.randn(4096)
    want = F.elu(x)
    (gw,) = torch.autograd.grad(want, x, g)
    got = FastElu()(x)
    (gg,) = torch.autograd.grad(got, x, g)
    assert torch.allclose(got, want, atol=2e-7, rtol=0)
    assert torch.allclose(gg, gw, atol=5e-7, rtol=1e-6)


def test_swapped_model_keeps_its_keys_and_outputs():
    dims = PimDims(one_step=10, history_length=3, n_actions=4, critic_obs=12, n_heights=6)
    ref = PimActorCritic(dims)
    fast = PimActorCritic(dims)
    fast.load_state_dict(ref.state_dict())
    use_fast_elu(fast)
    assert not any(isinstance(m, nn.ELU) for m in fast.modules())
    assert sum(isinstance(m, FastElu) for m in fast.modules()) == sum(isinstance(m, nn.ELU) for m in ref.modules())
    assert fast.state_dict().keys() == ref.state_dict().keys()
    x = torch.randn(8, dims.actor_in)
    assert torch.allclose(fast.actor(x), ref.actor(x), atol=1e-6)
