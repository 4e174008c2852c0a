"""policylab.nn.fit: the critic's regression and the weighted maximum-likelihood fit, against
exact answers (the loss before a single full-batch step, the weighted empirical distribution,
the weighted mean and variance)."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

from policylab.data.sequence import RecurrentState, SequenceBuffer, collect_sequences
from policylab.envs import make_vec
from policylab.nn import ActorCritic
from policylab.nn.fit import fit_critic, fit_policy, fit_recurrent_critic, value_loss, weighted_nll
from policylab.nn.recurrent import RecurrentActorCritic

BOX3 = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)


def _regression(seed: int = 0, n: int = 256):
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 3, generator=g) * 2 - 1
    v_target = obs @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
    return obs, v_target


def test_fit_critic_returns_the_mean_loss_before_each_step() -> None:
    torch.manual_seed(0)
    policy = ActorCritic(BOX3, BOX3, hidden=(16,))
    obs, v_target = _regression()
    with torch.no_grad():
        before = float(value_loss(policy.value(obs), v_target))
    opt = torch.optim.Adam(policy.v.parameters(), lr=1e-2)
    # one full-batch step: the returned loss is the one the step was taken on
    assert fit_critic(policy, opt, obs, v_target, epochs=1, num_minibatches=1) == before
    with torch.no_grad():
        assert float(value_loss(policy.value(obs), v_target)) < before


@pytest.mark.parametrize("kw,steps", [(dict(num_minibatches=4), 8),
                                      (dict(batch_size=100), 6),  # 100 + 100 + 56 rows
                                      (dict(num_minibatches=4, batch_size=256), 2)])
def test_fit_critic_takes_a_step_per_minibatch(kw: dict, steps: int) -> None:
    torch.manual_seed(0)
    policy = ActorCritic(BOX3, BOX3, hidden=(4,))
    obs, v_target = _regression()
    opt = torch.optim.SGD(policy.v.parameters(), lr=1e-3)
    sizes: list[int] = []
    value = policy.value

    def counted(x: torch.Tensor) -> torch.Tensor:
        sizes.append(x.shape[0])
        return value(x)

    policy.value = counted  # type: ignore[method-assign]
    fit_critic(policy, opt, obs, v_target, epochs=2, **kw)
    assert len(sizes) == steps and sum(sizes) == 2 * 256


def test_fit_critic_fits_a_linear_target() -> None:
    torch.manual_seed(1)
    policy = ActorCritic(BOX3, BOX3, hidden=(32,))
    obs, v_target = _regression(1)
    opt = torch.optim.Adam(policy.v.parameters(), lr=1e-2)
    first = fit_critic(policy, opt, obs, v_target, epochs=2, num_minibatches=4)
    last = fit_critic(policy, opt, obs, v_target, epochs=150, num_minibatches=4)
    with torch.no_grad():
        final = float(value_loss(policy.value(obs), v_target))
    assert final < 5e-3 < first and last < first


def test_fit_recurrent_critic_steps_on_whole_sequences() -> None:
    torch.manual_seed(0)
    venv = make_vec("CartPole-v1", num_envs=2, seed=0)
    pol = RecurrentActorCritic(venv.single_observation_space, venv.single_action_space, "gru", 8)
    buf = SequenceBuffer.for_policy(16, 2, venv.single_observation_space,
                                    venv.single_action_space, pol)
    collect_sequences(venv, buf, venv.reset(), pol, RecurrentState(pol, 2))
    buf.v_target[:] = 1.5
    seq = buf.sequences()
    with torch.no_grad():
        before = float(value_loss(pol.value(seq), seq.flat().v_target))
    params = list(pol.v_rnn.parameters()) + list(pol.v.parameters())
    opt = torch.optim.Adam(params, lr=3e-2)
    assert fit_recurrent_critic(pol, opt, buf, epochs=1, num_minibatches=1) == pytest.approx(
        before, rel=1e-6)
    fit_recurrent_critic(pol, opt, buf, epochs=60, num_minibatches=2)
    with torch.no_grad():
        after = float(value_loss(pol.value(seq), seq.flat().v_target))
    assert after < 0.05 * before


def _cfg(optimizer: str, gradient: str, fit_iters: int, batch_size: int = 64
         ) -> SimpleNamespace:
    return SimpleNamespace(optimizer=optimizer, gradient=gradient, fit_iters=fit_iters,
                           learning_rate=5e-2, batch_size=batch_size)


@pytest.mark.parametrize("gradient", ["autograd", "closed_form"])
def test_fit_policy_reaches_the_weighted_empirical_distribution(gradient: str) -> None:
    """One state, weights u: argmax Σ u log π(a) is π(a) ∝ Σ_{i: a_i = a} u_i."""
    torch.manual_seed(0)
    space = gym.spaces.Discrete(3)
    policy = ActorCritic(BOX3, space, hidden=(8,), critic=False)
    n = 120
    obs = torch.full((n, 3), 0.25)
    act = torch.tensor([0, 1, 2] * (n // 3))
    weights = torch.tensor([1.0, 3.0, 6.0] * (n // 3))
    loss = fit_policy(_cfg("lbfgs", gradient, 100), policy, obs, act, weights)
    with torch.no_grad():
        probs = policy.dist(obs[:1]).probs[0]
    assert probs.tolist() == pytest.approx([0.1, 0.3, 0.6], abs=1e-3)
    exact = -(0.1 * np.log(0.1) + 0.3 * np.log(0.3) + 0.6 * np.log(0.6))
    assert loss == pytest.approx(exact, abs=1e-4)


@pytest.mark.parametrize("gradient", ["autograd", "closed_form"])
def test_fit_policy_adam_reaches_the_weighted_mean_and_std(gradient: str) -> None:
    """A Gaussian on one state: the weighted mean and the weighted standard deviation."""
    torch.manual_seed(0)
    space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    policy = ActorCritic(BOX3, space, hidden=(8,), critic=False)
    n = 256
    g = torch.Generator().manual_seed(3)
    obs = torch.full((n, 3), -0.5)
    act = 0.2 + 0.3 * torch.randn(n, 1, generator=g)
    weights = torch.rand(n, generator=g) + 0.5
    fit_policy(_cfg("adam", gradient, 300, batch_size=n), policy, obs, act, weights)
    w = weights / weights.sum()
    mean = float((w[:, None] * act).sum())
    std = float(((w[:, None] * (act - mean) ** 2).sum()).sqrt())
    with torch.no_grad():
        d = policy.dist(obs[:1])
    assert float(d.mean.detach()[0, 0]) == pytest.approx(mean, abs=1e-3)
    assert float(d.std.detach()[0, 0]) == pytest.approx(std, rel=1e-2)


def test_weighted_nll_and_the_two_gradients_agree() -> None:
    torch.manual_seed(2)
    space = gym.spaces.Discrete(4)
    a = ActorCritic(BOX3, space, hidden=(8,), critic=False)
    b = copy.deepcopy(a)
    g = torch.Generator().manual_seed(4)
    obs = torch.rand(50, 3, generator=g)
    act = torch.randint(0, 4, (50,), generator=g)
    weights = torch.rand(50, generator=g)
    la = fit_policy(_cfg("lbfgs", "autograd", 5), a, obs, act, weights)
    lb = fit_policy(_cfg("lbfgs", "closed_form", 5), b, obs, act, weights)
    assert la == pytest.approx(lb, rel=1e-5)
    with torch.no_grad():
        assert la == pytest.approx(float(weighted_nll(a.dist(obs).log_prob(act), weights)),
                                   rel=1e-6)
