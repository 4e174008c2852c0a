"""TRPO and TNPG steps on fixed synthetic batches: the surrogate by hand, the KL bound, the line
search's backtracking and rejection, TNPG's second-order KL, the configs' validation."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
import torch

from policylab.algos import tnpg, trpo
from policylab.config import build_config
from policylab.errors import ConfigError
from policylab.nn import ActorCritic, Categorical, DiagGaussian
from policylab.optim.trust_region import flat_params, natural_gradient, set_flat_params

D = torch.float64


def _batch(kind: str, n: int = 256, hidden: tuple[int, ...] = (8,), seed: int = 0
           ) -> tuple[ActorCritic, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A float64 policy and a batch (obs, act from π_old, standardized adv)."""
    torch.manual_seed(seed)
    obs_space = gym.spaces.Box(-1.0, 1.0, (4,))
    act_space = gym.spaces.Discrete(3) if kind == "categorical" else gym.spaces.Box(-1, 1, (2,))
    policy = ActorCritic(obs_space, act_space, hidden=hidden).to(D)
    obs = torch.randn(n, 4, dtype=D)
    with torch.no_grad():
        act = policy.dist(obs).sample()
    adv = torch.randn(n, dtype=D)
    return policy, obs, act, (adv - adv.mean()) / adv.std(correction=0)


def _kl(policy: ActorCritic, theta_old: torch.Tensor, obs: torch.Tensor) -> float:
    """Exact mean KL(π_{θ_old} ‖ π_θ) between θ_old and the policy's current parameters."""
    params = policy.actor_parameters()
    theta = flat_params(params)
    set_flat_params(params, theta_old)
    with torch.no_grad():
        old = trpo.frozen(policy.dist(obs))  # a copy: log_std would alias the parameter
        set_flat_params(params, theta)
        return float(old.kl(policy.dist(obs)).mean())


# ----------------------------------------------------------------------------- pure functions
def test_surrogate_by_hand() -> None:
    logp = torch.log(torch.tensor([0.5, 0.2, 0.3]))
    logp_old = torch.log(torch.tensor([0.25, 0.4, 0.3]))
    adv = torch.tensor([1.0, -2.0, 4.0])
    # ratios 2, 0.5, 1  →  (2·1 + 0.5·(−2) + 1·4) / 3 = 5/3
    assert math.isclose(float(trpo.surrogate(logp, logp_old, adv)), 5.0 / 3.0, rel_tol=1e-6)
    # at θ = θ_old: L = mean Â and ∇_logp L = Â / B
    lp = logp_old.clone().requires_grad_(True)
    L = trpo.surrogate(lp, logp_old, adv)
    L.backward()
    assert math.isclose(float(L.detach()), 1.0, rel_tol=1e-6)
    torch.testing.assert_close(lp.grad, adv / 3)


def test_mean_kl_by_hand() -> None:
    p = Categorical(torch.log(torch.tensor([[0.5, 0.5], [0.9, 0.1]])))
    q = Categorical(torch.log(torch.tensor([[0.25, 0.75], [0.9, 0.1]])))
    kl0 = 0.5 * math.log(0.5 / 0.25) + 0.5 * math.log(0.5 / 0.75)
    assert math.isclose(float(trpo.mean_kl(p, q)), kl0 / 2, rel_tol=1e-5)
    a = DiagGaussian(torch.zeros(1, 1), torch.zeros(1))
    b = DiagGaussian(torch.ones(1, 1), torch.full((1,), math.log(2.0)))
    # log 2 + (1 + 1) / (2·4) − ½
    assert math.isclose(float(trpo.mean_kl(a, b)), math.log(2) + 0.25 - 0.5, rel_tol=1e-6)


def test_value_loss_and_explained_variance() -> None:
    v, y = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 4.0, 0.0])
    assert math.isclose(float(trpo.value_loss(v, y)), 0.5 * (0 + 4 + 9) / 3, rel_tol=1e-6)
    assert trpo.explained_variance(y, y) == 1.0
    assert math.isclose(trpo.explained_variance(torch.full((3,), 5.0), y), 0.0, abs_tol=1e-6)
    assert math.isnan(trpo.explained_variance(v, torch.ones(3)))


