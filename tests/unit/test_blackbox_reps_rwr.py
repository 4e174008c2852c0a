"""REPS's dual (KL bound, softmax weights, gradient) and RWR's weights (non-negative,
shift-invariant) on synthetic batches."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
import torch

from policylab.algos.reps import reps_dual, solve_dual, standardized_features
from policylab.algos.rwr import rwr_weights
from policylab.nn.fit import weighted_nll


def _batch(seed: int = 0, B: int = 500, k: int = 6):
    rng = np.random.default_rng(seed)
    phi = rng.standard_normal((B, k)) * rng.uniform(0.1, 100.0, k)  # badly scaled features
    R = 50.0 + phi @ rng.standard_normal(k) * 0.05 + 10.0 * rng.standard_normal(B)
    return R, phi


@pytest.mark.parametrize("epsilon", [0.1, 0.5, 1.0])
def test_reps_dual_solution_satisfies_the_kl_bound_with_softmax_weights(epsilon: float) -> None:
    R, phi = _batch()
    Psi = standardized_features(phi)
    sol = solve_dual(R, Psi, epsilon)
    assert sol.eta > 0
    # q is the softmax of the dual's δ / η ...
    delta = R - Psi @ sol.v
    np.testing.assert_allclose(sol.weights, torch.softmax(torch.as_tensor(delta / sol.eta), 0))
    assert sol.weights.sum() == pytest.approx(1.0) and np.all(sol.weights >= 0)
    # ... its KL from the sample distribution meets the bound, and it is active at the optimum
    kl = np.sum(sol.weights * np.log(len(R) * sol.weights))
    assert kl == pytest.approx(sol.kl)
    assert kl <= epsilon + 1e-4 and kl == pytest.approx(epsilon, abs=1e-3)
    # the feature constraint: re-weighted feature means equal the sample means
    np.testing.assert_allclose(sol.weights @ Psi, 0.0, atol=1e-3)


def test_reps_dual_gradient_matches_finite_differences() -> None:
    R, phi = _batch(1, B=200, k=3)
    Psi = standardized_features(phi)
    x = np.array([3.0, 0.2, -0.1, 0.4])
    for l2 in (0.0, 0.5):
        err = scipy.optimize.check_grad(lambda y, l2=l2: reps_dual(y, R, Psi, 0.5, l2)[0],
                                        lambda y, l2=l2: reps_dual(y, R, Psi, 0.5, l2)[1], x)
        assert err < 1e-4


def test_reps_dual_is_stable_and_shift_invariant() -> None:
    R, phi = _batch(2)
    Psi = standardized_features(phi)
    a = solve_dual(R, Psi, 0.5)
    b = solve_dual(R + 1e6, Psi, 0.5)  # exp(1e6 / η) overflows without the max shift
    assert np.all(np.isfinite(b.weights))
    np.testing.assert_allclose(a.weights, b.weights, atol=1e-6)
    assert a.eta == pytest.approx(b.eta, rel=1e-4)


def test_reps_without_features_and_inactive_bound() -> None:
    R = np.random.default_rng(3).standard_normal(100)
    sol = solve_dual(R, np.zeros((100, 0)), 0.5)
    np.testing.assert_allclose(sol.weights, np.exp((R - R.max()) / sol.eta)
                               / np.exp((R - R.max()) / sol.eta).sum())
    assert sol.kl == pytest.approx(0.5, abs=1e-3)
    # all returns equal: nothing to prefer, uniform weights, KL 0 ≤ ε
    flat = solve_dual(np.ones(50), np.zeros((50, 0)), 0.5)
    np.testing.assert_allclose(flat.weights, 1 / 50)
    assert flat.kl <= 1e-9


def test_standardized_features_drop_constants() -> None:
    phi = np.c_[np.arange(10.0), np.ones(10), 3 * np.arange(10.0) ** 2]
    Psi = standardized_features(phi)
    assert Psi.shape == (10, 2)
    np.testing.assert_allclose(Psi.mean(axis=0), 0, atol=1e-12)
    np.testing.assert_allclose(Psi.std(axis=0), 1)


@pytest.mark.parametrize("weighting", ["shift", "exp"])
def test_rwr_weights_are_non_negative_and_shift_invariant(weighting: str) -> None:
    adv = torch.randn(300, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 5
    w = rwr_weights(adv, weighting, beta=2.0)
    assert torch.all(w >= 0) and w.mean().item() == pytest.approx(1.0)
    for c in (-1e3, 7.5, 1e4):
        torch.testing.assert_close(rwr_weights(adv + c, weighting, 2.0), w)
    torch.testing.assert_close(rwr_weights(3.0 * adv, weighting, 2.0), w)
    # better samples weigh more
    order = torch.argsort(adv)
    assert torch.all(torch.diff(w[order]) >= -1e-12)
    if weighting == "shift":  # rllab: shifted by the iteration's minimum
        torch.testing.assert_close(w, (adv - adv.min()) / (adv - adv.min()).mean())
        assert w[order[0]] == 0
    assert torch.all(rwr_weights(torch.full((5,), 3.0), weighting) == 1.0)


def test_weighted_nll() -> None:
    logp = torch.tensor([-1.0, -2.0, -0.5])
    w = torch.tensor([0.0, 1.0, 3.0])
    assert weighted_nll(logp, w).item() == pytest.approx((2.0 + 1.5) / 4.0)
