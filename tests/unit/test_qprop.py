"""Q-Prop / IPG: unbiasedness and variance reduction of the control variate on a
linear-Gaussian bandit, the adaptive η, ν = 0 with η = 0 being TRPO's step exactly, and IPG's
off-policy (replay-state) deterministic term against autograd and finite differences."""

from __future__ import annotations

import copy
import csv

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos import qprop, trpo
from policylab.algos.qprop import control_variate, eta_weights
from policylab.config import build_config
from policylab.data import normalize
from policylab.errors import ConfigError
from policylab.nn import ActorCritic
from policylab.nn.qnets import EnsembleQ


def test_control_variate_keeps_the_mean_and_lowers_the_variance():
    """One state, π = N(θ, σ²I), r(a) = −‖a − a*‖², so ∇_θ E r = −2(θ − a*) exactly. A linear
    critic Q_w(a) = wᵀa near the Taylor expansion of r: for every fixed η the estimator
    ∇log π (Â − ηĀ) + η w has the likelihood-ratio estimator's mean (both within 4 standard
    errors of the exact gradient) and a smaller variance."""
    rng = np.random.default_rng(0)
    theta, a_star, sigma, n = np.array([0.5, -1.0]), np.array([1.5, 0.5]), 0.7, 200_000
    exact = -2.0 * (theta - a_star)
    w = exact + np.array([0.4, -0.3])  # an imperfect critic gradient ∇_a Q_w(μ)
    a = theta + sigma * rng.standard_normal((n, 2))
    r = -((a - a_star) ** 2).sum(1)
    adv = torch.as_tensor(r - (-((theta - a_star) ** 2).sum() - 2 * sigma ** 2))  # Â = r − E r
    score = (a - theta) / sigma ** 2  # ∇_θ log π(a)
    cv = control_variate(torch.as_tensor(np.tile(w, (n, 1))), torch.as_tensor(a),
                         torch.as_tensor(np.tile(theta, (n, 1)))).numpy()
    lr = score * adv.numpy()[:, None]
    for eta_v in (0.25, 0.5, 1.0):
        eta = eta_weights(adv, torch.as_tensor(cv), "fixed", eta_v).numpy()
        g = score * (adv.numpy() - eta * cv)[:, None] + eta[:, None] * w
        for est in (lr, g):
            se = est.std(0) / np.sqrt(n)
            assert np.all(np.abs(est.mean(0) - exact) < 4 * se)
        assert np.all(g.var(0) < lr.var(0))
    # a critic equal to a linear reward removes all variance: Â − Ā ≡ 0
    r_lin = a @ w
    adv_lin = r_lin - theta @ w
    g = score * (adv_lin - (a - theta) @ w)[:, None] + w
    np.testing.assert_allclose(g, np.tile(w, (n, 1)), atol=1e-9)


def test_adaptive_eta_on_hand_arrays():
    adv, cv = torch.tensor([1.0, -2.0, 3.0]), torch.tensor([0.5, 1.0, -1.0])
    assert eta_weights(adv, cv, "conservative").tolist() == [1.0, 0.0, 0.0]
    assert eta_weights(adv, cv, "aggressive").tolist() == [1.0, -1.0, -1.0]
    assert eta_weights(adv, cv, "fixed", 0.3).tolist() == pytest.approx([0.3] * 3)


def test_optimal_eta_is_the_batch_regression_coefficient():
    # Ā = [1, 2, 3, 4], Â = 0.5 Ā + [1, -1, -1, 1] (orthogonal to centred Ā): η* = 0.5
    cv = torch.tensor([1.0, 2.0, 3.0, 4.0])
    adv = 0.5 * cv + torch.tensor([1.0, -1.0, -1.0, 1.0])
    assert eta_weights(adv, cv, "optimal").tolist() == pytest.approx([0.5] * 4)
    # the residual Â − η*Ā has the least variance of any η on this batch
    var = [float((adv - e * cv).var()) for e in (0.3, 0.5, 0.7)]
    assert var[1] < var[0] and var[1] < var[2]
    assert eta_weights(-adv, cv, "optimal").tolist() == [0.0] * 4  # clipped below at 0
    assert eta_weights(4 * adv, cv, "optimal").tolist() == [1.0] * 4  # and above at 1
    assert eta_weights(adv, torch.zeros(4), "optimal").tolist() == [0.0] * 4  # no Var(Ā)