# ----------------------------------------------------------------------------- TRPO step
@pytest.mark.parametrize("kind", ["categorical", "gaussian"])
@pytest.mark.parametrize("max_kl", [0.01, 0.05])
def test_trpo_step_respects_kl_bound_and_improves(kind: str, max_kl: float) -> None:
    policy, obs, act, adv = _batch(kind)
    theta_old = flat_params(policy.actor_parameters())
    critic_before = flat_params(policy.critic_parameters())
    cfg = trpo.Config(max_kl=max_kl)
    stats = trpo.policy_step(cfg, policy, obs, act, adv)
    assert stats["accepted"] == 1.0
    kl = _kl(policy, theta_old, obs)
    assert 0.0 < kl <= max_kl
    assert math.isclose(stats["kl"], kl, rel_tol=1e-9)
    assert stats["surrogate_improvement"] > 0.0
    # the quadratic model is good at this radius: the full step is taken, KL ≈ δ
    assert stats["backtracks"] == 0.0 and kl > 0.5 * max_kl
    torch.testing.assert_close(flat_params(policy.critic_parameters()), critic_before)


def test_trpo_line_search_backtracks_when_the_full_step_overshoots() -> None:
    # Â rewards actions near the mean, so the step shrinks σ; the exact KL grows like σ_old²/σ²,
    # far faster than the quadratic model: at δ = 1 the full step's KL is ≈ 2.
    policy, obs, _, _ = _batch("gaussian", n=2048, hidden=())
    with torch.no_grad():
        d = policy.dist(obs)
        act = d.sample()
        z2 = ((act - d.mean) / d.std).square().sum(-1)
    adv = -(z2 - z2.mean()) / z2.std(correction=0)
    cfg = trpo.Config(max_kl=1.0, accept_ratio=0.0)
    theta_old = flat_params(policy.actor_parameters())

    # the full step β s of the quadratic model, by hand
    old = policy.dist(obs).detach()
    L = trpo.surrogate(policy.dist(obs).log_prob(act), old.log_prob(act), adv)
    ng = natural_gradient(L, lambda: trpo.mean_kl(old, policy.dist(obs)),
                          policy.actor_parameters(), cfg.cg_damping, cfg.cg_iters)
    set_flat_params(policy.actor_parameters(),
                    theta_old + math.sqrt(2 * cfg.max_kl / ng.sFs) * ng.step_dir)
    assert _kl(policy, theta_old, obs) > 1.5 * cfg.max_kl
    set_flat_params(policy.actor_parameters(), theta_old)

    stats = trpo.policy_step(cfg, policy, obs, act, adv)
    assert stats["accepted"] == 1.0 and stats["backtracks"] >= 1
    kl = _kl(policy, theta_old, obs)
    assert kl <= cfg.max_kl and stats["surrogate_improvement"] > 0
    # the accepted step is the first candidate θ_old + 0.8ᵏ β s inside the region
    step = flat_params(policy.actor_parameters()) - theta_old
    full = stats["step_size"] * ng.step_dir
    torch.testing.assert_close(step, cfg.backtrack_ratio ** stats["backtracks"] * full)


@pytest.mark.parametrize("kind", ["categorical", "gaussian"])
def test_trpo_keeps_old_params_when_no_candidate_passes(kind: str) -> None:
    policy, obs, act, adv = _batch(kind)
    theta_old = flat_params(policy.actor_parameters())
    # a huge radius and a single candidate: the step overshoots and nothing is accepted
    stats = trpo.policy_step(trpo.Config(max_kl=50.0, max_backtracks=1, accept_ratio=0.5),
                             policy, obs, act, adv)
    assert stats["accepted"] == 0.0 and stats["backtracks"] == 1.0
    assert torch.equal(flat_params(policy.actor_parameters()), theta_old)
    assert stats["kl"] == 0.0 and stats["surrogate_improvement"] == 0.0
    # a zero advantage gives g = 0: no step at all
    stats = trpo.policy_step(trpo.Config(), policy, obs, act, torch.zeros_like(adv))
    assert stats["accepted"] == 0.0 and stats["step_size"] == 0.0
    assert torch.equal(flat_params(policy.actor_parameters()), theta_old)


# ----------------------------------------------------------------------------- TNPG step
@pytest.mark.parametrize("kind", ["categorical", "gaussian"])
def test_tnpg_step_kl_is_delta_to_second_order(kind: str) -> None:
    # a linear policy: its Fisher is well conditioned, so CG converges with almost no damping
    policy, obs, act, adv = _batch(kind, hidden=())
    theta_old = flat_params(policy.actor_parameters())
    ratios = []
    for delta in (1e-3, 1e-4, 1e-5):
        set_flat_params(policy.actor_parameters(), theta_old)
        # converged CG, (almost) no damping: ½ (αs)ᵀF(αs) = δ, so KL = δ + O(δ^{3/2})
        cfg = tnpg.Config(max_kl=delta, cg_iters=100, cg_damping=1e-8)
        stats = tnpg.policy_step(cfg, policy, obs, act, adv)
        kl = _kl(policy, theta_old, obs)
        assert math.isclose(stats["kl"], kl, rel_tol=1e-9)
        assert stats["surrogate_improvement"] > 0
        ratios.append(kl / delta)
    errs = [abs(r - 1.0) for r in ratios]
    assert errs[-1] < 0.01, ratios
    assert errs[2] < errs[0]  # the relative error shrinks like √δ


