"""policylab.tabular.mdp: validation, storage, absorbing states, the Gymnasium view, examples."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse as sp

from policylab.errors import EnvError, MDPError
from policylab.tabular import TabularMDP, forest, small


def two_state() -> tuple[np.ndarray, np.ndarray]:
    P = np.array([[[0.5, 0.5], [0.0, 1.0]], [[1.0, 0.0], [0.2, 0.8]]])   # (A=2, S=2, S=2)
    R = np.array([[1.0, 0.0], [-1.0, 2.0]])                                 # (S, A)
    return P, R


# ----------------------------------------------------------------------------- storage
def test_dense_and_sparse_inputs_store_the_same_mdp() -> None:
    P, R = two_state()
    dense = TabularMDP(P, R, 0.9)
    sparse = TabularMDP([sp.csr_matrix(P[0]), sp.coo_matrix(P[1])], R, 0.9)
    for m in (dense, sparse):
        assert (m.num_states, m.num_actions) == (2, 2)
        np.testing.assert_array_equal(m.P, P)
        np.testing.assert_array_equal(m.transition(1).toarray(), P[1])
        np.testing.assert_array_equal(m.R, R)
        np.testing.assert_array_equal(m.initial, [0.5, 0.5])
        # stacked row a·S + s is P(·|s, a); R_flat is action-major
        np.testing.assert_array_equal(m.P_stacked.toarray(), P.reshape(4, 2))
        np.testing.assert_array_equal(m.R_flat, R.T.ravel())
    assert not dense.R.flags.writeable and not dense.initial.flags.writeable


def test_transition_rewards_are_reduced_to_expected_rewards() -> None:
    P, _ = two_state()
    R3 = np.arange(8, dtype=float).reshape(2, 2, 2)                         # R(a, s, s')
    m = TabularMDP(P, R3, 0.5)
    expected = np.einsum("ast,ast->sa", P, R3)
    np.testing.assert_allclose(m.R, expected)
    # the same from pymdptoolbox-style per-action sparse reward matrices
    m2 = TabularMDP(P, [sp.csr_matrix(R3[0]), sp.csr_matrix(R3[1])], 0.5)
    np.testing.assert_allclose(m2.R, expected)


def test_absorbing_needs_a_self_loop_with_zero_reward_under_every_action() -> None:
    P = np.zeros((2, 3, 3))
    P[:, 0, 1] = 1.0
    P[:, 1, 1] = 1.0          # state 1 self-loops under both actions
    P[0, 2, 2] = 1.0          # state 2 self-loops only under action 0
    P[1, 2, 0] = 1.0
    R = np.zeros((3, 2))
    R[0] = -1.0
    np.testing.assert_array_equal(TabularMDP(P, R, 1.0).absorbing, [False, True, False])
    R[1, 1] = 1.0             # a rewarding self-loop is not an end
    np.testing.assert_array_equal(TabularMDP(P, R, 1.0).absorbing, [False, False, False])


def test_replace_shares_arrays_and_revalidates() -> None:
    m = small()
    m2 = m.replace(gamma=0.5, initial=[1.0, 0.0])
    assert m2.gamma == 0.5 and m.gamma == 0.9
    assert m2.P_stacked is m.P_stacked
    with pytest.raises(MDPError, match="gamma=2.0 is outside"):
        m.replace(gamma=2.0)


def test_dense_view_is_refused_when_huge(monkeypatch: pytest.MonkeyPatch) -> None:
    import policylab.tabular.mdp as mdp_mod

    monkeypatch.setattr(mdp_mod, "DENSE_LIMIT", 4)
    with pytest.raises(MDPError, match="use mdp.transition"):
        _ = small().P


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize("gamma, match", [
    (1.5, r"gamma=1.5 is outside \[0, 1\]"),
    (-0.1, r"gamma=-0.1 is outside"),
    (float("nan"), r"gamma=nan is outside"),
    ("x", r"gamma='x' is not a number"),
])
def test_bad_gamma(gamma: object, match: str) -> None:
    P, R = two_state()
    with pytest.raises(MDPError, match=match):
        TabularMDP(P, R, gamma)


def test_gamma_one_and_zero_are_allowed() -> None:
    P, R = two_state()
    assert TabularMDP(P, R, 1.0).gamma == 1.0 and TabularMDP(P, R, 0).gamma == 0.0


def test_transition_shape_errors() -> None:
    _, R = two_state()
    with pytest.raises(MDPError, match=r"P has shape \(2, 2\) but must be \(A, S, S\)"):
        TabularMDP(np.eye(2), R, 0.9)
    with pytest.raises(MDPError, match=r"P has shape \(2, 2, 3\)"):
        TabularMDP(np.ones((2, 2, 3)) / 3, R, 0.9)
    with pytest.raises(MDPError, match=r"P\[a=1\] has shape \(3, 3\) but must be \(2, 2\)"):
        TabularMDP([np.eye(2), np.eye(3)], R, 0.9)
    with pytest.raises(MDPError, match="empty list"):
        TabularMDP([], R, 0.9)
    with pytest.raises(MDPError, match="single sparse matrix"):
        TabularMDP(sp.eye(2, format="csr"), R, 0.9)
    with pytest.raises(MDPError, match="P is empty"):
        TabularMDP(np.zeros((0, 2, 2)), R, 0.9)


def test_negative_probability_names_action_and_states() -> None:
    P, R = two_state()
    P[1, 1] = [1.2, -0.2]
    with pytest.raises(MDPError, match=r"P\[a=1, s=1, s'=1\] = -0.2 is negative"):
        TabularMDP(P, R, 0.9)
    with pytest.raises(MDPError, match=r"P\[a=1, s=1, s'=1\] = -0.2 is negative"):
        TabularMDP([sp.csr_matrix(P[0]), sp.csr_matrix(P[1])], R, 0.9)


def test_non_finite_probability() -> None:
    P, R = two_state()
    P[0, 1, 0] = np.nan
    with pytest.raises(MDPError, match=r"P\[a=0, s=1, s'=0\] = nan is not finite"):
        TabularMDP(P, R, 0.9)
    with pytest.raises(MDPError, match=r"P\[a=0, s=1, s'=0\] = nan is not finite"):
        TabularMDP([sp.csr_matrix(P[0]), sp.csr_matrix(P[1])], R, 0.9)


def test_rows_must_sum_to_one() -> None:
    P, R = two_state()
    P[0, 1] = [0.0, 0.9]
    with pytest.raises(MDPError, match=r"P\[a=0, s=1\] sums to 0.9 instead of 1"):
        TabularMDP(P, R, 0.9)
    P[0, 1] = [0.0, 1.0 + 1e-10]      # within the 1e-8 tolerance
    TabularMDP(P, R, 0.9)
    P[0, 1] = [0.0, 0.0]              # an empty row of a sparse input
    with pytest.raises(MDPError, match=r"P\[a=0, s=1\] sums to 0 instead of 1"):
        TabularMDP([sp.csr_matrix(P[0]), sp.csr_matrix(P[1])], R, 0.9)


def test_reward_errors() -> None:
    P, R = two_state()
    with pytest.raises(MDPError, match=r"R has shape \(3,\) but must be \(S, A\) = \(2, 2\)"):
        TabularMDP(P, np.zeros(3), 0.9)
    bad = R.copy()
    bad[1, 0] = np.inf
    with pytest.raises(MDPError, match=r"R\[s=1, a=0\] = inf is not finite"):
        TabularMDP(P, bad, 0.9)
    R3 = np.zeros((2, 2, 2))
    R3[1, 0, 1] = np.nan
    with pytest.raises(MDPError, match=r"R\[a=1, s=0, s'=1\] = nan is not finite"):
        TabularMDP(P, R3, 0.9)
    with pytest.raises(MDPError, match="R lists 1 reward matrices but the MDP has A=2"):
        TabularMDP(P, [sp.csr_matrix((2, 2))], 0.9)
    with pytest.raises(MDPError, match=r"R\[a=0\] has shape \(3, 3\)"):
        TabularMDP(P, [sp.csr_matrix((3, 3)), sp.csr_matrix((2, 2))], 0.9)


def test_rectangular_reward_of_wrong_orientation_names_the_fix() -> None:
    P = np.stack([np.eye(3)] * 2)                                            # A=2, S=3
    with pytest.raises(MDPError, match="transpose or reshape it"):
        TabularMDP(P, np.zeros((2, 3)), 0.9)


def test_initial_distribution_errors() -> None:
    P, R = two_state()
    with pytest.raises(MDPError, match=r"initial has shape \(3,\) but must be \(S,\) = \(2,\)"):
        TabularMDP(P, R, 0.9, initial=[0.2, 0.3, 0.5])
    with pytest.raises(MDPError, match=r"initial\[1\] = -0.5 is not a probability"):
        TabularMDP(P, R, 0.9, initial=[1.5, -0.5])
    with pytest.raises(MDPError, match="initial sums to 0.7 instead of 1"):
        TabularMDP(P, R, 0.9, initial=[0.3, 0.4])
    np.testing.assert_array_equal(TabularMDP(P, R, 0.9, initial=[0, 1]).initial, [0.0, 1.0])


def test_transition_of_unknown_action() -> None:
    with pytest.raises(MDPError, match="action 2 does not exist; actions are 0..1"):
        small().transition(2)


# ----------------------------------------------------------------------------- examples
def test_forest_and_small_match_their_published_definitions() -> None:
    f = forest()
    np.testing.assert_allclose(f.P, [[[0.1, 0.9, 0.0], [0.1, 0.0, 0.9], [0.1, 0.0, 0.9]],
                                     [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    np.testing.assert_array_equal(f.R, [[0.0, 0.0], [0.0, 1.0], [4.0, 2.0]])
    np.testing.assert_array_equal(forest(sparse=True).P, f.P)
    s = small()
    np.testing.assert_array_equal(s.P, [[[0.5, 0.5], [0.8, 0.2]], [[0.0, 1.0], [0.1, 0.9]]])
    np.testing.assert_array_equal(s.R, [[5.0, 10.0], [-1.0, 2.0]])
    with pytest.raises(MDPError, match="forest needs S >= 2"):
        forest(S=1)
    with pytest.raises(MDPError, match="fire probability p=1.5"):
        forest(p=1.5)


@pytest.mark.parametrize("S, r1, r2, p", [(3, 4, 2, 0.1), (7, 3.0, 5.0, 0.25)])
def test_forest_agrees_with_pymdptoolbox(S: int, r1: float, r2: float, p: float) -> None:
    example = pytest.importorskip("mdptoolbox.example")
    P, R = example.forest(S=S, r1=r1, r2=r2, p=p)
    mine = forest(S=S, r1=r1, r2=r2, p=p)
    np.testing.assert_allclose(mine.P, P)
    np.testing.assert_allclose(mine.R, R)
    Ps, Rs = example.small()
    np.testing.assert_allclose(small().P, Ps)
    np.testing.assert_allclose(small().R, Rs)


# ----------------------------------------------------------------------------- the env view
def chain() -> TabularMDP:
    """0 → {1 (0.3), 2 (0.7)} under action 0; action 1 stays; 2 is absorbing."""
    P = np.zeros((2, 3, 3))
    P[0, 0] = [0.0, 0.3, 0.7]
    P[0, 1] = [1.0, 0.0, 0.0]
    P[1, 0, 0] = P[1, 1, 1] = 1.0
    P[:, 2, 2] = 1.0
    R = np.array([[1.0, 0.5], [2.0, -1.0], [0.0, 0.0]])
    return TabularMDP(P, R, 0.9, initial=[0.25, 0.75, 0.0])


def test_env_samples_the_transition_rows_and_rewards() -> None:
    mdp = chain()
    env = mdp.to_env()
    assert env.observation_space == gym.spaces.Discrete(3)
    assert env.action_space == gym.spaces.Discrete(2)
    starts, nexts = [], []
    env.reset(seed=0)
    for i in range(4000):
        s, _ = env.reset(seed=None if i else 123)
        starts.append(s)
        if s == 0:
            s2, r, terminated, truncated, _ = env.step(0)
            assert r == 1.0 and terminated == (s2 == 2) and not truncated
            nexts.append(s2)
        else:
            s2, r, terminated, _, _ = env.step(0)
            assert (s2, r, terminated) == (0, 2.0, False)
    # 4000 draws: binomial standard errors about 0.007-0.013
    assert np.mean(np.array(starts) == 0) == pytest.approx(0.25, abs=0.03)
    assert np.mean(np.array(nexts) == 2) == pytest.approx(0.7, abs=0.05)


def test_env_is_reproducible_truncates_and_one_hot() -> None:
    env = chain().to_env(horizon=3, one_hot=True)
    assert env.observation_space.shape == (3,) and env.observation_space.dtype == np.float32

    def rollout(seed: int) -> list[tuple[int, bool, bool]]:
        obs, _ = env.reset(seed=seed)
        out = []
        for _ in range(3):
            obs, _, term, trunc, _ = env.step(1)       # action 1 stays in 0 or 1 forever
            assert obs.dtype == np.float32 and obs.sum() == 1.0
            out.append((int(obs.argmax()), term, trunc))
        return out

    first = rollout(7)
    assert first == rollout(7)
    assert [t for _, _, t in first] == [False, False, True]


@pytest.mark.parametrize("one_hot", [False, True])
def test_env_passes_the_gymnasium_checker(one_hot: bool) -> None:
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # any checker warning fails the test
        check_env(chain().to_env(horizon=5, one_hot=one_hot), skip_render_check=True)


def test_env_errors() -> None:
    env = chain().to_env()
    with pytest.raises(EnvError, match="before reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(EnvError, match=r"action 5 is not in Discrete\(2\)"):
        env.step(5)
    with pytest.raises(MDPError, match="horizon=0 must be a positive"):
        chain().to_env(horizon=0)


def test_from_gymnasium_frozenlake_matches_the_env_table() -> None:
    env = gym.make("FrozenLake-v1")
    mdp = TabularMDP.from_gymnasium(env, gamma=0.95)
    S = env.observation_space.n
    assert mdp.num_states == S + 1 and mdp.num_actions == 4
    np.testing.assert_array_equal(np.flatnonzero(mdp.absorbing), [S])   # the terminal state
    assert mdp.initial[0] == 1.0
    table = env.unwrapped.P
    for s in (0, 6, 14):
        for a in range(4):
            row = np.zeros(S + 1)
            r = 0.0
            for p, s2, rew, done in table[s][a]:
                row[S if done else s2] += p
                r += p * rew
            np.testing.assert_allclose(mdp.P[a, s], row)
            assert mdp.R[s, a] == pytest.approx(r)


def test_from_gymnasium_rejects_envs_without_a_table() -> None:
    with pytest.raises(EnvError, match="no toy-text transition table"):
        TabularMDP.from_gymnasium(gym.make("CartPole-v1"))
    with pytest.raises(EnvError, match="cannot make Gymnasium env 'NoSuchEnv-v0'"):
        TabularMDP.from_gymnasium("NoSuchEnv-v0")


def test_package_exports_resolve_lazily() -> None:
    import policylab.tabular as tab
    from policylab.tabular import _EXPORTS, cli, gridworld

    assert set(tab.__all__) == set(_EXPORTS)
    for name in tab.__all__:
        assert getattr(tab, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = tab.nope
    assert set(cli.MAP_NAMES) == set(gridworld.BUILTIN_MAPS)
