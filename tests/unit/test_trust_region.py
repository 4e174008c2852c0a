"""policylab.optim.trust_region: CG vs linalg.solve, FVP vs the explicit KL Hessian, line search."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn
from torch.autograd.functional import hessian

from policylab.nn import Categorical, DiagGaussian, DiagGaussianHead
from policylab.optim import (
    backtracking_line_search,
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    flat_params,
    natural_step_size,
    set_flat_params,
)

D = torch.float64


def test_flat_params_roundtrip() -> None:
    net = nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))
    theta = flat_params(net)
    assert theta.shape == (3 * 4 + 4 + 4 * 2 + 2,) and not theta.requires_grad
    set_flat_params(net, torch.arange(theta.numel(), dtype=torch.float32))
    torch.testing.assert_close(net[0].weight[0], torch.tensor([0.0, 1.0, 2.0]))
    torch.testing.assert_close(net[2].bias, torch.tensor([24.0, 25.0]))
    torch.testing.assert_close(flat_params(net), torch.arange(theta.numel(), dtype=torch.float32))
    set_flat_params(list(net.parameters()), theta)  # an iterable of parameters works too
    torch.testing.assert_close(flat_params(net), theta)
    with pytest.raises(ValueError, match="entries"):
        set_flat_params(net, theta[:-1])


def test_flat_grad_fills_unused_with_zeros() -> None:
    a = torch.tensor([1.0, 2.0], requires_grad=True)
    unused = torch.ones(3, requires_grad=True)
    g = flat_grad((a**2).sum(), [a, unused])
    torch.testing.assert_close(g, torch.tensor([2.0, 4.0, 0.0, 0.0, 0.0]))


@pytest.mark.parametrize("seed", range(3))
def test_conjugate_gradient_matches_solve(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    n = 8
    M = torch.randn(n, n, generator=g, dtype=D)
    A = M @ M.T + 0.5 * torch.eye(n, dtype=D)  # SPD
    b = torch.randn(n, generator=g, dtype=D)
    x = conjugate_gradient(lambda v: A @ v, b, iters=n, residual_tol=1e-30)
    torch.testing.assert_close(x, torch.linalg.solve(A, b), rtol=1e-7, atol=1e-9)
    # fewer iterations: an approximation only
    x3 = conjugate_gradient(lambda v: A @ v, b, iters=3)
    assert (A @ x3 - b).norm() < b.norm()


def test_conjugate_gradient_stops_on_small_residual() -> None:
    calls = []

    def Avp(v: torch.Tensor) -> torch.Tensor:
        calls.append(1)
        return 2.0 * v

    x = conjugate_gradient(Avp, torch.tensor([1.0, -1.0], dtype=D), iters=10)
    torch.testing.assert_close(x, torch.tensor([0.5, -0.5], dtype=D))
    assert len(calls) == 1  # A = 2I: exact after one step, then rᵀr = 0 stops it
    assert torch.equal(conjugate_gradient(Avp, torch.zeros(3)), torch.zeros(3))


def _obs() -> torch.Tensor:
    return torch.randn(6, 3, generator=torch.Generator().manual_seed(0), dtype=D)


def test_fvp_equals_kl_hessian_categorical() -> None:
    torch.manual_seed(0)
    obs, n, d = _obs(), 4, 3
    policy = nn.Linear(d, n).to(D)
    nn.init.normal_(policy.weight)
    old = Categorical(policy(obs)).detach()
    theta0 = flat_params(policy)

    def kl_of(theta: torch.Tensor) -> torch.Tensor:
        W, b = theta[: n * d].view(n, d), theta[n * d :]
        return old.kl(Categorical(obs @ W.T + b)).mean()

    H = hessian(kl_of, theta0)  # (P, P)
    fvp = fisher_vector_product(lambda: old.kl(Categorical(policy(obs))).mean(), policy, 0.1)
    for seed in range(3):
        v = torch.randn(theta0.numel(), generator=torch.Generator().manual_seed(seed), dtype=D)
        torch.testing.assert_close(fvp(v), H @ v + 0.1 * v)
    assert torch.linalg.eigvalsh(H).min() > -1e-12  # PSD at θ_old


def test_fvp_equals_kl_hessian_gaussian() -> None:
    torch.manual_seed(0)
    obs, d, k = _obs(), 3, 2
    head = DiagGaussianHead(d, k, log_std_init=-0.3).to(D)
    nn.init.normal_(head.mean.weight)
    old = head(obs).detach()
    names = [name for name, _ in head.named_parameters()]
    assert names == ["log_std", "mean.weight", "mean.bias"]  # the flat layout below
    theta0 = flat_params(head)

    def kl_of(theta: torch.Tensor) -> torch.Tensor:
        log_std, W, b = theta[:k], theta[k : k + k * d].view(k, d), theta[k + k * d :]
        return old.kl(DiagGaussian(obs @ W.T + b, log_std)).mean()

    H = hessian(kl_of, theta0)
    fvp = fisher_vector_product(lambda: old.kl(head(obs)).mean(), head, damping=0.0)
    for seed in range(3):
        v = torch.randn(theta0.numel(), generator=torch.Generator().manual_seed(seed), dtype=D)
        torch.testing.assert_close(fvp(v), H @ v)
    # the Gaussian Fisher in log σ is 2 per dimension: a block of H we can check by hand
    torch.testing.assert_close(H[:k, :k], 2.0 * torch.eye(k, dtype=D))


def test_natural_step_size_hits_the_kl_bound() -> None:
    A = torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=D)
    g = torch.tensor([1.0, -3.0], dtype=D)
    s = torch.linalg.solve(A, g)
    beta = natural_step_size(g, s, max_kl=0.01)
    step = beta * s
    assert math.isclose(0.5 * float(step @ A @ step), 0.01, rel_tol=1e-12)
    assert natural_step_size(torch.zeros(2), torch.zeros(2), 0.01) == 0.0


def _sq(x: torch.Tensor) -> float:
    return float((x**2).sum())


def test_line_search_backtracks_until_improvement() -> None:
    x, full = torch.tensor([1.0], dtype=D), torch.tensor([-2.0], dtype=D)
    # full step lands on -1: no improvement of x², so one backtrack to 1 − 0.8·2 = −0.6
    x_new, ok, k = backtracking_line_search(_sq, x, full)
    assert ok and k == 1
    torch.testing.assert_close(x_new, torch.tensor([-0.6], dtype=D))
    # improvement ratio: (1 − 0.36) / (0.8 · 4) = 0.2 > 0.1 → still k = 1
    _, ok, k = backtracking_line_search(_sq, x, full, expected_improve=4.0)
    assert ok and k == 1
    # a stricter accept_ratio rejects k = 1 (0.2) and takes k = 2 (0.9216 / 2.56 = 0.36)
    _, ok, k = backtracking_line_search(_sq, x, full, expected_improve=4.0, accept_ratio=0.3)
    assert ok and k == 2


def test_line_search_accept_constraint() -> None:
    x, full = torch.tensor([1.0], dtype=D), torch.tensor([-2.0], dtype=D)
    seen: list[float] = []

    def within(xc: torch.Tensor) -> bool:  # e.g. TRPO's KL ≤ δ
        seen.append(float(xc))
        return abs(float(xc)) <= 0.5

    x_new, ok, k = backtracking_line_search(_sq, x, full, accept=within)
    assert ok and k == 2
    torch.testing.assert_close(x_new, torch.tensor([1 - 0.64 * 2], dtype=D))
    assert seen == pytest.approx([-0.6, -0.28])  # only asked about improving candidates


def test_line_search_gives_up() -> None:
    x = torch.tensor([1.0], dtype=D)
    x_new, ok, k = backtracking_line_search(_sq, x, torch.tensor([0.5], dtype=D), max_backtracks=5)
    assert not ok and k == 5 and torch.equal(x_new, x)
