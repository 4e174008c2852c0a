"""DQN and PPO learn MinAtar Breakout from its 10 × 10 × 4 grids (MinAtar CNN), seed 0.

The reference is the uniformly random policy (``random``), whose mean return over 50 episodes
of MinAtar/Breakout-v1 is 0.56 at seed 1. Budgets and thresholds (deterministic evaluation, 20
episodes, seed 123):

- PPO, 8 × 128 steps, 4 epochs of 4 minibatches, Adam 1e-3 annealed, clip 0.2, ent 0.01,
  γ 0.99, λ 0.95: ≥ 3.0 (over 5× random) within 80k steps (the run reaches ~5 at 70k and 6.0
  at 200k);
- DQN, replay 50k, 3-step returns, Adam 5e-4, an update of 64 every 4 steps, target every 500,
  ε → 0.05 over the first quarter: ≥ 3.0 within 60k steps (training returns ~4 at 30k).

Each takes ~2-3 minutes of one core.
"""

from __future__ import annotations

import pytest

import policylab as pl

pytest.importorskip("minatar")

ENV = "MinAtar/Breakout-v1"


def _random_mean() -> float:
    rnd = pl.train("random", ENV, total_timesteps=100, seed=0)
    return float(rnd.evaluate(50, seed=1, deterministic=False).mean())


@pytest.mark.slow
def test_ppo_beats_random_on_minatar_breakout() -> None:
    agent = pl.train("ppo", ENV, total_timesteps=80_000, seed=0, num_envs=8, num_steps=128,
                     num_minibatches=4, update_epochs=4, learning_rate=1e-3, gamma=0.99,
                     gae_lambda=0.95, ent_coef=0.01, clip_eps=0.2, anneal_clip=False)
    mean = agent.evaluate(20, seed=123).mean()
    base = _random_mean()
    assert mean >= 3.0 and mean >= 5 * base, f"ppo {mean:.2f} against random {base:.2f}"


@pytest.mark.slow
def test_dqn_beats_random_on_minatar_breakout() -> None:
    agent = pl.train("dqn", ENV, total_timesteps=60_000, seed=0, buffer_size=50_000,
                     learning_starts=2_000, train_frequency=4, gradient_steps=1, batch_size=64,
                     target_network_frequency=500, learning_rate=5e-4, anneal_lr=False,
                     exploration_fraction=0.25, end_e=0.05, n_step=3)
    mean = agent.evaluate(20, seed=123).mean()
    base = _random_mean()
    assert mean >= 3.0 and mean >= 5 * base, f"dqn {mean:.2f} against random {base:.2f}"
