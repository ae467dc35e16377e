"""bfloat16 hidden layers (opt-in): the same parameters and keys, float32 outputs and gradients, refused where the
device does not multiply bfloat16 natively, PPO's stored log-probabilities recomputed by the update, and an exported
float32 policy that acts as the trained one did."""
import dataclasses

import pytest
import torch
from torch import nn

from pimd.errors import PimdError
from pimd.export.checkpoint import read_source
from pimd.export.networks import PimActorCritic, PimDims
from pimd.train import precision
from pimd.train.config import EnvConfig, PpoConfig, TrainConfig
from pimd.train.ppo import log_prob
from pimd.train.precision import Bf16Linear, Fp32Linear, check, use_bf16_hidden
from pimd.train.runner import Runner

DIMS = PimDims(one_step=10, history_length=3, n_actions=4, critic_obs=12, n_heights=6)
NATIVE = precision.native_bf16(torch.device("cpu")) is not None
needs_native = pytest.mark.skipif(not NATIVE, reason="this CPU has no native bfloat16 matmul: bf16 is refused")


def _pair():
    ref = PimActorCritic(DIMS)
    mixed = PimActorCritic(DIMS)
    mixed.load_state_dict(ref.state_dict())
    params = list(mixed.parameters())
    use_bf16_hidden(mixed)
    return ref, mixed, params


def test_hidden_layers_swap_in_place_keeping_parameters_and_keys():
    ref, mixed, params = _pair()
    assert [id(p) for p in mixed.parameters()] == [id(p) for p in params]  # optimisers made before still hold them
    assert mixed.state_dict().keys() == ref.state_dict().keys()
    assert all(t.dtype == torch.float32 for t in mixed.state_dict().values())
    for name in ("actor", "critic"):
        linears = [m for m in getattr(mixed, name) if isinstance(m, nn.Linear)]
        assert all(type(m) is Bf16Linear for m in linears[:-1]) and type(linears[-1]) is Fp32Linear
    assert type(mixed.estimator.encoder[-1]) is Fp32Linear and type(mixed.estimator.target[0]) is Bf16Linear


def test_outputs_are_float32_within_bf16_rounding_and_gradients_reach_the_float32_weights():
    ref, mixed, _ = _pair()
    g = torch.Generator().manual_seed(0)
    x = torch.randn(256, DIMS.actor_in, generator=g)
    want, got = ref.actor(x), mixed.actor(x)
    assert got.dtype == torch.float32
    err = (got - want).norm() / want.norm()
    assert 1e-5 < err < 2e-2  # computed in bfloat16 (not float32), to its rounding
    want.square().sum().backward()
    got.square().sum().backward()
    for p, q in zip(ref.actor.parameters(), mixed.actor.parameters()):
        assert q.grad.dtype == torch.float32
        assert torch.nn.functional.cosine_similarity(p.grad.flatten(), q.grad.flatten(), dim=0) > 0.99


def test_bf16_is_taken_only_where_it_is_native(monkeypatch):
    cpu = torch.device("cpu")
    assert TrainConfig().matmul_precision == "fp32"
    monkeypatch.setattr(precision, "native_bf16", lambda device: None)
    check("fp32", cpu)
    with pytest.raises(PimdError) as e:
        check("bf16", cpu)
    assert str(e.value).startswith("matmul_precision 'bf16': the cpu has no native bfloat16 matmul") and "\n" not in str(e.value)
    monkeypatch.setattr(precision, "native_bf16", lambda device: "AMX-BF16")
    check("bf16", cpu)  # accepted


def _cfg(mode):
    return TrainConfig(robot="gr1", seed=5, save_interval=0, matmul_precision=mode,
                       env=dataclasses.replace(EnvConfig(), num_envs=16),
                       ppo=dataclasses.replace(PpoConfig(), steps_per_env=8))


@needs_native
def test_a_bf16_run_recomputes_its_stored_log_probs_and_exports_a_policy_that_acts_alike(tmp_path):
    r = Runner(_cfg("bf16"), tmp_path / "run", log=False)
    assert any(isinstance(mod, Bf16Linear) for mod in r.model.modules())
    path = r.learn(2)
    r.collect()  # a fresh batch by the trained policy, as the next update would see it
    s, m = r.storage, r.model
    hist, hts = s.flat("history"), s.flat("heights")
    with torch.no_grad():
        mu = m.actor(m.actor_input(hist, hts))
        # the update starts from ratio 1: acting (16 rows a step) and the update (the whole batch) compute alike
        assert (log_prob(s.flat("actions"), mu, s.flat("sigma")) - s.flat("log_probs")).abs().max() < 5e-3
        exported = PimActorCritic.from_state_dict(read_source(path).state, "test", r.contract.history_order)
        r.model.load_state_dict(read_source(path).state)
        mu = m.actor(m.actor_input(hist, hts))
        mu32 = exported.act_inference(hist, hts)
    # float32 deployment differs from the bfloat16-trained policy by far less than its exploration noise
    assert (mu32 - mu).abs().max() < 0.05 * s.flat("sigma").min()
    assert 0 < (mu32 - mu).norm() / mu.norm() < 2e-2
    r.close()


def test_fp32_run_has_no_bf16_layer_and_a_bad_precision_is_refused(tmp_path, capsys):
    r = Runner(_cfg("fp32"), tmp_path / "run", log=False)
    assert not any(isinstance(mod, (Bf16Linear, Fp32Linear)) for mod in r.model.modules())
    r.close()
    from pimd.train.cli import main

    assert main(["--robot", "gr1", "--out", str(tmp_path / "x"), "--set", "matmul_precision=fp16"]) == 2
    err = capsys.readouterr().err.strip()
    assert "'matmul_precision': value 'fp16' is not one of ['fp32', 'bf16']" in err and "\n" not in err
