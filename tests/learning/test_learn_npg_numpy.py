"""TNPG on its NumPy passes learns the paper's Cart-Pole Balancing as on the torch passes (slow
tier). The two paths share statistics, not numbers (float32 CG at the paper's damping 1e-5 is
rounding-dominated on either: docs/algos/tnpg.md), so this is a threshold at the paper
protocol's settings (100-50-25 tanh, linear baseline, δ 0.01, F on 10% of the batch), 5,000
samples per iteration for 40 iterations. Measured per episode over the last 10 iterations
(average over all 40 in brackets), seeds 0 / 1 / 2: torch 3,255 (905) / 4,882 (745) /
4,943 (767), numpy 4,983 (899) / 4,974 (682) / 4,686 (761); Mountain Car seed 0: −62.1 (−66.6)
torch, −62.1 (−66.8) numpy."""

from __future__ import annotations

import numpy as np
import pytest

import policylab as pl
from policylab.bench.protocol import load_protocol
from policylab.bench.runner import _make_env


@pytest.mark.slow
def test_tnpg_numpy_passes_balance_rllab_cartpole() -> None:
    cfg = load_protocol("paper").run_config("rllab/CartPoleBalancing-v0", "basic", "tnpg",
                                            iterations=40, batch_size=5000)
    opts = cfg["options"]
    assert opts["passes"] == "numpy" and opts["fvp_subsample"] == 0.1
    env = _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"])
    agent = pl.train("tnpg", env, seed=0, config=opts, num_threads=1)
    stats = np.asarray(agent.iteration_stats)  # rows: timesteps, Σ returns, episodes, wall
    assert len(stats) == 40
    last = stats[-10:]
    per_episode = last[:, 1].sum() / last[:, 2].sum()
    assert per_episode >= 4_500, f"last 10 iterations average {per_episode:.1f} per episode"
