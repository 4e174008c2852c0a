"""REINFORCE: the score-function estimator is unbiased for the exact tabular policy gradient,
biased variants are caught, the linear time-feature baseline is the closed-form ridge fit, and
its episode clock restarts at episode boundaries.

The unbiasedness test uses the *exact* discounted estimator of ∇η(θ), η = Σ_s ρ0(s) V^π(s):

    ĝ(τ) = Σ_t γ^t ∇_θ log π_θ(a_t|s_t) (Ĝ_t − b(s_t)),   Ĝ_t = Σ_{k≥t} γ^{k−t} r_k,

(``reinforce_loss(..., discount=γ^t)``). The training loop drops γ^t, as is standard; that
variant is biased for ∇η, and the test shows it.
"""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

from policylab.algos import reinforce
from policylab.algos.reinforce import Config, build_policy, reinforce_loss
from policylab.config import build_config
from policylab.data import discounted_returns
from policylab.data.baselines import EpisodeClock, LinearFeatureBaseline, ridge_fit, time_features
from policylab.errors import ConfigError
from policylab.tabular import TabularMDP, exact_policy_gradient
from policylab.tabular.exact import q_pi, softmax_policy, v_pi

GAMMA = 0.8
S_LIVE, A = 3, 2  # three live states and one absorbing terminal state (index 3)


def _mdp() -> TabularMDP:
    """Episodes start in state 0 and move at random among the live states, each step ending
    with probability 0.25–0.4; rewards depend strongly on the action (a clear gradient)."""
    rng = np.random.default_rng(0)
    S = S_LIVE + 1
    P = np.zeros((A, S, S))
    for a in range(A):
        for s in range(S_LIVE):
            stop = rng.uniform(0.25, 0.4)
            P[a, s, :S_LIVE] = (1.0 - stop) * rng.dirichlet(np.ones(S_LIVE))
            P[a, s, S_LIVE] = stop
    P[:, S_LIVE, S_LIVE] = 1.0  # absorbing, reward 0
    R = np.zeros((S, A))
    R[:S_LIVE] = rng.uniform(-0.3, 0.3, size=(S_LIVE, A)) + np.array([[1.0, -1.0], [-1.0, 1.0],
                                                                      [1.0, -1.0]])
    init = np.eye(S)[0]  # later steps visit states 1, 2 more: γ^t matters
    return TabularMDP(P, R, GAMMA, initial=init)


def _sample_episodes(mdp: TabularMDP, pi: np.ndarray, n: int, horizon: int,
                     rng: np.random.Generator) -> SimpleNamespace:
    """n episodes in parallel, flattened to their M live steps.

    Returns t, episode, s, a ``(M,)`` and the reward-to-go Ĝ_t and return Ĝ_0 of each step's
    episode ``(M,)`` (rewards after absorption are 0), computed with ``discounted_returns``.
    """
    P, cum_pi = mdp.P, np.cumsum(pi, axis=1)
    s = rng.choice(mdp.num_states, size=n, p=mdp.initial)
    live = ~mdp.absorbing[s]
    states, actions, rewards, alive, term = [], [], [], [], []
    for _ in range(horizon):
        a = (rng.random(n)[:, None] > cum_pi[s]).sum(1).clip(0, A - 1)
        cdf = np.cumsum(P[a, s], axis=1)
        s_next = (rng.random(n)[:, None] > cdf).sum(1).clip(0, mdp.num_states - 1)
        states.append(s)
        actions.append(a)
        rewards.append(np.where(live, mdp.R[s, a], 0.0))
        alive.append(live)
        ends = live & mdp.absorbing[s_next]
        term.append(ends)
        live, s = live & ~ends, s_next
        if not live.any():
            break
    assert not live.any(), "an episode outlived the horizon; raise it"
    rew, terminated = np.stack(rewards), np.stack(term)  # (H, n)
    G = discounted_returns(rew, terminated, np.zeros_like(terminated), GAMMA)  # (H, n)
    t_idx, e_idx = np.nonzero(np.stack(alive))
    return SimpleNamespace(n=n, t=t_idx, episode=e_idx, s=np.stack(states)[t_idx, e_idx],
                           a=np.stack(actions)[t_idx, e_idx], G=G[t_idx, e_idx],
                           G0=G[0, e_idx])


