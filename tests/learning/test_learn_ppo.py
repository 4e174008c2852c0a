"""PPO learning thresholds (slow): fixed seed, fixed step budget, 20-episode deterministic eval."""

from __future__ import annotations

import pytest

import policylab as pl

pytestmark = pytest.mark.slow

# Pendulum: a short effective horizon (γ 0.9), 2048-step batches, small minibatches, and
# normalized observations and rewards (RL-Zoo's Pendulum settings without gSDE).
PENDULUM = dict(num_envs=8, num_steps=256, gamma=0.9, gae_lambda=0.95, learning_rate=1e-3,
                update_epochs=10, num_minibatches=32, normalize_obs=True, normalize_reward=True,
                anneal_clip=False)
# the defaults before they became RL-Zoo's CartPole settings: the KL variant is checked on these
GENERAL = dict(num_steps=128, num_minibatches=4, update_epochs=10, gamma=0.99, gae_lambda=0.95,
               learning_rate=3e-4, anneal_clip=False)


def test_ppo_solves_cartpole_with_defaults():
    """Defaults and their budget; benchmarks/defaults.py runs seeds 0-4."""
    agent = pl.train("ppo", "CartPole-v1", seed=0, num_threads=1)
    assert agent.evaluate(n_episodes=20, seed=123).mean() >= 475


def test_ppo_kl_penalty_variant_learns_cartpole():
    # 150k: under the pinned numerics (docs/reproducibility.md) 100k ended at 399.8, 439.5,
    # 500.0 on seeds 0-2; 150k gives 500.0, 500.0, 496.1
    agent = pl.train("ppo", "CartPole-v1", total_timesteps=150_000, seed=0, num_threads=1,
                     loss="kl", **GENERAL)
    assert agent.evaluate(n_episodes=20, seed=123).mean() >= 475


def test_ppo_pendulum():
    agent = pl.train("ppo", "Pendulum-v1", total_timesteps=200_000, seed=0, num_threads=1,
                     **PENDULUM)
    assert agent.evaluate(n_episodes=20, seed=123).mean() >= -250


def test_compiled_train_step_follows_the_eager_one():
    """compile=True runs the same maths: after one iteration of 20 minibatch steps the
    parameters agree with the eager path to float32 rounding."""
    import torch

    kw = dict(num_envs=8, num_steps=32, num_minibatches=1, update_epochs=20, seed=0,
              total_timesteps=256)
    eager = pl.train("ppo", "CartPole-v1", compile=False, **kw).policy.state_dict()
    comp = pl.train("ppo", "CartPole-v1", compile=True, **kw).policy.state_dict()
    for k in eager:
        torch.testing.assert_close(comp[k], eager[k], rtol=1e-3, atol=1e-4)
