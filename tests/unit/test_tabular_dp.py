"""policylab.tabular.dp: Bellman operators, evaluation and the four planners, checked exactly."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import policylab.tabular.dp as dp
from policylab.errors import ConfigError, MDPError
from policylab.tabular import (
    GridWorld,
    TabularMDP,
    bellman_backup,
    bellman_expectation,
    bellman_optimality,
    forest,
    greedy_policy,
    modified_policy_iteration,
    policy_evaluation,
    policy_iteration,
    q_value_iteration,
    small,
    value_iteration,
)


def random_mdp(seed: int, S: int, A: int, gamma: float, sparse: bool) -> TabularMDP:
    """Random P with about half the entries zero (at least one per row), rewards in [-1, 1]."""
    rng = np.random.default_rng(seed)
    mask = rng.random((A, S, S)) < 0.5
    mask[np.arange(A)[:, None], np.arange(S)[None, :], rng.integers(S, size=(A, S))] = True
    P = rng.random((A, S, S)) * mask
    P /= P.sum(axis=2, keepdims=True)
    R = rng.uniform(-1, 1, size=(S, A))
    return TabularMDP([sp.csr_matrix(p) for p in P] if sparse else P, R, gamma)


def dense_value(mdp: TabularMDP, policy: np.ndarray) -> np.ndarray:
    """V^π by a dense numpy solve, independent of the sparse code under test."""
    S = mdp.num_states
    P_pi = mdp.P[policy, np.arange(S)]                                       # (S, S)
    r_pi = mdp.R[np.arange(S), policy]
    return np.linalg.solve(np.eye(S) - mdp.gamma * P_pi, r_pi)


mdps = st.builds(random_mdp, seed=st.integers(0, 2**32 - 1), S=st.integers(1, 8),
                 A=st.integers(1, 4), gamma=st.floats(0.0, 0.95), sparse=st.booleans())


# ----------------------------------------------------------------------------- operators
def test_bellman_backup_against_a_hand_solved_mdp() -> None:
    # small(): P[0] = [[.5,.5],[.8,.2]], P[1] = [[0,1],[.1,.9]], R = [[5,10],[-1,2]], γ = 0.9
    mdp = small()
    V = np.array([1.0, 2.0])
    Q = bellman_backup(mdp, V)
    hand = np.array([[5 + 0.9 * (0.5 * 1 + 0.5 * 2), 10 + 0.9 * 2],
                     [-1 + 0.9 * (0.8 * 1 + 0.2 * 2), 2 + 0.9 * (0.1 * 1 + 0.9 * 2)]])
    np.testing.assert_allclose(Q, hand)
    np.testing.assert_allclose(bellman_optimality(mdp, V), hand.max(axis=1))
    np.testing.assert_allclose(bellman_expectation(mdp, V, [1, 0]), [hand[0, 1], hand[1, 0]])
    uniform = np.full((2, 2), 0.5)
    np.testing.assert_allclose(bellman_expectation(mdp, V, uniform), hand.mean(axis=1))
    # V* is the fixed point of T*
    V_star = np.array([42.4418604651163, 36.0465116279070])
    np.testing.assert_allclose(bellman_optimality(mdp, V_star), V_star, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(mdp=mdps, seed=st.integers(0, 2**32 - 1))
def test_bellman_optimality_is_a_gamma_contraction(mdp: TabularMDP, seed: int) -> None:
    rng = np.random.default_rng(seed)
    scale = rng.choice([1e-3, 1.0, 1e3])
    U, V = rng.normal(0, scale, size=(2, mdp.num_states))
    lhs = np.abs(bellman_optimality(mdp, U) - bellman_optimality(mdp, V)).max()
    rhs = mdp.gamma * np.abs(U - V).max()
    assert lhs <= rhs * (1 + 1e-12) + 1e-12 * scale


def test_greedy_policy_breaks_ties_stably() -> None:
    Q = np.array([[1.0, 1.0, 0.0], [0.0, 2.0, 2.0 + 1e-14], [3.0, 1.0, 2.0]])
    np.testing.assert_array_equal(greedy_policy(Q), [0, 1, 0])
    np.testing.assert_array_equal(greedy_policy(Q, current=np.array([1, 2, 2])), [1, 2, 0])


def test_fallback_kernel_gives_the_same_values(monkeypatch: pytest.MonkeyPatch) -> None:
    mdp = random_mdp(3, 30, 3, 0.9, sparse=True)
    fast = value_iteration(mdp)
    monkeypatch.setattr(dp, "_CSR_MATVEC", None)
    slow = value_iteration(mdp)
    np.testing.assert_allclose(fast.V, slow.V, atol=1e-12)
    assert fast.iterations == slow.iterations


# ----------------------------------------------------------------------------- evaluation
@settings(max_examples=40, deadline=None)
@given(mdp=mdps, seed=st.integers(0, 2**32 - 1))
def test_exact_and_iterative_evaluation_agree_with_a_dense_solve(mdp: TabularMDP,
                                                                  seed: int) -> None:
    rng = np.random.default_rng(seed)
    pi = rng.integers(mdp.num_actions, size=mdp.num_states)
    truth = dense_value(mdp, pi)
    np.testing.assert_allclose(policy_evaluation(mdp, pi), truth, atol=1e-9)
    np.testing.assert_allclose(policy_evaluation(mdp, pi, method="iterative", tol=1e-9), truth,
                               atol=1e-8)
    # a one-hot stochastic policy is the same policy
    onehot = np.eye(mdp.num_actions)[pi]
    np.testing.assert_allclose(policy_evaluation(mdp, onehot), truth, atol=1e-9)


def test_stochastic_evaluation_reproduces_sutton_barto_figure_4_1() -> None:
    # The equiprobable random policy on the 4x4 gridworld, γ = 1 (Sutton & Barto 2018, Fig. 4.1).
    world = GridWorld.builtin("gridworld4x4")
    V = policy_evaluation(world.mdp, np.full((16, 4), 0.25))
    published = np.array([[0, -14, -20, -22], [-14, -18, -20, -20],
                          [-20, -20, -18, -14], [-22, -20, -14, 0]], dtype=float)
    np.testing.assert_allclose(V.reshape(4, 4), published, atol=1e-9)
    V_it = policy_evaluation(world.mdp, np.full((16, 4), 0.25), method="iterative", tol=1e-9)
    np.testing.assert_allclose(V_it, V, atol=1e-6)


def test_gamma_one_evaluation_of_a_policy_that_never_terminates() -> None:
    world = GridWorld.builtin("maze")
    north = np.zeros(world.mdp.num_states, dtype=int)          # bumps into the top wall forever
    with pytest.raises(MDPError, match=r"with gamma=1 state 0 never reaches an absorbing state"):
        policy_evaluation(world.mdp, north)
    with pytest.raises(MDPError, match="never reaches an absorbing state"):
        policy_evaluation(world.mdp, north, method="iterative")
    no_end = small().replace(gamma=1.0)
    with pytest.raises(MDPError, match="the MDP has none; use gamma < 1"):
        policy_evaluation(no_end, [0, 0])


@pytest.mark.parametrize("policy, match", [
    (np.array([0, 2]), r"policy\[s=1\] = 2 is not an action; actions are 0..1"),
    (np.array([-1, 0]), r"policy\[s=0\] = -1 is not an action"),
    (np.array([0.5, 1.0]), "must hold integer actions"),
    (np.array([[0.5, 0.5], [0.2, 0.2]]), r"policy\[s=1\] sums to 0.4 instead of 1"),
    (np.array([[1.5, -0.5], [0.5, 0.5]]), r"policy\[s=0, a=1\] = -0.5 is not a probability"),
    (np.zeros((3,), dtype=int), r"policy has shape \(3,\) but must be \(S,\) actions"),
])
def test_policy_validation(policy: np.ndarray, match: str) -> None:
    with pytest.raises(MDPError, match=match):
        policy_evaluation(small(), policy)


def test_value_shape_and_option_errors() -> None:
    mdp = small()
    with pytest.raises(MDPError, match=r"V has shape \(3,\) but must be \(S,\) = \(2,\)"):
        bellman_backup(mdp, np.zeros(3))
    with pytest.raises(MDPError, match=r"V\[1\] = nan is not finite"):
        bellman_backup(mdp, np.array([0.0, np.nan]))
    with pytest.raises(MDPError, match=r"V0 has shape \(1,\)"):
        value_iteration(mdp, V0=np.zeros(1))
    with pytest.raises(MDPError, match=r"Q0 must be a finite \(S, A\) = \(2, 2\) array"):
        q_value_iteration(mdp, Q0=np.zeros(2))
    with pytest.raises(ConfigError, match="tol=-1.0 must be a finite number >= 0"):
        value_iteration(mdp, tol=-1.0)
    with pytest.raises(ConfigError, match="max_iter=0 must be >= 1"):
        value_iteration(mdp, max_iter=0)
    with pytest.raises(ConfigError, match="m=-1 must be >= 0"):
        modified_policy_iteration(mdp, m=-1)
    with pytest.raises(ConfigError, match="method='lu' is unknown"):
        policy_evaluation(mdp, [0, 0], method="lu")  # type: ignore[arg-type]
    with pytest.raises(MDPError, match="policy0 must be a deterministic"):
        policy_iteration(mdp, policy0=np.full((2, 2), 0.5))


# ----------------------------------------------------------------------------- planners
PLANNERS = {
    "value_iteration": value_iteration,
    "q_value_iteration": q_value_iteration,
    "policy_iteration": policy_iteration,
    "modified_policy_iteration": modified_policy_iteration,
    "modified_policy_iteration_m0": lambda m: modified_policy_iteration(m, m=0),
}


@pytest.mark.parametrize("name", PLANNERS)
@pytest.mark.parametrize("sparse", [False, True])
def test_published_forest_and_small_values(name: str, sparse: bool) -> None:
    res = PLANNERS[name](forest(S=3, r1=4, r2=2, p=0.1, gamma=0.9, sparse=sparse))
    np.testing.assert_allclose(res.V, [26.244, 29.484, 33.484], atol=1e-7)
    np.testing.assert_array_equal(res.policy, [0, 0, 0])
    assert res.converged and res.iterations == len(res.residuals)
    res = PLANNERS[name](small(gamma=0.9))
    np.testing.assert_allclose(res.V, [42.4418604651163, 36.0465116279070], atol=1e-7)
    np.testing.assert_array_equal(res.policy, [1, 0])


@settings(max_examples=60, deadline=None)
@given(mdp=mdps)
def test_planners_agree_on_random_mdps(mdp: TabularMDP) -> None:
    tol = 1e-6
    pi_res = policy_iteration(mdp)
    V_star = dense_value(mdp, pi_res.policy)                   # independent dense solve
    np.testing.assert_allclose(pi_res.V, V_star, atol=1e-9)
    for name in ("value_iteration", "q_value_iteration", "modified_policy_iteration"):
        res = PLANNERS[name](mdp) if name == "modified_policy_iteration" else \
            PLANNERS[name](mdp, tol=tol)
        assert res.converged
        # the stopping rule's guarantee: ‖V − V*‖ < tol/2 and the greedy policy is tol-optimal
        assert np.abs(res.V - V_star).max() < tol / 2 + 1e-12, name
        assert np.abs(dense_value(mdp, res.policy) - V_star).max() < tol + 1e-12, name
        np.testing.assert_allclose(res.Q, bellman_backup(mdp, res.V), atol=1e-12)
    # PI's policy is greedy in its own values: no action improves on it
    Q = bellman_backup(mdp, pi_res.V)
    assert (Q.max(axis=1) - Q[np.arange(mdp.num_states), pi_res.policy]).max() < 1e-8


@settings(max_examples=30, deadline=None)
@given(mdp=mdps)
def test_value_iteration_residuals_never_increase(mdp: TabularMDP) -> None:
    res = value_iteration(mdp, tol=1e-10)
    r = res.residuals
    assert np.all(r[1:] <= r[:-1] * (1 + 1e-9) + 1e-13)
    # and shrink at least by γ per sweep (contraction), up to rounding
    assert np.all(r[1:] <= mdp.gamma * r[:-1] + 1e-12)


def test_gamma_zero_is_one_greedy_step() -> None:
    mdp = small(gamma=0.0)
    for plan in PLANNERS.values():
        res = plan(mdp)
        np.testing.assert_allclose(res.V, mdp.R.max(axis=1))
        np.testing.assert_array_equal(res.policy, [1, 1])


def test_max_iter_is_reported_or_raised() -> None:
    with pytest.raises(MDPError, match=r"value iteration did not converge \(max_iter reached "
                                       r"after 3 sweeps"):
        value_iteration(forest(), max_iter=3)
    res = value_iteration(forest(), max_iter=3, strict=False)
    assert not res.converged and res.iterations == 3 and len(res.residuals) == 3
    with pytest.raises(MDPError, match="modified policy iteration did not converge"):
        modified_policy_iteration(forest(), max_iter=2)
    with pytest.raises(MDPError, match="Q-value iteration did not converge"):
        q_value_iteration(forest(), max_iter=2)
    with pytest.raises(MDPError, match="policy iteration did not stabilise"):
        policy_iteration(random_mdp(0, 30, 4, 0.95, False), max_iter=1)


# ----------------------------------------------------------------------------- γ = 1 mazes
def bfs_steps(lines: list[str]) -> dict[tuple[int, int], int]:
    """Fewest moves from every open cell to a 'G' (plain BFS over the ASCII grid)."""
    H, W = len(lines), len(lines[0])
    dist = {(r, c): 0 for r in range(H) for c in range(W) if lines[r][c] == "G"}
    todo = deque(dist)
    while todo:
        r, c = todo.popleft()
        for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
            nr, nc = r + dr, c + dc
            if 0 <= nr < H and 0 <= nc < W and lines[nr][nc] != "#" and (nr, nc) not in dist:
                dist[nr, nc] = dist[r, c] + 1
                todo.append((nr, nc))
    return dist


def random_maze(seed: int, H: int, W: int) -> list[str]:
    """Random walls, one goal; cells that cannot reach the goal are walled in."""
    rng = np.random.default_rng(seed)
    grid = np.where(rng.random((H, W)) < 0.3, "#", ".")
    grid[rng.integers(H), rng.integers(W)] = "G"
    lines = ["".join(row) for row in grid]
    reach = bfs_steps(lines)
    return ["".join(ch if (r, c) in reach else "#" for c, ch in enumerate(row))
            for r, row in enumerate(lines)]


def assert_minus_shortest_path(world: GridWorld, lines: list[str]) -> None:
    steps = bfs_steps(lines)
    expected = np.array([-steps[world.cell_of(s)] for s in range(world.mdp.num_states)], float)
    for plan in (value_iteration, policy_iteration, modified_policy_iteration):
        res = plan(world.mdp)
        np.testing.assert_allclose(res.V, expected, atol=1e-9)
        # following the greedy policy takes exactly the shortest path
        for s in range(world.mdp.num_states):
            n, cur = 0, s
            while not world.mdp.absorbing[cur]:
                cur = int(world.mdp.transition(res.policy[cur])[cur].indices[0])
                n += 1
            assert n == -expected[s]


def test_maze_values_are_minus_shortest_path_lengths() -> None:
    world = GridWorld.builtin("maze")
    assert world.mdp.gamma == 1.0
    assert_minus_shortest_path(world, world.lines)
    assert value_iteration(world.mdp).V[world.start] == -11.0


@pytest.mark.parametrize("seed", range(6))
def test_random_maze_values_are_minus_shortest_path_lengths(seed: int) -> None:
    lines = random_maze(seed, 7 + seed, 9)
    assert_minus_shortest_path(GridWorld.from_ascii("\n".join(lines)), lines)


def test_gamma_one_divergence_is_detected_not_looped() -> None:
    # The right half is sealed off from the goal: −1 per step forever, no fixed point.
    world = GridWorld.from_ascii("""
        G.#..
        ..#..
    """)
    with pytest.raises(MDPError, match=r"value iteration did not converge \(the residual "
                                       r"stopped shrinking.*state 2 cannot reach any absorbing"):
        value_iteration(world.mdp)
    with pytest.raises(MDPError, match="state 2 never reaches an absorbing state under every "
                                       "policy"):
        policy_iteration(world.mdp)
    with pytest.raises(MDPError, match="did not converge"):
        modified_policy_iteration(world.mdp)
    with pytest.raises(MDPError, match="did not converge"):
        q_value_iteration(world.mdp)
    # discounting makes it well posed again
    assert value_iteration(world.mdp.replace(gamma=0.9)).converged


def test_gamma_one_positive_cycle_is_detected() -> None:
    # State 0 may loop with reward +1 forever or go to the absorbing state 1: V* = +∞.
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[1, 0, 1] = 1.0
    P[:, 1, 1] = 1.0
    R = np.array([[1.0, 0.0], [0.0, 0.0]])
    with pytest.raises(MDPError, match="some policy may never terminate or reward cycles"):
        value_iteration(TabularMDP(P, R, 1.0))


def test_policy_iteration_terminates_on_ties_from_any_proper_start() -> None:
    world = GridWorld.builtin("gridworld4x4", slip=0.2)
    vi = value_iteration(world.mdp)
    proper = dp._proper_policy(world.mdp)
    for start in (None, proper, np.roll(proper, 3)):
        try:
            res = policy_iteration(world.mdp, policy0=start)
        except MDPError:                          # a rolled start may not be proper: fine
            assert start is not None and start is not proper
            continue
        assert res.converged and res.iterations < 10
        np.testing.assert_allclose(res.V, vi.V, atol=1e-7)


def test_tol_below_rounding_stalls_cleanly() -> None:
    with pytest.raises(MDPError, match="residual stopped shrinking"):
        value_iteration(forest(), tol=1e-300)