def test_tnpg_step_size_formula() -> None:
    policy, obs, act, adv = _batch("categorical")
    theta_old = flat_params(policy.actor_parameters())
    cfg = tnpg.Config(max_kl=0.05)
    old = policy.dist(obs).detach()
    L = trpo.surrogate(policy.dist(obs).log_prob(act), old.log_prob(act), adv)
    ng = natural_gradient(L, lambda: trpo.mean_kl(old, policy.dist(obs)),
                          policy.actor_parameters(), cfg.cg_damping, cfg.cg_iters)
    stats = tnpg.policy_step(cfg, policy, obs, act, adv)
    alpha = math.sqrt(2 * cfg.max_kl / float(ng.g @ ng.step_dir))  # sqrt(2δ / gᵀF⁻¹g)
    assert math.isclose(stats["step_size"], alpha, rel_tol=1e-9)
    torch.testing.assert_close(flat_params(policy.actor_parameters()) - theta_old,
                               alpha * ng.step_dir)


# ----------------------------------------------------------------------------- configs
@pytest.mark.parametrize("module", [trpo, tnpg])
@pytest.mark.parametrize("bad", [{"max_kl": 0.0}, {"cg_iters": 0}, {"gamma": 1.5},
                                 {"num_minibatches": 10**6}, {"activation": "sigmoid"}])
def test_config_validation(module, bad: dict) -> None:
    with pytest.raises(ConfigError, match=next(iter(bad))):
        build_config(module.Config, bad)


@pytest.mark.parametrize("bad", [{"backtrack_ratio": 1.0}, {"max_backtracks": 0},
                                 {"accept_ratio": -0.1}])
def test_trpo_line_search_options_validated(bad: dict) -> None:
    with pytest.raises(ConfigError, match=next(iter(bad))):
        build_config(trpo.Config, bad)


def test_frozen_old_policy_does_not_follow_in_place_updates() -> None:
    policy, obs, _, _ = _batch("gaussian", hidden=())
    old = trpo.frozen(policy.dist(obs))
    with torch.no_grad():
        policy.pi.log_std.add_(1.0)  # what set_flat_params does to θ
        torch.testing.assert_close(old.log_std, torch.zeros_like(old.log_std))
        assert float(trpo.mean_kl(old, policy.dist(obs))) > 0.5


@pytest.mark.parametrize("kind", ["gaussian", "categorical"])
def test_fisher_products_on_a_subsample_equal_a_hand_built_step(kind: str) -> None:
    """fvp_subsample=0.1 (rllab's first public commit): F from ⌊0.1·B⌋ rows drawn without
    replacement, g and the step full-batch — checked against natural_gradient on those rows."""
    policy, obs, act, adv = _batch(kind, n=300)
    params = policy.actor_parameters()
    theta_old = flat_params(params)
    cfg = tnpg.Config(max_kl=0.01, cg_damping=1e-5, fvp_subsample=0.1, fvp="autograd")
    torch.manual_seed(123)
    tnpg.policy_step(cfg, policy, obs, act, adv)
    theta_step = flat_params(params)
    # by hand: the same rows, the same generator state
    set_flat_params(params, theta_old)
    torch.manual_seed(123)
    idx = torch.randperm(300)[:30]
    with torch.no_grad():
        old_all = trpo.frozen(policy.dist(obs))
        old_sub = trpo.frozen(policy.dist(obs[idx]))
    L = trpo.surrogate(policy.dist(obs).log_prob(act), old_all.log_prob(act), adv)
    ng = natural_gradient(L, lambda: trpo.mean_kl(old_sub, policy.dist(obs[idx])), params,
                          1e-5, cfg.cg_iters)
    alpha = math.sqrt(2 * 0.01 / float(ng.g.dot(ng.step_dir)))
    torch.testing.assert_close(theta_step, theta_old + alpha * ng.step_dir, rtol=1e-9, atol=1e-12)
    # and it is not the full-batch step
    set_flat_params(params, theta_old)
    tnpg.policy_step(tnpg.Config(max_kl=0.01, cg_damping=1e-5, fvp="autograd"), policy, obs,
                     act, adv)
    assert not torch.allclose(flat_params(params), theta_step)


