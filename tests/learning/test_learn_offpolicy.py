"""Off-policy learning thresholds (slow): fixed seed, fixed step budget, deterministic
evaluations. Per-seed results are recorded in docs/algos/<name>.md."""

from __future__ import annotations

import pytest

import policylab as pl

pytestmark = pytest.mark.slow


def test_dqn_reaches_475_on_cartpole_within_50k_steps():
    """DQN (its defaults: RL-Zoo's settings, 3-step Double DQN targets) reaches a 20-episode
    mean ≥ 475 by 50k steps; evaluated every 5k steps, training stops once reached (DQN is known
    to oscillate after)."""
    best = {"mean": -1.0}

    def every_5k(run):
        if run.timesteps % 5_000 == 0:
            best["mean"] = max(best["mean"],
                               run.make_agent().evaluate(n_episodes=20, seed=123).mean())
            if best["mean"] >= 475:
                return False
        return True

    pl.train("dqn", "CartPole-v1", total_timesteps=50_000, seed=0, num_threads=1,
             callback=every_5k)
    assert best["mean"] >= 475


@pytest.mark.parametrize("algo,threshold", [("sac", -200), ("td3", -200), ("ddpg", -300)])
def test_actor_critic_pendulum_within_20k_steps(algo, threshold):
    agent = pl.train(algo, "Pendulum-v1", total_timesteps=20_000, seed=0, num_threads=1)
    assert agent.evaluate(n_episodes=20, seed=123).mean() >= threshold


def test_offpac_well_above_random_on_cartpole():
    agent = pl.train("offpac", "CartPole-v1", total_timesteps=100_000, seed=0, num_threads=1)
    assert agent.evaluate(n_episodes=20, seed=123).mean() >= 150  # uniform random: ≈ 22


def test_linear_q_learning_solves_mountain_car():
    agent = pl.train("linear_q", "MountainCar-v0", total_timesteps=100_000, seed=0)
    rets = agent.evaluate(n_episodes=20, seed=123)
    assert rets.max() > -200  # reaches the goal
    assert rets.mean() >= -160


def test_compiled_dqn_round_follows_the_eager_one():
    """compile=True (8 gradient steps per compiled call) runs the same maths as the eager
    closed-form step: after the first round of 128 steps the Q-network agrees to rounding
    (a few first-layer weights drift to ~1e-3, as float32 rounding does through 128 Adam
    steps; the bulk agrees to 1e-5)."""
    import torch

    # one round, at step 1024; plain DQN (Double DQN's targets keep one step per call)
    kw = dict(total_timesteps=1_100, seed=0, num_threads=1, double=False)
    eager = pl.train("dqn", "CartPole-v1", compile=False, **kw).policy.state_dict()
    comp = pl.train("dqn", "CartPole-v1", compile=True, **kw).policy.state_dict()
    for k in eager:
        torch.testing.assert_close(comp[k], eager[k], rtol=1e-2, atol=2e-3)
        assert (comp[k] - eager[k]).abs().mean() < 1e-5
