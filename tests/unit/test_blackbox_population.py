"""Population evaluation in one batched rollout equals evaluating the members one at a time."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from policylab.blackbox import (
    DeterministicPolicy,
    ParamView,
    PopulationPolicy,
    evaluate_members,
    evaluate_population,
)
from policylab.envs import make_vec
from policylab.errors import EnvError
from policylab.nn import ActorCritic


def cartpole() -> gym.Env:
    # a factory: copy i is seeded seed + i, so single-member envs can replay the same episodes
    # (Gymnasium's CartPoleVectorEnv draws all copies from one generator)
    return gym.make("CartPole-v1")


# a factory runs as a synchronous vector env (no subset: finished copies keep stepping); the
# native ids can split off their running copies
ENVS = {"cartpole": cartpole, "cartpole_native": "CartPole-v1", "pendulum": "Pendulum-v1"}


def _policy(env, kind: str) -> torch.nn.Module:
    probe = make_vec(env, num_envs=1)
    torch.manual_seed(0)
    if kind == "mlp":
        return DeterministicPolicy(probe.single_observation_space, probe.single_action_space,
                                   hidden=(8, 8))
    # any other module goes through vmap; ActorCritic.forward is its deterministic action
    return ActorCritic(probe.single_observation_space, probe.single_action_space, (8,),
                       critic=False)


@pytest.mark.parametrize("env_name", list(ENVS))
@pytest.mark.parametrize("kind", ["mlp", "actor_critic"])
def test_batched_equals_one_at_a_time(env_name: str, kind: str) -> None:
    env = ENVS[env_name]
    policy = _policy(env, kind)
    view = ParamView(policy)
    rng = np.random.default_rng(1)
    P, k = 7, 2
    thetas = view.get() + rng.standard_normal((P, view.dim))
    venv = make_vec(env, num_envs=P * k, seed=11)
    batched = evaluate_population(venv, policy, thetas, k, seed=11)
    single = evaluate_members(env, policy, thetas, k, seed=11)
    np.testing.assert_array_equal(batched.episode_lengths, single.episode_lengths)
    if kind == "mlp":  # DeterministicPolicy runs the population kernel alone: bit-identical
        np.testing.assert_array_equal(batched.episode_returns, single.episode_returns)
    else:  # vmapped and plain matmuls may round differently in the last bit (Pendulum)
        np.testing.assert_allclose(batched.episode_returns, single.episode_returns, rtol=1e-5)
    np.testing.assert_allclose(batched.returns, batched.episode_returns.mean(axis=1))
    assert batched.steps == single.steps == int(batched.episode_lengths.sum())
    if env_name.startswith("cartpole"):  # members differ: the loop stops at different times
        assert len(np.unique(batched.episode_lengths)) > 1


@pytest.mark.parametrize("activation", ["tanh", "elu"])  # NumPy kernels / torch baddbmm
def test_partial_forward_matches_members(activation: str) -> None:
    probe = make_vec("CartPole-v1", num_envs=1)
    torch.manual_seed(0)
    policy = DeterministicPolicy(probe.single_observation_space, probe.single_action_space,
                                 hidden=(8, 8), activation=activation)
    view = ParamView(policy)
    thetas = view.get() + np.random.default_rng(2).standard_normal((6, view.dim))
    pop = PopulationPolicy(policy, thetas)
    obs = torch.randn(6 * 3, 4)
    for members in (range(6), [0, 3]):  # then keep members 0 and 3 only
        if len(members) < 6:
            pop.keep(np.array(members))
        rows = torch.cat([obs[3 * m:3 * m + 3] for m in members])
        act = pop.act(rows.numpy())
        assert act.shape == (3 * len(members),)
        for j, m in enumerate(members):
            view.set(thetas[m])
            np.testing.assert_array_equal(act[3 * j:3 * j + 3],
                                          policy.act(obs[3 * m:3 * m + 3]).numpy())
    np.testing.assert_array_equal(pop.members, [0, 3])


def test_max_episode_steps_cuts_and_counts() -> None:
    policy = _policy("Pendulum-v1", "mlp")
    thetas = np.tile(ParamView(policy).get(), (3, 1))
    res = evaluate_population(make_vec("Pendulum-v1", num_envs=3), policy, thetas, 1, seed=0,
                              max_episode_steps=17)
    assert res.steps == 3 * 17 and np.all(res.episode_lengths == 17)


def test_env_size_must_match_population() -> None:
    policy = _policy("CartPole-v1", "mlp")
    thetas = np.tile(ParamView(policy).get(), (4, 1))
    with pytest.raises(EnvError, match="num_envs=8"):
        evaluate_population(make_vec("CartPole-v1", num_envs=5), policy, thetas, 2)


def test_deterministic_policy_actions() -> None:
    box = gym.spaces.Box(-1.0, 1.0, (2,))
    obs_space = gym.spaces.Box(-np.inf, np.inf, (3,))
    pol = DeterministicPolicy(obs_space, box, hidden=())
    ParamView(pol).set(np.full(ParamView(pol).dim, 10.0))
    a = pol.act(torch.ones(4, 3))
    assert a.shape == (4, 2) and torch.all(a == 1.0)  # clamped to the policy's [−1, 1]
    disc = DeterministicPolicy(obs_space, gym.spaces.Discrete(3, start=1), hidden=(4,))
    a = disc.act(torch.randn(5, 3))
    assert a.dtype == torch.long and a.shape == (5,) and a.min() >= 1 and a.max() <= 3