def test_trpo_with_subsampled_fisher_still_bounds_the_full_batch_kl() -> None:
    policy, obs, act, adv = _batch("gaussian", n=400)
    theta_old = flat_params(policy.actor_parameters())
    stats = trpo.policy_step(trpo.Config(max_kl=0.01, fvp_subsample=0.1), policy, obs, act, adv)
    assert stats["accepted"] == 1.0
    assert 0.0 < _kl(policy, theta_old, obs) <= 0.01  # the line search is full-batch
    with pytest.raises(ConfigError, match="fvp_subsample"):
        build_config(trpo.Config, {"fvp_subsample": 0.0})


def _reference_trpo_step(cfg, policy, obs, act, adv):
    """TRPO's step written plainly: a fresh forward pass for every quantity (the definition the
    step's shared passes must equal bit for bit)."""
    from policylab.optim.trust_region import backtracking_line_search

    params = policy.actor_parameters()
    with torch.no_grad():
        old = trpo.frozen(policy.dist(obs))
        logp_old = old.log_prob(act)
    theta_old = flat_params(params)
    L_old = trpo.surrogate(policy.dist(obs).log_prob(act), logp_old, adv)
    ng = natural_gradient(L_old, lambda: trpo.mean_kl(old, policy.dist(obs)), params,
                          cfg.cg_damping, cfg.cg_iters)
    beta = math.sqrt(2.0 * cfg.max_kl / ng.sFs)

    def f(theta):
        set_flat_params(params, theta)
        with torch.no_grad():
            return -float(trpo.surrogate(policy.dist(obs).log_prob(act), logp_old, adv))

    def ok(theta):
        with torch.no_grad():
            return float(trpo.mean_kl(old, policy.dist(obs))) <= cfg.max_kl

    theta_new, accepted, k = backtracking_line_search(
        f, theta_old, beta * ng.step_dir, expected_improve=float(ng.g.dot(beta * ng.step_dir)),
        max_backtracks=cfg.max_backtracks, ratio=cfg.backtrack_ratio, accept=ok,
        accept_ratio=cfg.accept_ratio)
    set_flat_params(params, theta_new)
    with torch.no_grad():
        new = policy.dist(obs)
        L_new = trpo.surrogate(new.log_prob(act), logp_old, adv)
        return theta_new, {"surrogate_improvement": float(L_new - L_old.detach()),
                           "kl": float(trpo.mean_kl(old, new)),
                           "entropy": float(new.entropy().mean()), "backtracks": float(k),
                           "accepted": float(accepted)}


@pytest.mark.parametrize("kind,max_kl,ratio,tries", [
    ("gaussian", 0.01, 0.1, 5), ("categorical", 0.01, 0.1, 5),
    ("gaussian", 0.3, 0.9999, 1)])  # the last: the one candidate fails, θ_old is kept
def test_trpo_step_equals_its_plain_definition_bit_for_bit(kind: str, max_kl: float,
                                                           ratio: float, tries: int) -> None:
    """The step evaluates each candidate once and reuses π_old's pass; same floats as a fresh
    forward pass for every quantity."""
    policy, obs, act, adv = _batch(kind, n=300)
    theta0 = flat_params(policy.actor_parameters())
    cfg = trpo.Config(max_kl=max_kl, fvp="autograd", accept_ratio=ratio, max_backtracks=tries)
    want_theta, want = _reference_trpo_step(cfg, policy, obs, act, adv)
    set_flat_params(policy.actor_parameters(), theta0)
    got = trpo.policy_step(cfg, policy, obs, act, adv)
    assert torch.equal(flat_params(policy.actor_parameters()), want_theta)
    for k, v in want.items():
        assert got[k] == v, k
    assert got["accepted"] == (0.0 if ratio > 0.99 else 1.0)


@pytest.mark.parametrize("kind", ["gaussian", "categorical"])
def test_tnpg_step_equals_its_plain_definition_bit_for_bit(kind: str) -> None:
    policy, obs, act, adv = _batch(kind, n=300)
    params = policy.actor_parameters()
    theta0 = flat_params(params)
    cfg = tnpg.Config(max_kl=0.01, fvp="autograd")
    with torch.no_grad():
        old = trpo.frozen(policy.dist(obs))
    L = trpo.surrogate(policy.dist(obs).log_prob(act), old.log_prob(act), adv)
    ng = natural_gradient(L, lambda: trpo.mean_kl(old, policy.dist(obs)), params,
                          cfg.cg_damping, cfg.cg_iters)
    want = theta0 + math.sqrt(2 * cfg.max_kl / float(ng.g.dot(ng.step_dir))) * ng.step_dir
    set_flat_params(params, theta0)
    tnpg.policy_step(cfg, policy, obs, act, adv)
    assert torch.equal(flat_params(params), want)
