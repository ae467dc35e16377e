"""The estimator's training: Sinkhorn balances prototype usage, the swapped-prediction loss and the
velocity regression both fall on data with a learnable structure, mirrored samples included."""
import dataclasses

import pytest
import torch
import torch.nn.functional as F

from pimd.export.networks import HimEstimator, PimDims
from pimd.robot_config import load_robot_config
from pimd.train.config import EnvConfig, EstimatorConfig
from pimd.train.env import TrainEnv
from pimd.train.estimator import EstimatorTrainer, sinkhorn
from pimd.train.tiles import build_terrain_world
from pimd.train.world import build_train_world


def test_sinkhorn_gives_each_sample_one_unit_and_balances_the_prototypes():
    g = torch.Generator().manual_seed(0)
    z = F.normalize(torch.randn(512, 16, generator=g), dim=-1)
    skew = torch.zeros(16)
    skew[0] = 2.0  # prototypes bunched on one side: a plain softmax favours a few of them
    protos = F.normalize(torch.randn(32, 16, generator=g) + skew, dim=-1)
    scores = z @ protos.T
    q = sinkhorn(scores, eps=0.05, iters=3)
    assert torch.allclose(q.sum(1), torch.ones(512), atol=1e-5) and (q >= 0).all()
    plain = torch.softmax(scores / 0.05, dim=1).sum(0)
    usage = q.sum(0)
    assert usage.std() < 0.5 * plain.std()
    assert usage.min() > 0.5 * 512 / 32 > plain.min()


@pytest.fixture(scope="module")
def gr1():
    w = build_train_world(load_robot_config("gr1"), build_terrain_world("flat"))
    env = TrainEnv(w, EnvConfig(num_envs=4, nthread=0))
    yield env
    env.close()


@pytest.fixture
def one_thread():
    """Small matmuls: one thread is fastest, and it does not stall when other jobs hold the cores."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.parametrize("mirror", [False, True])
def test_training_lowers_both_losses(gr1, mirror, one_thread):
    """Velocity = a fixed linear map of the newest step, next target = the newest step: both learnable."""
    env, g = gr1, torch.Generator().manual_seed(1)
    torch.manual_seed(1)
    o, H = env.one_step, env.H
    dims = PimDims(one_step=o, history_length=H, n_actions=env.n, critic_obs=env.critic_dim, n_heights=env.grid.size)
    est = HimEstimator(dims)
    cfg = dataclasses.replace(EstimatorConfig(), epochs=1, mirror=mirror)
    trainer = EstimatorTrainer(est, cfg, env.mirror, uses_heights=True)
    n = 1024
    history = torch.randn(n, H * o, generator=g)
    heights = torch.randn(n, env.grid.size, generator=g)
    w = torch.randn(o, 3, generator=g) * 0.2
    vel = history[:, :o] @ w
    target = history[:, :o].clone()
    first = trainer.update(history, heights, vel, target)
    for _ in range(40):
        last = trainer.update(history, heights, vel, target)
    assert last["vel_loss"] < 0.2 * first["vel_loss"]
    # from 0.108 (uniform scores) to 0.100-0.103 here; no loss can go below 0.088 at temperature 3, 32 prototypes
    assert last["swap_loss"] < first["swap_loss"] - 0.003
    err = trainer.velocity_error(history, heights, vel)
    assert err < 0.5 * float(vel.norm(dim=1).pow(2).mean().sqrt())
