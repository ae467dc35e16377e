import torch

from pimd.train.ppo import log_prob


def test_log_prob_matches_torch_normal():
    g = torch.Generator().manual_seed(0)
    mu, a = torch.randn(64, 23, generator=g), torch.randn(64, 23, generator=g) * 3
    sigma = torch.rand(64, 23, generator=g) + 0.05
    want = torch.distributions.Normal(mu, sigma).log_prob(a).sum(-1)
    assert torch.allclose(log_prob(a, mu, sigma), want, atol=1e-5, rtol=1e-6)
    assert log_prob(mu, mu, sigma).gt(log_prob(mu + sigma, mu, sigma)).all()  # the density peaks at the mean


def test_values_fill_the_batch_and_bootstrap_only_the_time_outs():
    from pimd.export.networks import PimActorCritic, PimDims
    from pimd.train.config import PpoConfig
    from pimd.train.ppo import PPO, Storage

    dims = PimDims(one_step=5, history_length=2, n_actions=3, critic_obs=7, n_heights=4)
    model = PimActorCritic(dims)
    ppo = PPO(model, PpoConfig(), mirror=None)
    s = Storage.empty(4, 6, dims.history_length * dims.one_step, dims.n_heights, dims.critic_obs, dims.n_actions,
                      dims.one_step)
    g = torch.Generator().manual_seed(1)
    s.critic[:] = torch.randn(4, 6, dims.critic_obs, generator=g)
    s.rewards[:] = torch.rand(4, 6, generator=g)
    s.timeouts[1, 2] = s.timeouts[3, 0] = 1.0
    before = s.rewards.clone()
    ppo.values(s)
    with torch.no_grad():
        want = torch.stack([model.critic(s.critic[t]).squeeze(-1) for t in range(4)])  # step by step, as collected
    assert torch.allclose(s.values, want, atol=1e-6)
    bumped = s.rewards != before
    assert bumped.sum() == 2 and bumped[1, 2] and bumped[3, 0]
    assert torch.allclose(s.rewards[1, 2], before[1, 2] + PpoConfig().gamma * want[1, 2])
