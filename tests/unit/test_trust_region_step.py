"""policylab.optim.trust_region.natural_gradient: the CG direction against the explicit
(F + λI)⁻¹ g of a tiny policy, with F from ``torch.autograd.functional.hessian``."""

from __future__ import annotations

import math

import gymnasium as gym
import pytest
import torch
from torch.autograd.functional import hessian
from torch.func import functional_call

from policylab.nn import ActorCritic
from policylab.optim.trust_region import flat_params, natural_gradient, natural_step_size

D = torch.float64


def _tiny(kind: str) -> tuple[ActorCritic, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A float64 policy with a few dozen actor parameters and a fixed batch (obs, act, adv)."""
    torch.manual_seed(0)
    obs_space = gym.spaces.Box(-1.0, 1.0, (3,))
    act_space = gym.spaces.Discrete(3) if kind == "categorical" else gym.spaces.Box(-1, 1, (2,))
    policy = ActorCritic(obs_space, act_space, hidden=(4,), log_std_init=-0.5).to(D)
    for p in policy.pi.parameters():  # a non-trivial π_old (the default init is near-uniform)
        torch.nn.init.normal_(p, std=0.5)
    obs = torch.randn(32, 3, dtype=D)
    with torch.no_grad():
        act = policy.dist(obs).sample()
    adv = torch.randn(32, dtype=D)
    return policy, obs, act, adv


def _explicit(policy: ActorCritic, obs: torch.Tensor, act: torch.Tensor,
              adv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """g = ∇L and the mean-KL Hessian F at θ_old, both from functional calls of flat θ."""
    params = policy.actor_parameters()
    ids = {id(p) for p in params}
    names = [n for n, p in policy.named_parameters() if id(p) in ids]
    shapes = [p.shape for p in params]
    theta0 = flat_params(params)
    old = policy.dist(obs).detach()

    def dist_of(theta: torch.Tensor):
        chunks = theta.split([math.prod(s) for s in shapes])
        tensors = {n: c.view(s) for n, c, s in zip(names, chunks, shapes)}
        return _call(policy, tensors, obs)

    def kl_of(theta: torch.Tensor) -> torch.Tensor:
        return old.kl(dist_of(theta)).mean()

    def surrogate_of(theta: torch.Tensor) -> torch.Tensor:
        return (torch.exp(dist_of(theta).log_prob(act) - old.log_prob(act)) * adv).mean()

    F = hessian(kl_of, theta0)  # (P, P)
    g = torch.autograd.functional.jacobian(surrogate_of, theta0)  # (P,)
    return g, F


class _Dist(torch.nn.Module):
    """Wraps ``policy.dist`` as a forward so that ``functional_call`` can swap its parameters."""

    def __init__(self, policy: ActorCritic) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor):
        return self.policy.dist(obs)


def _call(policy: ActorCritic, tensors: dict[str, torch.Tensor], obs: torch.Tensor):
    return functional_call(_Dist(policy), {f"policy.{k}": v for k, v in tensors.items()}, (obs,))


@pytest.mark.parametrize("kind", ["categorical", "gaussian"])
def test_cg_direction_equals_explicit_inverse_fisher(kind: str) -> None:
    policy, obs, act, adv = _tiny(kind)
    g_ref, F = _explicit(policy, obs, act, adv)
    P, damping = g_ref.numel(), 0.1
    old = policy.dist(obs).detach()
    L = (torch.exp(policy.dist(obs).log_prob(act) - old.log_prob(act)) * adv).mean()
    ng = natural_gradient(L, lambda: old.kl(policy.dist(obs)).mean(), policy.actor_parameters(),
                          damping=damping, cg_iters=4 * P, residual_tol=1e-30)
    A = F + damping * torch.eye(P, dtype=D)
    s_ref = torch.linalg.solve(A, g_ref)
    torch.testing.assert_close(ng.g, g_ref)
    torch.testing.assert_close(ng.step_dir, s_ref, rtol=1e-6, atol=1e-9)
    assert math.isclose(ng.sFs, float(s_ref @ A @ s_ref), rel_tol=1e-6)
    assert math.isclose(ng.gFg, float(g_ref @ s_ref), rel_tol=1e-6)
    # converged CG: sᵀ(F+λI)s = gᵀs, so either step-size formula gives quadratic KL = δ
    alpha = natural_step_size(ng.g, ng.step_dir, 0.01)
    assert math.isclose(0.5 * alpha**2 * float(s_ref @ A @ s_ref), 0.01, rel_tol=1e-6)


def test_truncated_cg_is_an_approximation() -> None:
    policy, obs, act, adv = _tiny("categorical")
    g_ref, F = _explicit(policy, obs, act, adv)
    A = F + 0.1 * torch.eye(g_ref.numel(), dtype=D)
    s_ref = torch.linalg.solve(A, g_ref)
    old = policy.dist(obs).detach()
    L = (torch.exp(policy.dist(obs).log_prob(act) - old.log_prob(act)) * adv).mean()
    ng = natural_gradient(L, lambda: old.kl(policy.dist(obs)).mean(), policy.actor_parameters(),
                          damping=0.1, cg_iters=3)
    # three iterations: nearer the solution than the start x₀ = 0, but not exact
    rel = float((ng.step_dir - s_ref).norm() / s_ref.norm())
    assert 0.0 < rel < 1.0
