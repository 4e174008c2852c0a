"""TRPO and TNPG with their default configs solve CartPole-v1 within 100k steps (seed 0)."""

from __future__ import annotations

import pytest

import policylab as pl


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["trpo", "tnpg"])
def test_solves_cartpole(algo: str) -> None:
    agent = pl.train(algo, "CartPole-v1", total_timesteps=100_000, seed=0, num_threads=1)
    returns = agent.evaluate(n_episodes=20, seed=123)
    assert returns.mean() >= 475, f"{algo}: mean deterministic return {returns.mean():.1f}"
