"""CEM's and CMA-ES's discounted fitness (rllab 450f0f7): the batched population's Σ γ^t r_t
equals the member-by-member reference bit for bit (MLP and GRU, unequal episode lengths), and
the search ranks its candidates by it when fitness='discounted'."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.blackbox import DeterministicPolicy, ParamView, evaluate_members, evaluate_population
from policylab.blackbox.recurrent_population import RecurrentDeterministicPolicy
from policylab.envs import make_vec
from policylab.errors import ConfigError

GAMMA = 0.9


def test_mlp_discounted_returns_equal_the_reference_loop() -> None:
    probe = make_vec("CartPole-v1", num_envs=1)
    torch.manual_seed(0)
    policy = DeterministicPolicy(probe.single_observation_space, probe.single_action_space,
                                 hidden=(8, 8))
    view = ParamView(policy)
    P, k = 9, 2
    thetas = view.get() + np.random.default_rng(3).standard_normal((P, view.dim))
    venv = make_vec("CartPole-v1", num_envs=P * k, seed=5)
    batched = evaluate_population(venv, policy, thetas, k, seed=5, gamma=GAMMA)
    single = evaluate_members("CartPole-v1", policy, thetas, k, seed=5, gamma=GAMMA)
    assert batched.discounted_returns is not None and single.discounted_returns is not None
    np.testing.assert_array_equal(batched.episode_lengths, single.episode_lengths)
    np.testing.assert_array_equal(batched.discounted_returns, single.discounted_returns)
    assert len(np.unique(batched.episode_lengths)) > 1  # members stop at different times
    # CartPole pays 1 a step: Σ_{t<L} γ^t = (1 − γ^L) / (1 − γ)
    L = batched.episode_lengths
    np.testing.assert_allclose(batched.discounted_returns, (1 - GAMMA ** L) / (1 - GAMMA),
                               rtol=1e-12)
    np.testing.assert_array_equal(batched.fitness("discounted"),
                                  batched.discounted_returns.mean(axis=1))
    np.testing.assert_array_equal(batched.fitness("undiscounted"), batched.returns)
    plain = evaluate_population(venv, policy, thetas, k, seed=5)
    assert plain.discounted_returns is None
    np.testing.assert_array_equal(plain.episode_returns, batched.episode_returns)
    with pytest.raises(ValueError, match="gamma"):
        plain.fitness("discounted")


def test_gru_discounted_returns_equal_member_by_member_episodes() -> None:
    # discrete actions (argmax): the batched and the single GRU pick the same actions even
    # where their floats round differently; episodes end unequally, some at the cut
    env = "CartPole-v1"
    policy = RecurrentDeterministicPolicy(gym.spaces.Box(-np.inf, np.inf, (4,)),
                                          gym.spaces.Discrete(2), "gru", rnn_hidden=4)
    P, k, seed, cut = 8, 2, 11, 40
    thetas = np.random.default_rng(4).normal(0, 1.0, (P, ParamView(policy).dim))
    venv = make_vec(env, num_envs=P * k, seed=0, rescale_actions=True)
    res = evaluate_population(venv, policy, thetas, k, seed=seed, max_episode_steps=cut,
                              gamma=GAMMA)
    view = ParamView(policy)
    for m in range(P):
        view.set(thetas[m])
        one = make_vec(env, num_envs=k, seed=0, rescale_actions=True)
        obs = one.reset(seed=seed + m * k)
        carry, start = policy.initial_carry(k), torch.ones(k)
        disc, n = np.zeros(k), np.zeros(k, dtype=np.int64)
        alive = np.ones(k, dtype=bool)
        while alive.any():
            a, _, carry = policy.act_step(torch.as_tensor(obs), carry, start)
            tr = one.step(a.numpy())
            disc += np.where(alive, tr.rew * np.power(GAMMA, n), 0.0)
            n += alive
            alive &= ~(tr.terminated | tr.truncated | (n >= cut))
            start, obs = torch.zeros(k), tr.obs
        one.close()
        np.testing.assert_array_equal(res.discounted_returns[m], disc)
        np.testing.assert_array_equal(res.episode_lengths[m], n)
    venv.close()
    assert res.discounted_returns.std() > 0 and len(np.unique(res.episode_lengths)) > 2


@pytest.mark.parametrize("algo,kw", [("cem", dict(popsize=10, elite_frac=0.2)),
                                     ("cmaes", dict(popsize=6))])
def test_search_ranks_by_the_discounted_return(algo: str, kw: dict) -> None:
    # CartPole pays 1 a step: with γ = 0.5 every discounted fitness is at most 2, while an
    # undiscounted one is the episode's length (≥ 8 steps before the pole falls)
    common = dict(total_timesteps=400, seed=0, hidden=(4,), **kw)
    disc = pl.train(algo, "CartPole-v1", fitness="discounted", gamma=0.5, **common)
    plain = pl.train(algo, "CartPole-v1", **common)
    top_disc = [row["fitness_max"] for row in disc.history]
    top_plain = [row["fitness_max"] for row in plain.history]
    assert max(top_disc) <= 2.0 < 8.0 <= min(top_plain)


def test_discounted_fitness_refuses_ray_workers() -> None:
    with pytest.raises(ConfigError, match="num_workers=0"):
        pl.train("cem", "CartPole-v1", total_timesteps=100, fitness="discounted",
                 num_workers=1)


def _result(lengths: list[list[int]]):
    from policylab.blackbox.population import PopulationResult

    ep_len = np.array(lengths, dtype=np.int64)  # (P, k)
    ep_ret = ep_len.astype(float) * 2.0
    return PopulationResult(returns=ep_ret.mean(axis=1), episode_returns=ep_ret,
                            episode_lengths=ep_len, steps=int(ep_len.sum()),
                            discounted_returns=ep_ret / 4)


def test_take_members_keeps_the_members_up_to_the_one_that_reaches_the_samples() -> None:
    from policylab.blackbox.population import take_members

    first, second = _result([[10], [20], [5]]), _result([[7], [30], [1]])
    # running totals 10, 30, 35, 42, 72, 73: 40 samples are reached by the 4th member
    n, res = take_members([first, second], 40)
    assert n == 4 and res.steps == 42
    np.testing.assert_array_equal(res.episode_lengths.ravel(), [10, 20, 5, 7])
    np.testing.assert_array_equal(res.returns, [20.0, 40.0, 10.0, 14.0])
    np.testing.assert_array_equal(res.discounted_returns.ravel(), [5.0, 10.0, 2.5, 3.5])
    assert take_members([first, second], 35)[0] == 3  # reached exactly by the 3rd
    n, res = take_members([first], 1000)  # never reached: all of them
    assert n == 3 and res.steps == 35


@pytest.mark.parametrize("algo,kw", [("cem", dict(popsize=10, elite_frac=0.2)),
                                     ("cmaes", dict(popsize=6))])
def test_an_iteration_of_samples_per_iteration_is_rllabs_batch(algo: str, kw: dict) -> None:
    S = 150
    agent = pl.train(algo, "CartPole-v1", total_timesteps=1200, seed=0, hidden=(4,),
                     samples_per_iteration=S, max_episode_steps=60, **kw)
    steps = np.diff([0] + [row["timesteps"] for row in agent.history])
    members = [row["members"] for row in agent.history]
    assert len(steps) >= 4 and all(S <= s < S + 60 for s in steps)  # reached, by one episode
    assert max(members) > kw["popsize"]  # several populations told at once
    with pytest.raises(ConfigError, match="samples_per_iteration"):
        pl.train(algo, "CartPole-v1", total_timesteps=100, samples_per_iteration=0)