def test_critic_target_by_hand():
    y = qprop.critic_target(torch.tensor([1.0, 2.0]), torch.tensor([0.9, 0.9]),
                            torch.tensor([0.0, 1.0]), torch.tensor([10.0, 10.0]))
    assert y.tolist() == pytest.approx([10.0, 2.0])


def _batch(seed=0, B=64):
    obs_space = gym.spaces.Box(-1, 1, (3,))
    act_space = gym.spaces.Box(-1, 1, (2,))
    torch.manual_seed(seed)
    policy = ActorCritic(obs_space, act_space, hidden=(8,))
    obs = torch.randn(B, 3)
    act = policy.act(obs)
    adv = torch.randn(B)
    return policy, obs, act, adv


@pytest.mark.parametrize("with_critic", [False, True])
def test_nu_zero_eta_zero_is_trpo_step_exactly(with_critic):
    policy, obs, act, adv = _batch()
    twin = copy.deepcopy(policy)
    cfg = qprop.Config(eta="fixed", eta_value=0.0, nu=0.0)
    critic = EnsembleQ(3, 2, (8,), 1) if with_critic else None
    qprop.policy_step(cfg, policy, critic, obs, act, adv)
    trpo.policy_step(trpo.Config(), twin, obs, act, normalize(adv))
    for p, q in zip(policy.actor_parameters(), twin.actor_parameters()):
        assert torch.equal(p, q)
    assert not torch.equal(policy.pi.mean.weight, _batch()[0].pi.mean.weight)  # it moved


def test_nu_one_follows_the_deterministic_gradient():
    """ν = 1: the surrogate's gradient is ∇_θ E[Q_w(s, μ_θ(s))] (times the scale)."""
    policy, obs, act, adv = _batch(1)
    critic = EnsembleQ(3, 2, (8,), 1)
    d = policy.dist(obs)
    ratio = torch.exp(d.log_prob(act) - d.log_prob(act).detach())
    L = qprop.qprop_surrogate(ratio, adv, critic(obs, d.mean, frozen=True)[0],
                              torch.ones_like(adv), 1.0, 0.5)
    params = list(policy.actor_parameters())
    g = torch.autograd.grad(L, params, allow_unused=True)
    dpg = torch.autograd.grad(0.5 * critic(obs, policy.dist(obs).mean, frozen=True).mean(),
                              params, allow_unused=True)
    for a, b in zip(g, dpg):
        if a is None or b is None:
            assert (a is None or torch.all(a == 0)) and (b is None or torch.all(b == 0))
        else:
            torch.testing.assert_close(a, b)


# ----------------------------------------------------------------------------- IPG, off-policy
def _q_mu(critic, policy, states):
    """Q_w(s, μ_θ(s)) for each state. (M,)."""
    return critic(states, policy.dist(states).mean, frozen=True)[0]


def test_nu_one_on_replay_states_is_the_gradient_of_mean_q_over_those_states():
    """ν = 1, ipg_states='replay': ∇_θ L = scale · ∇_θ (1/M) Σ_m Q_w(s_m, μ_θ(s_m)) over the
    off-policy states s_m only, checked against autograd of that mean and, coordinate by
    coordinate on the output layer, against central finite differences (float64)."""
    policy, obs, act, adv = _batch(2)
    policy.double()
    obs = obs.double()
    act = act.double()
    adv = adv.double()
    critic = EnsembleQ(3, 2, (8,), 1).double()
    off = torch.randn(40, 3, generator=torch.Generator().manual_seed(7)).double() * 2.0
    scale = 0.7

    def L():
        d = policy.dist(obs)
        ratio = torch.exp(d.log_prob(act) - d.log_prob(act).detach())
        return qprop.qprop_surrogate(ratio, adv, critic(obs, d.mean, frozen=True)[0],
                                     torch.full_like(adv, 0.4), 1.0, scale,
                                     _q_mu(critic, policy, off))

    params = list(policy.actor_parameters())
    g = torch.autograd.grad(L(), params, allow_unused=True)
    oracle = torch.autograd.grad(scale * _q_mu(critic, policy, off).mean(), params,
                                 allow_unused=True)
    on_policy = torch.autograd.grad(scale * _q_mu(critic, policy, obs).mean(), params,
                                    allow_unused=True)
    w = policy.pi.mean.weight
    gw = g[[i for i, p in enumerate(params) if p is w][0]]
    assert not torch.allclose(gw, on_policy[[i for i, p in enumerate(params) if p is w][0]])
    for a, b in zip(g, oracle):
        if a is None or b is None:
            assert (a is None or torch.all(a == 0)) and (b is None or torch.all(b == 0))
        else:
            torch.testing.assert_close(a, b)
    eps = 1e-6
    with torch.no_grad():
        for idx in [(0, 0), (1, 3), (0, 7)]:
            w[idx] += eps
            up = float(L())
            w[idx] -= 2 * eps
            down = float(L())
            w[idx] += eps
            assert (up - down) / (2 * eps) == pytest.approx(float(gw[idx]), rel=1e-5, abs=1e-9)


