"""IPG's off-policy form on Q-Prop reaches −300 on Pendulum-v1 in fewer training episodes than
TRPO on the same seed (slow): TRPO with the same shared settings (4 × 125-step batches) and at
Q-Prop's default batch (4 × 250), both measured here. The settings are
``benchmarks/qprop_vs_trpo.py``'s ``SETTINGS["ipg"]``; the five-seed table is in
docs/algos/qprop.md."""

from __future__ import annotations

import numpy as np
import pytest

import policylab as pl

pytestmark = pytest.mark.slow

SEED = 3
IPG = dict(nu=0.5, ipg_states="replay", num_steps=125, qf_updates_ratio=1.0,
           qf_clip_actions=True)
EVAL_EVERY = 2_000  # env steps between 20-episode deterministic evaluations


def _episodes_to(algo: str, budget: int, max_episodes: float = np.inf, **kw) -> dict:
    """Train until the policy's 20-episode mean reaches −300 (or the budget, or more than
    ``max_episodes`` training episodes are spent); the training episodes finished by then."""
    out = {"episodes": None, "steps": None, "best": -np.inf, "spent": 0}
    last = [0]

    def cb(run) -> bool:
        spent = int(sum(s[2] for s in run.iteration_stats))
        out["spent"] = spent
        if run.timesteps - last[0] < EVAL_EVERY:
            return spent <= max_episodes
        last[0] = run.timesteps
        m = float(np.mean(run.make_agent().evaluate(n_episodes=20, seed=123)))
        out["best"] = max(out["best"], m)
        if m >= -300:
            out.update(episodes=spent, steps=run.timesteps)
            return False
        return spent <= max_episodes

    pl.train(algo, "Pendulum-v1", total_timesteps=budget, seed=SEED, num_threads=1,
             callback=cb, **kw)
    return out


def test_ipg_reaches_minus_300_in_fewer_episodes_than_trpo():
    ipg = _episodes_to("qprop", 30_000, **IPG)
    assert ipg["episodes"] is not None, f"IPG did not reach -300 in 30k steps: {ipg}"
    # TRPO gets Q-Prop's shared defaults (γ 0.9, normalization, δ, GAE λ, policy); it stops
    # once it has spent more episodes than IPG needed without reaching −300
    for num_steps in (125, 250):
        trpo = _episodes_to("trpo", 60_000, max_episodes=ipg["episodes"], gamma=0.9,
                            gae_lambda=0.95, normalize_obs=True, normalize_reward=True,
                            num_envs=4, num_steps=num_steps)
        assert trpo["episodes"] is None or trpo["episodes"] > ipg["episodes"], (
            f"TRPO 4x{num_steps} reached -300 in {trpo['episodes']} episodes, IPG in "
            f"{ipg['episodes']}")
        assert trpo["spent"] > ipg["episodes"] or trpo["episodes"] is not None, trpo