def _per_episode_gradients(theta: np.ndarray, ep: SimpleNamespace, baseline: np.ndarray,
                           discounted: bool = True, reward_to_go: bool = True,
                           check_total: bool = False) -> np.ndarray:
    """ĝ(τ) for each episode from ``reinforce_loss``, shape (n, S, A).

    The loss's gradient w.r.t. the logit rows θ[s_m] gathered per step (a leaf of shape (M, A))
    gives each step's contribution; summing them per episode gives ĝ(τ), and summing over all
    steps gives ∇_θ of the loss (checked against autograd through θ itself).
    ``reward_to_go=False`` uses Ĝ_0 at every step (the trajectory form).
    """
    M, (S, nA) = len(ep.s), theta.shape
    a = torch.as_tensor(ep.a)
    G = torch.as_tensor(ep.G if reward_to_go else ep.G0)
    disc = torch.as_tensor(GAMMA ** ep.t.astype(float)) if discounted else None
    b = torch.as_tensor(baseline[ep.s, ep.a] if baseline.ndim == 2 else baseline[ep.s])
    rows = torch.tensor(theta[ep.s], requires_grad=True)  # (M, A) logits θ[s_t]
    logp = torch.log_softmax(rows, dim=1)[torch.arange(M), a]
    reinforce_loss(logp, G, b, disc).backward()
    contrib = -M * rows.grad.numpy()  # (M, A): each step's term of ĝ (undoing the mean's 1/M)
    g = np.stack([np.bincount(ep.episode * S + ep.s, weights=contrib[:, j],
                              minlength=ep.n * S) for j in range(nA)], axis=1)
    g = g.reshape(ep.n, S, nA)
    if check_total:
        th = torch.tensor(theta, requires_grad=True)
        logp2 = torch.log_softmax(th[torch.as_tensor(ep.s)], dim=1)[torch.arange(M), a]
        reinforce_loss(logp2, G, b, disc).backward()
        np.testing.assert_allclose(-M / ep.n * th.grad.numpy(), g.mean(0), atol=1e-10)
    return g


@pytest.fixture(scope="module")
def setting():
    mdp = _mdp()
    theta = np.random.default_rng(1).normal(size=(mdp.num_states, A))
    pi = softmax_policy(theta)
    episodes = _sample_episodes(mdp, pi, n=20_000, horizon=100, rng=np.random.default_rng(2))
    exact = exact_policy_gradient(mdp, theta)
    return SimpleNamespace(mdp=mdp, theta=theta, pi=pi, ep=episodes, exact=exact)


