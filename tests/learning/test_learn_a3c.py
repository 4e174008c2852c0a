"""A3C learns CartPole-v1 with 2 worker processes; TRPO with 2 Ray rollout workers learns
CartPole-v1 as TRPO alone does (seed 0, deterministic evaluation).

- A3C, defaults (2 workers × 4 copies × 5 steps, shared RMSprop 7e-4, γ = 0.98): solves it
  within 300k steps — a mean of ≥ 475 over 100 consecutive training episodes, CartPole-v1's
  "solved" level (seeds 0 and 1 reach 500.0 at ≈ 60-100k on an idle machine) — and its final
  policy holds ≥ 200 deterministically (random: ~22). The final policy is not held to 475: a
  Hogwild run on a loaded machine (CI beside a niced benchmark) solved it and then drifted to
  334 by 300k, which says nothing against the update.
- TRPO, defaults, ``num_workers=2``: ≥ 475 within 100k steps, the threshold TRPO meets alone.

With two workers A3C's runs are not repeatable (Hogwild): the threshold holds with margin on the
seeds tried, not by construction. A3C on Pendulum-v1 (one worker, normalized, 800k steps) is in
``test_learn_a3c_pendulum.py``.
"""

from __future__ import annotations

import pytest

import policylab as pl


@pytest.mark.slow
def test_a3c_two_workers_solve_cartpole() -> None:
    agent = pl.train("a3c", "CartPole-v1", total_timesteps=300_000, seed=0, num_workers=2)
    best = _best_100_episode_mean(agent.history)
    assert best >= 475, f"a3c: best mean over 100 training episodes {best:.1f}"
    returns = agent.evaluate(n_episodes=20, seed=123)
    assert returns.mean() >= 200, f"a3c: mean deterministic return {returns.mean():.1f}"


def _best_100_episode_mean(history: list[dict]) -> float:
    """The best mean return over the last ≥ 100 training episodes at any log line (whole log
    intervals, newest first, until they hold 100 episodes)."""
    best = float("-inf")
    for i in range(len(history)):
        total, n = 0.0, 0
        for h in reversed(history[: i + 1]):
            total, n = total + h["episode_return_sum"], n + h["episodes"]
            if n >= 100:
                best = max(best, total / n)
                break
    return best


@pytest.mark.slow
def test_trpo_with_two_ray_workers_solves_cartpole() -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, object_store_memory=100 * 1024**2, include_dashboard=False,
             log_to_driver=False)
    try:
        agent = pl.train("trpo", "CartPole-v1", total_timesteps=100_000, seed=0, num_workers=2)
    finally:
        ray.shutdown()
    returns = agent.evaluate(n_episodes=20, seed=123)
    assert returns.mean() >= 475, f"trpo (2 Ray workers): mean return {returns.mean():.1f}"
    assert agent.history[-1]["worker_restarts"] == 0
