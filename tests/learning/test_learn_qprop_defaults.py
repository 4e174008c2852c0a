"""Q-Prop with nothing but its defaults reaches −300 on Pendulum-v1 within its default budget
(slow): fixed seed, 20-episode deterministic evaluations every 5 iterations, stopped at the first
≥ −300 (seed 1: 50k steps with GAE λ 0.95; 28k with the earlier 0.97, which left seeds 0 and 4
unsolved at 100k). The five-seed picture and the comparison with TRPO are
``benchmarks/defaults.py`` and ``benchmarks/qprop_vs_trpo.py`` (docs/algos/qprop.md)."""

from __future__ import annotations

import pytest

import policylab as pl

pytestmark = pytest.mark.slow


def test_qprop_defaults_reach_minus_300_on_pendulum_within_their_budget():
    best = {"mean": -float("inf"), "steps": None}

    def cb(run):
        if run.iteration % 5 == 0:  # every 5 iterations of 4 × 250 steps
            m = float(run.make_agent().evaluate(n_episodes=20, seed=123).mean())
            best["mean"] = max(best["mean"], m)
            if m >= -300:
                best["steps"] = run.timesteps
                return False
        return True

    pl.train("qprop", "Pendulum-v1", seed=1, num_threads=1, callback=cb)  # 100k
    assert best["mean"] >= -300, best