def _z(g: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """(mean − exact) / standard error, per component (0 where a component never varies)."""
    mean, se = g.mean(0), g.std(0, ddof=1) / np.sqrt(len(g))
    diff = mean - exact
    assert np.all(np.abs(diff[se == 0]) < 1e-12)
    return np.where(se > 0, diff / np.where(se > 0, se, 1.0), 0.0)


@pytest.mark.parametrize("baseline", ["none", "state", "v_pi"])
def test_estimator_is_unbiased_for_exact_gradient(setting, baseline: str) -> None:
    S = setting.mdp.num_states
    b = {"none": np.zeros(S),
         "state": np.random.default_rng(3).normal(size=S) * 2.0,  # any b(s) keeps it unbiased
         "v_pi": v_pi(setting.mdp, setting.pi)}[baseline]
    g = _per_episode_gradients(setting.theta, setting.ep, b, check_total=baseline == "none")
    se = g.std(0, ddof=1) / np.sqrt(len(g))
    assert np.max(np.abs(setting.exact) / np.maximum(se, 1e-12)) > 30  # the test has power
    z = _z(g, setting.exact)
    assert np.all(np.abs(z) < 4.0), f"z-scores {z.round(2)}"


def test_trajectory_form_is_unbiased_too(setting) -> None:
    # ∇log p(τ) R(τ) = Σ_t ∇log π(a_t|s_t) · Σ_k γ^k r_k: no γ^t on the score, no reward-to-go
    g = _per_episode_gradients(setting.theta, setting.ep, np.zeros(setting.mdp.num_states),
                               discounted=False, reward_to_go=False)
    assert np.all(np.abs(_z(g, setting.exact)) < 4.0)


@pytest.mark.parametrize("variant", ["no_discount", "action_baseline", "wrong_sign",
                                     "discounted_trajectory"])
def test_biased_variants_are_far(setting, variant: str) -> None:
    S = setting.mdp.num_states
    if variant == "no_discount":  # the practical estimator: a different direction than ∇η
        g = _per_episode_gradients(setting.theta, setting.ep, np.zeros(S), discounted=False)
    elif variant == "action_baseline":  # b = Q^π(s, a) depends on the action: E[ĝ] = 0
        g = _per_episode_gradients(setting.theta, setting.ep, q_pi(setting.mdp, setting.pi))
    elif variant == "wrong_sign":
        g = -_per_episode_gradients(setting.theta, setting.ep, np.zeros(S))
    else:  # γ^t on the score *and* the full return Ĝ_0: discounts the rewards twice
        g = _per_episode_gradients(setting.theta, setting.ep, np.zeros(S), reward_to_go=False)
    assert np.abs(_z(g, setting.exact)).max() > 10.0


def test_reinforce_loss_hand_values() -> None:
    logp = torch.tensor([np.log(0.5), np.log(0.25)], requires_grad=True)
    G, b = torch.tensor([3.0, 1.0]), torch.tensor([1.0, 2.0])
    loss = reinforce_loss(logp, G, b)
    # −½ [log ½ · 2 + log ¼ · (−1)] = −½ [−1.3863 + 1.3863] = 0
    assert loss.item() == pytest.approx(0.0, abs=1e-7)
    loss.backward()
    np.testing.assert_allclose(logp.grad.numpy(), [-1.0, 0.5])  # −(G − b) / B
    d = torch.tensor([1.0, 0.5])
    assert reinforce_loss(logp, G, b, d).item() == pytest.approx(
        -0.5 * (np.log(0.5) * 2 + 0.5 * np.log(0.25) * -1))
    # the weight is a constant: no gradient flows into the returns or the baseline
    G2, b2 = G.clone().requires_grad_(), b.clone().requires_grad_()
    reinforce_loss(logp.detach().requires_grad_(), G2, b2).backward()
    assert G2.grad is None and b2.grad is None


# ----------------------------------------------------------------------------- linear baseline
def test_time_features_layout_and_clip() -> None:
    obs = np.array([[1.0, -20.0], [0.5, 3.0]])
    phi = time_features(obs, np.array([0, 250]))
    assert phi.shape == (2, 2 * 2 + 4) and phi.dtype == np.float64
    np.testing.assert_allclose(phi[0], [1, -10, 1, 100, 0, 0, 0, 1])
    np.testing.assert_allclose(phi[1], [0.5, 3, 0.25, 9, 2.5, 6.25, 15.625, 1])


def test_ridge_fit_matches_lstsq() -> None:
    rng = np.random.default_rng(0)
    obs, t = rng.normal(size=(500, 4)), rng.integers(0, 200, size=500)
    X = time_features(obs, t)
    y = X @ rng.normal(size=X.shape[1]) + 0.1 * rng.normal(size=500)
    lam = 1e-5
    w, used = ridge_fit(X, y, lam)
    assert used == lam
    # closed-form ridge as an augmented least-squares problem [X; √λ I] w ≈ [y; 0]
    Xa = np.vstack([X, np.sqrt(lam) * np.eye(X.shape[1])])
    ya = np.r_[y, np.zeros(X.shape[1])]
    w_ref = np.linalg.lstsq(Xa, ya, rcond=None)[0]
    np.testing.assert_allclose(w, w_ref, rtol=1e-6, atol=1e-8)

    lin = LinearFeatureBaseline(obs_dim=4, reg=lam)
    np.testing.assert_array_equal(lin.predict(obs, t), np.zeros(500))  # unfitted: b = 0
    lin.fit(obs, t, y)
    np.testing.assert_allclose(lin.predict(obs, t), X @ w_ref, rtol=1e-6, atol=1e-8)
    other = LinearFeatureBaseline(obs_dim=4)
    other.load_state_dict(lin.state_dict())
    np.testing.assert_array_equal(other.coeffs, lin.coeffs)


def test_ridge_fit_raises_reg_when_ill_conditioned() -> None:
    rng = np.random.default_rng(1)
    x = 1e3 * rng.normal(size=100)
    X = np.stack([x, x, np.ones(100)], axis=1)  # two identical columns of large scale
    y = 2.0 * x + 1.0
    w, used = ridge_fit(X, y, 1e-5)
    assert used > 1e-5 and np.all(np.isfinite(w))
    np.testing.assert_allclose(X @ w, y, rtol=1e-4, atol=1e-3)


def _tr(terminated, truncated) -> SimpleNamespace:
    return SimpleNamespace(terminated=np.array(terminated), truncated=np.array(truncated))


def test_episode_clock_resets_at_episode_boundaries() -> None:
    clock = EpisodeClock(num_envs=2)
    # env 0 terminates on its 3rd step; env 1 is truncated on its 2nd and 4th
    for term, trunc in [([0, 0], [0, 0]), ([0, 0], [0, 1]), ([1, 0], [0, 0]),
                        ([0, 0], [0, 1]), ([0, 0], [0, 0])]:
        clock.on_transition(_tr(np.array(term, bool), np.array(trunc, bool)))
    np.testing.assert_array_equal(clock.pop(), [[0, 0], [1, 1], [2, 0], [0, 1], [1, 0]])
    np.testing.assert_array_equal(clock.t, [2, 1])  # carried into the next batch
    assert clock.pop().shape == (0, 2)
    saved = clock.state_dict()
    fresh = EpisodeClock(2)
    fresh.load_state_dict(saved)
    fresh.on_transition(_tr(np.array([False, True]), np.array([False, False])))
    np.testing.assert_array_equal(fresh.pop(), [[2, 1]])
    np.testing.assert_array_equal(fresh.t, [3, 0])


# ----------------------------------------------------------------------------- config & policy
def test_config_rejects_bad_values_by_name() -> None:
    for key, value in [("baseline", "critic"), ("learning_rate", -1.0), ("gamma", 1.5),
                       ("vf_iters", 0), ("max_grad_norm", 0.0), ("ent_coef", -0.1)]:
        with pytest.raises(ConfigError, match=key):
            build_config(Config, {key: value}, algo="reinforce")
    assert build_config(Config, {"baseline": "linear"}).baseline == "linear"


@pytest.mark.parametrize("baseline", ["none", "value", "linear"])
def test_build_policy_has_critic_only_for_value_baseline(baseline: str) -> None:
    cfg = Config(baseline=baseline)
    obs_space = gym.spaces.Box(-1, 1, (3,))
    policy = build_policy(cfg, obs_space, gym.spaces.Discrete(2))
    assert (policy.v is not None) == (baseline == "value")
    a = policy.act(torch.zeros(5, 3))
    assert a.shape == (5,) and a.dtype == torch.long
    box = build_policy(cfg, obs_space, gym.spaces.Box(-1, 1, (2,)))
    assert box.act(torch.zeros(5, 3), deterministic=True).shape == (5, 2)


def test_registered() -> None:
    from policylab import registry

    spec = registry.get("reinforce")
    assert spec.config_cls is reinforce.Config and spec.paper == "Williams 1992"
    assert spec.action_spaces == ("discrete", "box")
