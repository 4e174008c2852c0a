"""policylab.tabular.exact: ρ^π, Q^π, A^π, η(π) and the exact softmax policy gradient."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policylab.errors import MDPError
from policylab.tabular import (
    GridWorld,
    TabularMDP,
    advantage,
    discounted_state_distribution,
    exact_policy_gradient,
    objective,
    policy_evaluation,
    q_pi,
    softmax_policy,
    value_iteration,
)
from policylab.tabular.exact import policy_probabilities


def random_mdp(seed: int, S: int = 5, A: int = 3, gamma: float = 0.9) -> TabularMDP:
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(S, 0.5), size=(A, S))                         # (A, S, S)
    R = rng.normal(size=(S, A))
    return TabularMDP(P, R, gamma, initial=rng.dirichlet(np.ones(S)))


def power_series_rho(mdp: TabularMDP, pi: np.ndarray, T: int = 3000) -> np.ndarray:
    """Σ_{t<T} γ^t ρ0ᵀ P_π^t by repeated multiplication (independent of the linear solve)."""
    P_pi = np.einsum("sa,ast->st", pi, mdp.P)
    d, rho = mdp.initial.copy(), np.zeros(mdp.num_states)
    for t in range(T):
        rho += mdp.gamma ** t * d
        d = d @ P_pi
    return rho


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), gamma=st.floats(0.0, 0.99))
def test_discounted_state_distribution(seed: int, gamma: float) -> None:
    mdp = random_mdp(seed, gamma=gamma)
    pi = softmax_policy(np.random.default_rng(seed).normal(size=(5, 3)))
    rho = discounted_state_distribution(mdp, pi)
    assert rho.sum() == pytest.approx(1.0 / (1.0 - gamma), rel=1e-10)
    assert np.all(rho >= -1e-12)
    if gamma <= 0.9:
        np.testing.assert_allclose(rho, power_series_rho(mdp, pi), rtol=1e-8, atol=1e-10)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_value_identities(seed: int) -> None:
    mdp = random_mdp(seed)
    pi = softmax_policy(np.random.default_rng(seed).normal(size=(5, 3)))
    V = policy_evaluation(mdp, pi)
    Q = q_pi(mdp, pi)
    A = advantage(mdp, pi)
    np.testing.assert_allclose((pi * Q).sum(axis=1), V, atol=1e-10)         # V = Σ π Q
    np.testing.assert_allclose((pi * A).sum(axis=1), 0.0, atol=1e-10)       # Σ π A = 0
    np.testing.assert_allclose(Q - A, np.broadcast_to(V[:, None], Q.shape), atol=1e-10)
    rho = discounted_state_distribution(mdp, pi)
    eta = objective(mdp, pi)
    assert eta == pytest.approx(mdp.initial @ V, abs=1e-12)
    assert eta == pytest.approx(float((rho[:, None] * pi * mdp.R).sum()), abs=1e-9)


def central_differences(mdp: TabularMDP, theta: np.ndarray, h: float = 1e-5) -> np.ndarray:
    grad = np.zeros_like(theta)
    for idx in np.ndindex(theta.shape):
        up, down = theta.copy(), theta.copy()
        up[idx] += h
        down[idx] -= h
        grad[idx] = (objective(mdp, softmax_policy(up))
                     - objective(mdp, softmax_policy(down))) / (2 * h)
    return grad


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), gamma=st.sampled_from([0.0, 0.5, 0.9, 0.99]))
def test_exact_policy_gradient_matches_central_differences(seed: int, gamma: float) -> None:
    mdp = random_mdp(seed, gamma=gamma)
    theta = np.random.default_rng(seed + 1).normal(scale=2.0, size=(5, 3))
    g = exact_policy_gradient(mdp, theta)
    fd = central_differences(mdp, theta)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 / (1.0 - gamma))
    # softmax gradients sum to zero per state: shifting a state's logits changes nothing
    np.testing.assert_allclose(g.sum(axis=1), 0.0, atol=1e-10 / (1.0 - gamma))


def test_policy_gradient_ascent_approaches_the_optimum() -> None:
    mdp = random_mdp(4, gamma=0.8)
    best = float(mdp.initial @ value_iteration(mdp).V)
    theta = np.zeros((5, 3))
    etas = []
    for _ in range(300):
        theta += 2.0 * exact_policy_gradient(mdp, theta)
        etas.append(objective(mdp, softmax_policy(theta)))
    assert np.all(np.diff(etas) > -1e-9)                 # small steps never go downhill
    assert best - etas[-1] < 0.02 * abs(best) + 1e-3


def test_gamma_one_counts_visits_before_absorption() -> None:
    # Corridor S . G: under "always east" the start is visited once, the middle once.
    world = GridWorld.from_ascii("S.G")
    east = np.ones(3, dtype=int)
    rho = discounted_state_distribution(world.mdp, east)
    np.testing.assert_allclose(rho, [1.0, 1.0, 0.0])
    assert objective(world.mdp, east) == -2.0
    theta = np.zeros((3, 4))
    fd = central_differences(world.mdp, theta)
    np.testing.assert_allclose(exact_policy_gradient(world.mdp, theta), fd, atol=1e-5)
    west = np.full(3, 3)
    with pytest.raises(MDPError, match="never reaches an absorbing state"):
        discounted_state_distribution(world.mdp, west)


def test_softmax_policy_is_stable_and_validated() -> None:
    pi = softmax_policy(np.array([[1000.0, 0.0], [-1000.0, -1000.0]]))
    np.testing.assert_allclose(pi, [[1.0, 0.0], [0.5, 0.5]])
    with pytest.raises(MDPError, match="theta must be a finite"):
        softmax_policy(np.array([np.nan, 1.0]))
    with pytest.raises(MDPError, match=r"theta has shape \(2, 2\) but must be \(S, A\) = \(5, 3\)"):
        exact_policy_gradient(random_mdp(0), np.zeros((2, 2)))
    np.testing.assert_array_equal(policy_probabilities(random_mdp(0), np.array([0, 1, 2, 0, 1])),
                                  np.eye(3)[[0, 1, 2, 0, 1]])
