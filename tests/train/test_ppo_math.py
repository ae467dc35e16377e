import torch

from pimd.train.ppo import log_prob


def test_log_prob_matches_torch_normal():
    g = torch.Generator().manual_seed(0)
    mu, a = torch.randn(64, 23, generator=g), torch.randn(64, 23, generator=g) * 3
    sigma = torch.rand(64, 23, generator=g) + 0.05
    want = torch.distributions.Normal(mu, sigma).log_prob(a).sum(-1)
    assert torch.allclose(log_prob(a, mu, sigma), want, atol=1e-5, rtol=1e-6)
    assert log_prob(mu, mu, sigma).gt(log_prob(mu + sigma, mu, sigma)).all()  # the density peaks at the mean
