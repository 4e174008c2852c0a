"""policylab.nn: MLP init, batch distributions against torch.distributions, heads, ActorCritic."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import distributions as td
from torch import nn

from policylab.errors import ConfigError, EnvError
from policylab.nn import (
    ActorCritic,
    Categorical,
    CategoricalHead,
    DiagGaussian,
    DiagGaussianHead,
    make_head,
    mlp,
)


def _assert_orthogonal(w: torch.Tensor, gain: float) -> None:
    w = w.detach().double()
    gram = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
    eye = torch.eye(gram.shape[0], dtype=gram.dtype)
    torch.testing.assert_close(gram, gain**2 * eye, atol=1e-5 * gain**2, rtol=0)


# ---------------------------------------------------------------------------------------- mlp
def test_mlp_shapes_and_orthogonal_init() -> None:
    torch.manual_seed(0)
    net = mlp(5, (16, 3), 7, activation="relu", out_gain=0.5)
    linears = [m for m in net if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(5, 16), (16, 3), (3, 7)]
    assert sum(isinstance(m, nn.ReLU) for m in net) == 2
    assert not isinstance(net[-1], nn.ReLU)  # no activation on the output
    for m, gain in zip(linears, (math.sqrt(2), math.sqrt(2), 0.5)):
        _assert_orthogonal(m.weight, gain)
        assert torch.count_nonzero(m.bias) == 0
    assert net(torch.randn(4, 5)).shape == (4, 7)
    assert net(torch.randn(2, 3, 5)).shape == (2, 3, 7)


def test_mlp_no_hidden_is_linear() -> None:
    net = mlp(3, (), 2, out_gain=1.0)
    assert len(net) == 1 and isinstance(net[0], nn.Linear)
    _assert_orthogonal(net[0].weight, 1.0)


def test_mlp_unknown_activation() -> None:
    with pytest.raises(ConfigError, match="use one of 'tanh', 'relu'"):
        mlp(3, (4,), 2, activation="swish2")
    with pytest.raises(ConfigError):
        mlp(3, (), 2, activation="nope")  # checked even without hidden layers


# ---------------------------------------------------------------------------------- Categorical
def _logits(b: int = 6, n: int = 4) -> torch.Tensor:
    return torch.randn(b, n, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 2


def test_categorical_matches_torch() -> None:
    logits, other = _logits(), _logits().flip(0) + 0.3
    ours, ref = Categorical(logits), td.Categorical(logits=logits)
    ours_q, ref_q = Categorical(other), td.Categorical(logits=other)
    a = torch.tensor([0, 1, 2, 3, 3, 1])
    torch.testing.assert_close(ours.log_prob(a), ref.log_prob(a))
    torch.testing.assert_close(ours.log_prob(a.double()), ref.log_prob(a))  # float actions too
    torch.testing.assert_close(ours.entropy(), ref.entropy())
    torch.testing.assert_close(ours.kl(ours_q), td.kl_divergence(ref, ref_q))
    torch.testing.assert_close(ours.probs, ref.probs)
    torch.testing.assert_close(ours.mode(), logits.argmax(-1))
    assert ours.log_prob(a).shape == ours.entropy().shape == ours.kl(ours_q).shape == (6,)
    torch.testing.assert_close(ours.kl(ours), torch.zeros(6, dtype=torch.float64))


def test_categorical_masked_logits() -> None:
    logits = torch.tensor([[0.0, -math.inf, 1.0]]).expand(5000, 3)
    d = Categorical(logits)
    torch.manual_seed(0)
    assert not (d.sample() == 1).any()
    assert torch.isfinite(d.entropy()).all()
    torch.testing.assert_close(d.entropy(), td.Categorical(logits=logits).entropy())


def test_categorical_sampling_frequencies() -> None:
    probs = torch.tensor([0.1, 0.2, 0.3, 0.4])
    d = Categorical(probs.log().expand(100_000, 4))
    torch.manual_seed(0)
    a = d.sample()
    assert a.dtype == torch.long and a.shape == (100_000,)
    freq = torch.bincount(a, minlength=4).double() / a.numel()
    # binomial std ≤ sqrt(.25 / 1e5) ≈ 0.0016; 0.006 ≈ 4 std
    torch.testing.assert_close(freq, probs.double(), atol=0.006, rtol=0)


def test_categorical_detach() -> None:
    logits = torch.randn(3, 2, requires_grad=True)
    d = Categorical(logits)
    old = d.detach()
    assert d.logits.requires_grad and not old.logits.requires_grad
    torch.testing.assert_close(old.logits, d.logits.detach())


# --------------------------------------------------------------------------------- DiagGaussian
def test_gaussian_matches_torch() -> None:
    g = torch.Generator().manual_seed(2)
    mean = torch.randn(5, 3, generator=g, dtype=torch.float64)
    log_std = torch.randn(3, generator=g, dtype=torch.float64) * 0.5  # broadcast over the batch
    mean_q = torch.randn(5, 3, generator=g, dtype=torch.float64)
    log_std_q = torch.randn(5, 3, generator=g, dtype=torch.float64) * 0.5  # per-sample
    ours, ours_q = DiagGaussian(mean, log_std), DiagGaussian(mean_q, log_std_q)

    def ref_of(m: torch.Tensor, s: torch.Tensor) -> td.Distribution:
        return td.Independent(td.Normal(m, s.exp().expand_as(m)), 1)

    ref, ref_q = ref_of(mean, log_std), ref_of(mean_q, log_std_q)
    a = torch.randn(5, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(ours.log_prob(a), ref.log_prob(a))
    torch.testing.assert_close(ours.entropy(), ref.entropy())
    torch.testing.assert_close(ours.kl(ours_q), td.kl_divergence(ref, ref_q))
    torch.testing.assert_close(ours_q.kl(ours), td.kl_divergence(ref_q, ref))
    torch.testing.assert_close(ours.mode(), mean)
    assert ours.log_prob(a).shape == ours.entropy().shape == ours.kl(ours_q).shape == (5,)
    assert ours.log_std.shape == (5, 3)


def test_gaussian_sampling_statistics() -> None:
    mean = torch.tensor([1.0, -2.0]).expand(200_000, 2)
    log_std = torch.tensor([0.0, math.log(0.5)])
    torch.manual_seed(0)
    a = DiagGaussian(mean, log_std).sample()
    assert a.shape == (200_000, 2) and a.dtype == torch.float32
    # std of the mean estimate ≤ 1/sqrt(2e5) ≈ 0.0022
    torch.testing.assert_close(a.mean(0), torch.tensor([1.0, -2.0]), atol=0.01, rtol=0)
    torch.testing.assert_close(a.std(0), torch.tensor([1.0, 0.5]), atol=0.01, rtol=0)


def test_gaussian_detach_and_sample_has_no_grad() -> None:
    mean = torch.zeros(2, 3, requires_grad=True)
    log_std = torch.zeros(3, requires_grad=True)
    d = DiagGaussian(mean, log_std)
    assert not d.sample().requires_grad
    old = d.detach()
    assert not old.mean.requires_grad and not old.log_std.requires_grad
    assert d.log_prob(torch.ones(2, 3)).requires_grad


# ------------------------------------------------------------------------------------- heads
def test_heads() -> None:
    torch.manual_seed(0)
    x = torch.randn(7, 5)
    ch = CategoricalHead(5, 3)
    d = ch(x)
    assert isinstance(d, Categorical) and d.logits.shape == (7, 3)
    _assert_orthogonal(ch.logits.weight, 0.01)

    gh = DiagGaussianHead(5, 2, log_std_init=-0.5)
    g = gh(x)
    assert isinstance(g, DiagGaussian) and g.mean.shape == (7, 2)
    assert isinstance(gh.log_std, nn.Parameter) and gh.log_std.shape == (2,)
    torch.testing.assert_close(g.log_std, torch.full((7, 2), -0.5))
    _assert_orthogonal(gh.mean.weight, 0.01)
    assert torch.count_nonzero(gh.mean.bias) == 0


def test_make_head_dispatch() -> None:
    assert isinstance(make_head(gym.spaces.Discrete(4), 8), CategoricalHead)
    box = gym.spaces.Box(-1.0, 1.0, shape=(3,))
    head = make_head(box, 8, log_std_init=0.3)
    assert isinstance(head, DiagGaussianHead)
    torch.testing.assert_close(head.log_std.data, torch.full((3,), 0.3))
    with pytest.raises(EnvError, match="Discrete and Box"):
        make_head(gym.spaces.MultiDiscrete([2, 3]), 8)
    with pytest.raises(EnvError, match="Box actions must be 1-D"):
        make_head(gym.spaces.Box(-1.0, 1.0, shape=(2, 2)), 8)
    with pytest.raises(EnvError, match="numbered from 0"):
        make_head(gym.spaces.Discrete(3, start=1), 8)


# ------------------------------------------------------------------------------- ActorCritic
OBS = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
DISCRETE = gym.spaces.Discrete(3)
BOX = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("space", [DISCRETE, BOX], ids=["discrete", "box"])
def test_actor_critic_shapes(space: gym.Space, shared: bool) -> None:
    torch.manual_seed(0)
    ac = ActorCritic(OBS, space, hidden=(8, 8), shared=shared)
    obs = torch.randn(5, 4)
    discrete = isinstance(space, gym.spaces.Discrete)
    act_shape, act_dtype = ((5,), torch.long) if discrete else ((5, 2), torch.float32)

    for a in (ac.act(obs, deterministic=False), ac.act(obs, deterministic=True), ac(obs)):
        assert a.shape == act_shape and a.dtype == act_dtype and not a.requires_grad
    torch.testing.assert_close(ac(obs), ac.dist(obs).mode())
    assert ac.value(obs).shape == (5,)

    action, logp, value = ac.act_value(obs)
    assert action.shape == act_shape and action.dtype == act_dtype
    assert logp.shape == value.shape == (5,)
    assert not (logp.requires_grad or value.requires_grad)
    torch.testing.assert_close(logp, ac.dist(obs).log_prob(action))
    torch.testing.assert_close(value, ac.value(obs))

    # any leading batch shape: a whole (T, N) rollout at once
    assert ac.value(torch.randn(3, 5, 4)).shape == (3, 5)
    assert ac.dist(torch.randn(3, 5, 4)).log_prob(ac.act(torch.randn(3, 5, 4))).shape == (3, 5)


def test_actor_critic_parameters_split() -> None:
    ac = ActorCritic(OBS, BOX, hidden=(8,))
    actor, critic = ac.actor_parameters(), ac.critic_parameters()
    ids = {id(p) for p in actor} | {id(p) for p in critic}
    assert len(ids) == len(actor) + len(critic) == len(list(ac.parameters()))
    assert any(p is ac.pi.log_std for p in actor)
    # critic: orthogonal gain 1.0 on its output layer
    _assert_orthogonal(ac.v[-1].weight, 1.0)

    shared = ActorCritic(OBS, BOX, hidden=(8,), shared=True)
    assert len(shared.critic_parameters()) == 2  # just the linear value head
    assert len(list(shared.parameters())) == len(shared.actor_parameters()) + 2


def test_actor_critic_without_critic() -> None:
    ac = ActorCritic(OBS, DISCRETE, hidden=(), critic=False)
    obs = torch.randn(3, 4)
    with pytest.raises(ConfigError, match="critic=False"):
        ac.value(obs)
    _, logp, value = ac.act_value(obs)
    torch.testing.assert_close(value, torch.zeros(3))
    assert ac.critic_parameters() == []
    assert ac.dist(obs).logits.shape == (3, 3)  # hidden=() → linear policy on raw obs


def test_actor_critic_flattens_observations() -> None:
    space = gym.spaces.Box(0.0, 1.0, shape=(2, 3), dtype=np.float32)
    ac = ActorCritic(space, DISCRETE, hidden=(8,))
    assert ac.obs_dim == 6
    assert ac.act(torch.rand(5, 2, 3)).shape == (5,)
    assert ac.value(torch.rand(4, 5, 2, 3)).shape == (4, 5)


def test_actor_critic_rejects_non_box_observations() -> None:
    with pytest.raises(EnvError, match="Box observation"):
        ActorCritic(gym.spaces.Discrete(5), DISCRETE)
