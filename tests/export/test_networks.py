import math

import pytest
import torch

from pimd.errors import ContractError
from pimd.export.networks import (BlindPolicy, PerceptivePolicy, PimActorCritic, PimDims, StandPolicy, deployable,
                                  dims_from_state_dict)

# The Go1 table of shared/facts/him-pim-model.md (one_step 45, history 6, 12 actions, critic obs 238).
GO1_SHAPES = {
    "std": (12,),
    "estimator.encoder.0.weight": (128, 270), "estimator.encoder.0.bias": (128,),
    "estimator.encoder.2.weight": (64, 128), "estimator.encoder.2.bias": (64,),
    "estimator.encoder.4.weight": (19, 64), "estimator.encoder.4.bias": (19,),
    "estimator.target.0.weight": (128, 45), "estimator.target.0.bias": (128,),
    "estimator.target.2.weight": (64, 128), "estimator.target.2.bias": (64,),
    "estimator.target.4.weight": (16, 64), "estimator.target.4.bias": (16,),
    "estimator.proto.weight": (32, 16),
    "actor.0.weight": (512, 64), "actor.0.bias": (512,),
    "actor.2.weight": (256, 512), "actor.2.bias": (256,),
    "actor.4.weight": (128, 256), "actor.4.bias": (128,),
    "actor.6.weight": (12, 128), "actor.6.bias": (12,),
    "critic.0.weight": (512, 238), "critic.0.bias": (512,),
    "critic.2.weight": (256, 512), "critic.2.bias": (256,),
    "critic.4.weight": (128, 256), "critic.4.bias": (128,),
    "critic.6.weight": (1, 128), "critic.6.bias": (1,),
}


def test_default_sizes_give_himlocos_keys_and_shapes():
    model = PimActorCritic(PimDims(one_step=45, history_length=6, n_actions=12, critic_obs=238))
    assert {k: tuple(v.shape) for k, v in model.state_dict().items()} == GO1_SHAPES


@pytest.mark.parametrize("dims", [
    PimDims(one_step=66, history_length=6, n_actions=19, critic_obs=300, n_heights=96),
    PimDims(one_step=78, history_length=4, n_actions=23, critic_obs=250),
    PimDims(one_step=66, history_length=10, n_actions=19, critic_obs=120, n_heights=50, latent=8, n_prototypes=64,
            estimator_hidden=(256, 256), target_hidden=(64,), actor_hidden=(256, 128), critic_hidden=(64, 64, 64, 32)),
])
def test_sizes_are_read_back_from_the_shapes(dims):
    model = PimActorCritic(dims)
    assert dims_from_state_dict(model.state_dict(), "ckpt") == dims
    again = PimActorCritic.from_state_dict(model.state_dict(), "ckpt")
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), again.state_dict().values()))


@pytest.mark.parametrize("order", ["newest_first", "newest_last"])
@pytest.mark.parametrize("n_heights", [0, 96])
def test_deployable_takes_the_current_step_by_history_order(order, n_heights):
    torch.manual_seed(0)
    dims = PimDims(one_step=66, history_length=6, n_actions=19, critic_obs=100, n_heights=n_heights)
    model = PimActorCritic(dims, order).eval()
    hist = torch.randn(4, 6 * 66)
    heights = torch.randn(4, n_heights) if n_heights else None
    current = hist[:, :66] if order == "newest_first" else hist[:, -66:]
    with torch.no_grad():
        est = model.estimator.encoder(hist if heights is None else torch.cat([hist, heights], 1))
        vel, latent = est[:, :3], est[:, 3:] / est[:, 3:].norm(dim=1, keepdim=True)
        parts = [current] + ([heights] if heights is not None else []) + [vel, latent]
        manual = model.actor(torch.cat(parts, 1))
        net = deployable(model)
        assert isinstance(net, PerceptivePolicy if n_heights else BlindPolicy)
        out = net(hist) if heights is None else net(hist, heights)
        assert torch.allclose(out, manual, atol=1e-6)
        assert torch.allclose(model.act_inference(hist, heights), manual, atol=1e-6)
        other = deployable(PimActorCritic.from_state_dict(model.state_dict(), "x",
                                                          "newest_last" if order == "newest_first" else "newest_first"))
        out_other = other(hist) if heights is None else other(hist, heights)
        assert not torch.allclose(out_other, manual, atol=1e-3)


def test_estimator_latent_is_normalised_and_detached_from_the_actor_loss():
    model = PimActorCritic(PimDims(one_step=66, history_length=6, n_actions=19, critic_obs=100, n_heights=96))
    hist, heights = torch.randn(3, 396), torch.randn(3, 96)
    vel, latent = model.estimator(model.estimator_input(hist, heights))
    assert vel.shape == (3, 3) and torch.allclose(latent.norm(dim=1), torch.ones(3))
    model.distribution(hist, heights).sample().sum()  # the sampling path works
    model.act_inference(hist, heights).sum().backward()
    assert model.estimator.encoder[0].weight.grad is None and model.actor[0].weight.grad is not None
    assert model.evaluate(torch.randn(3, 100)).shape == (3, 1)
    assert torch.allclose(model.estimator.encode_target(torch.randn(3, 66)).norm(dim=1), torch.ones(3))


def test_stand_policy_gives_zeros_for_any_input():
    net = StandPolicy(19)
    x = torch.full((2, 396), math.nan)
    assert torch.equal(net(x), torch.zeros(2, 19))


def test_inconsistent_shapes_are_named():
    state = PimActorCritic(PimDims(one_step=66, history_length=6, n_actions=19, critic_obs=100)).state_dict()
    bad = dict(state, **{"actor.2.weight": torch.zeros(256, 500)})
    with pytest.raises(ContractError, match=r"key 'actor.2.weight' has shape \(256, 500\): its input 500 .* output 512"):
        dims_from_state_dict(bad, "f.pt")
    bad = {k: v for k, v in state.items() if k != "actor.4.bias"}
    with pytest.raises(ContractError, match="missing key 'actor.4.bias'"):
        dims_from_state_dict(bad, "f.pt")
    with pytest.raises(ContractError, match="unexpected key 'foo.weight'"):
        dims_from_state_dict(dict(state, **{"foo.weight": torch.zeros(1)}), "f.pt")
