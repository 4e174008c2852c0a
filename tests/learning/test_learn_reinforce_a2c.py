"""REINFORCE and A2C solve CartPole-v1 (seed 0, deterministic 20-episode evaluation).

- REINFORCE, default config (value baseline, 8 × 250 steps, Adam 5e-3): mean ≥ 400 within 200k
  steps (seeds 0–5 all reach 500.0).
- A2C, its defaults (SB3/Baselines' — RMSprop 7e-4, 8 × 5 steps, n-step returns — except
  γ = 0.98) at half the default budget: mean ≥ 475 within 100k steps (seeds 0–9 all reached
  500.0 on older code). With SB3's γ = 0.99 the final policy is a coin toss at 100k steps (as it
  is for Stable-Baselines3's A2C), because training oscillates between ≈ 500 and ≈ 100 for long
  stretches; γ = 0.98 halves the value scale and the runs settle at 500 by ≈ 80k steps.
"""

from __future__ import annotations

import pytest

import policylab as pl


@pytest.mark.slow
@pytest.mark.parametrize("baseline", ["value", "linear"])
def test_reinforce_solves_cartpole(baseline: str) -> None:
    agent = pl.train("reinforce", "CartPole-v1", total_timesteps=200_000, seed=0, num_threads=1,
                     baseline=baseline)
    returns = agent.evaluate(n_episodes=20, seed=123)
    assert returns.mean() >= 400, f"reinforce/{baseline}: mean return {returns.mean():.1f}"


@pytest.mark.slow
def test_a2c_solves_cartpole() -> None:
    agent = pl.train("a2c", "CartPole-v1", total_timesteps=100_000, seed=0, num_threads=1)
    returns = agent.evaluate(n_episodes=20, seed=123)
    assert returns.mean() >= 475, f"a2c: mean deterministic return {returns.mean():.1f}"