def test_nu_one_replay_step_is_trpos_step_on_the_replay_dpg_objective():
    """The whole policy_step with ν = 1 and off_obs equals trpo.policy_step maximising
    E_{s∼β}[Q_w(s, μ_θ(s))] under the KL of the on-policy states."""
    policy, obs, act, adv = _batch(3)
    twin = copy.deepcopy(policy)
    critic = EnsembleQ(3, 2, (8,), 1)
    off = torch.randn(50, 3, generator=torch.Generator().manual_seed(1))
    cfg = qprop.Config(nu=1.0, ipg_states="replay")
    qprop.policy_step(cfg, policy, critic, obs, act, adv, off)
    trpo.policy_step(trpo.Config(), twin, obs, act, adv,
                     objective=lambda logp_old: _q_mu(critic, twin, off).mean())
    for p, q in zip(policy.actor_parameters(), twin.actor_parameters()):
        torch.testing.assert_close(p, q)
    assert not torch.equal(policy.pi.mean.weight, _batch(3)[0].pi.mean.weight)  # it moved


def test_nu_zero_with_replay_states_is_still_trpos_step_exactly():
    policy, obs, act, adv = _batch()
    twin = copy.deepcopy(policy)
    cfg = qprop.Config(eta="fixed", eta_value=0.0, nu=0.0, ipg_states="replay")
    qprop.policy_step(cfg, policy, EnsembleQ(3, 2, (8,), 1), obs, act, adv, torch.randn(30, 3))
    trpo.policy_step(trpo.Config(), twin, obs, act, normalize(adv))
    for p, q in zip(policy.actor_parameters(), twin.actor_parameters()):
        assert torch.equal(p, q)


@pytest.mark.parametrize("bad", [{"ipg_states": "behaviour"}, {"ipg_batch_size": -1}])
def test_ipg_options_validated(bad):
    with pytest.raises(ConfigError, match=next(iter(bad))):
        build_config(qprop.Config, bad)


def test_box_q_sees_the_action_the_environment_applies():
    """BoxQ: Q_w(s, a) = Q_w(s, clip(a)), and ∂Q/∂a is 0 in the coordinates outside the box and
    the bare critic's inside it."""
    q = EnsembleQ(3, 2, (8,), 1)
    box = qprop.BoxQ(q, torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0]))
    obs = torch.randn(4, 3)
    act = torch.tensor([[2.0, -0.5], [-3.0, 0.2], [0.3, 0.9], [0.0, 1.5]], requires_grad=True)
    inside = act.detach().clamp(-1.0, 1.0).requires_grad_(True)
    torch.testing.assert_close(box(obs, act), q(obs, inside))
    (g,) = torch.autograd.grad(box(obs, act).sum(), act)
    (g_bare,) = torch.autograd.grad(q(obs, inside).sum(), inside)
    out = act.detach().abs() > 1.0
    assert torch.all(g[out] == 0) and torch.all(g_bare[out] != 0)
    torch.testing.assert_close(g[~out], g_bare[~out])


class _Kill(Exception):
    pass


IPG_SMALL = dict(nu=1.0, ipg_states="replay", ipg_batch_size=32, qf_clip_actions=True,
                 num_envs=2, num_steps=50, learning_starts=100, qf_hidden=(16,), hidden=(16,),
                 qf_updates_ratio=0.2)


