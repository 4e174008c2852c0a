"""policylab.tabular.td: Q-learning, SARSA, expected SARSA, schedules and bootstrapping."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from policylab.errors import ConfigError, EnvError
from policylab.tabular import (
    GridWorld,
    TabularMDP,
    expected_sarsa,
    exponential_schedule,
    linear_schedule,
    q_learning,
    q_pi,
    q_value_iteration,
    sarsa,
    small,
    visit_schedule,
)


def test_q_learning_reaches_q_star_on_small() -> None:
    mdp = small()                                        # γ = 0.9, |Q*| ≈ 35-42
    Q_star = q_value_iteration(mdp).Q
    # Off-policy: a uniformly random behaviour policy (ε = 1) and per-pair step sizes
    # α = 1/(1+n)^0.6 (Σα = ∞, Σα² < ∞); 60k steps in 50-step episodes (truncated, bootstrapped).
    res = q_learning(mdp, 1200, epsilon=1.0, alpha=visit_schedule(0.6), horizon=50, seed=1)
    assert np.abs(res.Q - Q_star).max() < 0.5
    np.testing.assert_array_equal(res.policy, [1, 0])
    assert res.episode_lengths.tolist() == [50] * 1200


@pytest.mark.parametrize("learner", [sarsa, expected_sarsa])
def test_sarsa_methods_learn_the_value_of_their_epsilon_greedy_policy(learner) -> None:
    mdp = small()
    eps = 0.1
    # With a stable greedy action the on-policy fixed point is Q of the ε-greedy policy around π*.
    pi_eps = np.full((2, 2), eps / 2)
    pi_eps[[0, 1], [1, 0]] += 1 - eps
    target = q_pi(mdp, pi_eps)
    res = learner(mdp, 1200, epsilon=eps, alpha=visit_schedule(0.6), horizon=50, seed=2)
    assert np.abs(res.Q - target).max() < 0.6
    np.testing.assert_array_equal(res.policy, [1, 0])
    assert np.abs(res.Q - q_value_iteration(mdp).Q).max() > 0.4   # it is not Q*


def one_step(reward: float = 1.0) -> TabularMDP:
    """State 0 → absorbing state 1 under both actions, reward 1."""
    P = np.zeros((2, 2, 2))
    P[:, :, 1] = 1.0
    return TabularMDP(P, np.array([[reward, reward], [0.0, 0.0]]), 0.9, initial=[1.0, 0.0])


@pytest.mark.parametrize("learner", [q_learning, sarsa, expected_sarsa])
def test_no_bootstrap_after_termination(learner) -> None:
    # Q starts at 5 everywhere; one update with α = 1 must give exactly r (not r + γ·5).
    res = learner(one_step(), 1, alpha=1.0, epsilon=0.0, q_init=5.0, seed=0)
    assert sorted(res.Q[0].tolist()) == [1.0, 5.0]
    assert res.Q[1].tolist() == [5.0, 5.0]
    assert res.episode_lengths.tolist() == [1] and res.episode_returns.tolist() == [1.0]


@pytest.mark.parametrize("learner", [q_learning, sarsa, expected_sarsa])
def test_bootstrap_on_truncation(learner) -> None:
    # A single non-terminal state with a self-loop, cut after 1 step: y = r + γ·Q(s') = 1 + 0.9·5.
    mdp = TabularMDP(np.ones((1, 1, 1)), np.ones((1, 1)), 0.9)
    res = learner(mdp, 1, alpha=1.0, epsilon=0.0, q_init=5.0, horizon=1, seed=0)
    assert res.Q[0, 0] == pytest.approx(1.0 + 0.9 * 5.0)
    assert res.episode_lengths.tolist() == [1]


@pytest.mark.parametrize("learner, targets", [
    (expected_sarsa, {1.5}),        # γ [ε/A Σ_a' Q(s1, a') + (1 − ε) max Q(s1)] = 0.5 (1 + 2)
    (q_learning, {2.0}),            # γ max Q(s1) = 0.5 · 4
    (sarsa, {0.0, 2.0}),            # γ Q(s1, a') for the sampled a'
])
def test_one_step_targets(learner, targets: set[float]) -> None:
    # s0 → s1 → absorbing s2, zero rewards, γ = 0.5, ε = 0.5; warm start Q(s1) = (0, 4).
    P = np.zeros((2, 3, 3))
    P[:, 0, 1] = P[:, 1, 2] = P[:, 2, 2] = 1.0
    mdp = TabularMDP(P, np.zeros((3, 2)), 0.5, initial=[1, 0, 0])
    Q0 = np.array([[0.0, 0.0], [0.0, 4.0], [0.0, 0.0]])
    seen = set()
    for seed in range(20):
        res = learner(mdp, 1, alpha=1.0, epsilon=0.5, q_init=Q0, horizon=1, seed=seed)
        updated = res.Q[0][res.Q[0] != 0.0]
        seen.add(float(updated[0]) if len(updated) else 0.0)
        np.testing.assert_array_equal(res.Q[1:], Q0[1:])
    assert seen == targets
    with pytest.raises(ConfigError, match=r"q_init must be a finite number or \(S, A\) = \(3, 2\)"):
        learner(mdp, 1, q_init=np.zeros(3))


def test_gymnasium_env_frozenlake_deterministic() -> None:
    env = gym.make("FrozenLake-v1", is_slippery=False)
    res = q_learning(env, 400, gamma=0.9, alpha=0.5, epsilon=0.3, seed=0)
    mdp = TabularMDP.from_gymnasium(gym.make("FrozenLake-v1", is_slippery=False), gamma=0.9)
    V_star = q_value_iteration(mdp).V[:16]
    # the greedy policy walks the 6-step shortest path to the goal: V*(0) = γ⁵
    assert V_star[0] == pytest.approx(0.9 ** 5)
    s, steps = 0, 0
    P = mdp.P
    while not mdp.absorbing[s] and steps < 20:   # entering G leads to the terminal state 16
        s = int(P[res.policy[s], s].argmax())
        steps += 1
    assert steps == 6
    assert res.V[0] == pytest.approx(V_star[0], abs=0.05)   # deterministic: Q converges fast


def test_same_seed_same_result_and_rng_argument() -> None:
    world = GridWorld.builtin("cliff")
    a = sarsa(world.mdp, 30, seed=3)
    b = sarsa(world.mdp, 30, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a.Q, b.Q)
    np.testing.assert_array_equal(a.episode_returns, b.episode_returns)
    c = sarsa(world.mdp, 30, seed=4)
    assert not np.array_equal(a.Q, c.Q)
    e1 = q_learning("FrozenLake-v1", 50, seed=5)
    e2 = q_learning("FrozenLake-v1", 50, seed=5)
    np.testing.assert_array_equal(e1.episode_lengths, e2.episode_lengths)


def test_cliff_q_learning_finds_the_edge_path() -> None:
    world = GridWorld.builtin("cliff")
    res = q_learning(world.mdp, 300, alpha=0.5, epsilon=0.1, seed=0)
    s, path = world.start, 0
    while not world.mdp.absorbing[s] and path < 50:
        s = int(world.mdp.transition(res.policy[s])[s].indices[0])
        path += 1
    assert path == 13                                      # the optimal route along the cliff


def test_schedules() -> None:
    lin = linear_schedule(1.0, 0.1, 10)
    assert lin(0) == 1.0 and lin(5) == pytest.approx(0.55) and lin(100) == pytest.approx(0.1)
    exp = exponential_schedule(1.0, 0.5, end=0.2)
    assert exp(1) == 0.5 and exp(10) == 0.2
    assert linear_schedule(1, 0, 5, unit="step").unit == "step"
    assert visit_schedule(1.0)(3) == 0.25
    seen: list[int] = []

    def eps(ep: int) -> float:
        seen.append(ep)
        return 0.0

    q_learning(GridWorld.builtin("maze").mdp, 3, epsilon=eps, seed=0)
    assert seen == [0, 1, 2]
    # a step-indexed schedule is called with the global step count
    steps: list[int] = []
    sched = linear_schedule(0.5, 0.5, 1, unit="step")
    q_learning(one_step(), 3, epsilon=0.0, alpha=type(sched)(lambda t: steps.append(t) or 0.5,
                                                              "step"), seed=0)
    assert steps == [0, 1, 2]


@pytest.mark.parametrize("kwargs, match", [
    ({"alpha": 0.0}, r"alpha=0.0 is outside \(0.0, 1.0\]"),
    ({"alpha": 1.5}, r"alpha=1.5 is outside"),
    ({"epsilon": -0.1}, r"epsilon=-0.1 is outside \[0.0, 1.0\]"),
    ({"epsilon": lambda ep: 2.0}, r"epsilon=2.0 is outside"),
    ({"epsilon": visit_schedule()}, "epsilon cannot be a visit schedule"),
    ({"alpha": "fast"}, "alpha='fast' must be a number"),
    ({"gamma": 1.2}, r"gamma=1.2 is outside"),
    ({"episodes": 0}, "episodes=0 must be >= 1"),
    ({"horizon": 0}, "horizon=0 must be a positive"),
    ({"seed": 1, "rng": np.random.default_rng(1)}, "either rng or seed"),
    ({"rng": 3}, "rng must be a numpy.random.Generator"),
])
def test_config_errors(kwargs: dict, match: str) -> None:
    kwargs = {"episodes": 2, **kwargs}
    with pytest.raises(ConfigError, match=match):
        q_learning(small(), horizon=kwargs.pop("horizon", 5), **kwargs)


def test_schedule_helper_errors() -> None:
    with pytest.raises(ConfigError, match="duration=0 must be >= 1"):
        linear_schedule(1, 0, 0)
    with pytest.raises(ConfigError, match=r"decay=1.5 must be in \(0, 1\]"):
        exponential_schedule(1, 1.5)
    with pytest.raises(ConfigError, match=r"power=0.3 must be in \(0.5, 1\]"):
        visit_schedule(0.3)


def test_non_discrete_env_is_refused() -> None:
    with pytest.raises(EnvError, match="q_learning needs Discrete observation and action spaces "
                                       "but 'CartPole-v1' has observation_space=Box"):
        q_learning(gym.make("CartPole-v1"), 1)
    with pytest.raises(EnvError, match="sarsa needs Discrete .* action_space=Box"):
        sarsa(_discrete_obs_box_action(), 1)
    with pytest.raises(EnvError, match="needs a TabularMDP, a gymnasium.Env or a Gymnasium id"):
        expected_sarsa(42, 1)  # type: ignore[arg-type]


def _discrete_obs_box_action() -> gym.Env:
    class Odd(gym.Env):
        observation_space = gym.spaces.Discrete(3)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,))

    return Odd()
