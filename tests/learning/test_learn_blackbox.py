"""Black-box and weighted-regression methods on CartPole-v1 (fixed seed, one thread).

CEM, CMA-ES, PGPE and natural PGPE reach a deterministic 20-episode mean ≥ 475 within their
budgets; RWR and REPS improve clearly over uniformly random actions.
"""

from __future__ import annotations

import pytest

import policylab as pl

SOLVE_BUDGETS = {"cem": 300_000, "cmaes": 500_000, "pgpe": 300_000, "npgpe": 300_000}
IMPROVE_BUDGETS = {"rwr": 60_000, "reps": 60_000}


@pytest.mark.slow
@pytest.mark.parametrize("algo", list(SOLVE_BUDGETS))
def test_solves_cartpole(algo: str) -> None:
    agent = pl.train(algo, "CartPole-v1", total_timesteps=SOLVE_BUDGETS[algo], seed=0,
                     num_threads=1)
    returns = agent.evaluate(n_episodes=20, seed=123)
    assert returns.mean() >= 475, f"{algo}: mean deterministic return {returns.mean():.1f}"


@pytest.mark.slow
@pytest.mark.parametrize("algo", list(IMPROVE_BUDGETS))
def test_improves_over_random(algo: str) -> None:
    random = pl.train("random", "CartPole-v1", total_timesteps=2_000, seed=0)
    baseline = random.evaluate(n_episodes=20, seed=123).mean()  # ≈ 22
    agent = pl.train(algo, "CartPole-v1", total_timesteps=IMPROVE_BUDGETS[algo], seed=0,
                     num_threads=1)
    returns = agent.evaluate(n_episodes=20, seed=123)
    assert returns.mean() >= max(5 * baseline, 150), (
        f"{algo}: {returns.mean():.1f} vs random {baseline:.1f}")