def test_ipg_replay_resume_equals_uninterrupted(tmp_path):
    """Replay, target critic, both optimisers and the replay-state draws all resume: an
    interrupted ν = 1 replay-state run ends with the uninterrupted run's parameters."""
    total = 600  # 6 iterations of 100 steps; the critic and the ν term start in the second
    full = pl.train("qprop", "Pendulum-v1", total_timesteps=total, seed=0, **IPG_SMALL)

    def kill_at_5(run):
        if run.iteration == 5:
            raise _Kill  # after logging iteration 5, before checkpointing it

    with pytest.raises(_Kill):
        pl.train("qprop", "Pendulum-v1", total_timesteps=total, seed=0,
                 run_dir=tmp_path / "r", checkpoint_every=2, callback=kill_at_5, **IPG_SMALL)
    resumed = pl.train("qprop", "Pendulum-v1", resume=tmp_path / "r", total_timesteps=total)
    a, b = full.policy.state_dict(), resumed.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    other = pl.train("qprop", "Pendulum-v1", total_timesteps=total, seed=0,
                     **{**IPG_SMALL, "ipg_states": "on_policy"}).policy.state_dict()
    assert not all(torch.equal(a[k], other[k]) for k in a)  # the replay states mattered
    rows = list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4, 5, 6]


def _bounded_batch(seed=0, B=64):
    obs_space = gym.spaces.Box(-1, 1, (3,))
    act_space = gym.spaces.Box(-1, 1, (2,))
    torch.manual_seed(seed)
    policy = qprop.build_policy(qprop.Config(bound_mean=True, hidden=(8,)), obs_space, act_space)
    obs = 3.0 * torch.randn(B, 3)
    act = policy.act(obs)
    return policy, obs, act, torch.randn(B)


def test_bound_mean_keeps_the_mean_in_the_box():
    policy, obs, _, _ = _bounded_batch()
    with torch.no_grad():
        policy.pi.mean.bias.fill_(5.0)  # the head's output far outside [−1, 1]
        mean = policy.dist(obs).mean
        act = policy(obs)
    assert float(mean.abs().max()) < 1.0 and torch.equal(act, mean)


def test_bound_mean_step_is_trpos_step_with_the_autograd_fvp():
    """With bound_mean (ν = 0, η = 0: TRPO's surrogate) the step equals trpo.policy_step with
    the autograd FVP through tanh; the closed form (a plain MLP mean's) refuses this policy."""
    policy, obs, act, adv = _bounded_batch(2)
    with torch.no_grad():  # means near the bound, where tanh' is far from 1
        policy.pi.mean.bias.fill_(1.0)
    twin, plain = copy.deepcopy(policy), copy.deepcopy(policy)
    cfg = qprop.Config(eta="fixed", eta_value=0.0, nu=0.0, bound_mean=True)  # fvp 'auto'
    qprop.policy_step(cfg, policy, EnsembleQ(3, 2, (8,), 1), obs, act, adv)
    trpo.policy_step(trpo.Config(fvp="autograd"), twin, obs, act, normalize(adv))
    for p, q in zip(policy.actor_parameters(), twin.actor_parameters()):
        assert torch.equal(p, q)
    moved = (policy.pi.mean.weight - _bounded_batch(2)[0].pi.mean.weight).detach().abs().max()
    assert float(moved) > 1e-3
    with pytest.raises(ConfigError, match="fvp='closed_form' needs"):
        trpo.policy_step(trpo.Config(fvp="closed_form"), plain, obs, act, normalize(adv))


@pytest.mark.parametrize("bad", [{"bound_mean": True, "fvp": "closed_form"},
                                 {"bound_mean": True, "policy": "gru"}])
def test_bound_mean_options_validated(bad):
    with pytest.raises(ConfigError, match="bound_mean"):
        build_config(qprop.Config, bad)


def test_nu_anneal_is_linear_to_zero(tmp_path):
    """ν_t = ν (1 − t / total_timesteps) at each iteration's step, t the steps collected so
    far (the last iteration's step has ν = 0), logged as ``nu``."""
    total = 600
    pl.train("qprop", "Pendulum-v1", total_timesteps=total, seed=0, run_dir=tmp_path / "r",
             **{**IPG_SMALL, "nu": 0.5, "nu_anneal": True})
    rows = list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))
    assert len(rows) == 6
    for r in rows:
        assert float(r["nu"]) == pytest.approx(0.5 * (1.0 - int(r["timesteps"]) / total), abs=1e-6)
    assert float(rows[-1]["nu"]) == 0.0
