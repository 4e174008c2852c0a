"""TRPO and TNPG end to end on a few hundred steps: Discrete and Box actions, finite evaluation,
per-iteration metrics, same seed → same parameters, resume → same parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import policylab as pl

TINY = dict(num_envs=2, num_steps=64, vf_iters=2, num_minibatches=4)
CASES = [(algo, env) for algo in ("trpo", "tnpg") for env in ("CartPole-v1", "Pendulum-v1")]


def _params(agent) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in agent.policy.state_dict().items()}


def test_registered() -> None:
    names = pl.algorithms()
    assert "trpo" in names and "tnpg" in names


@pytest.mark.parametrize("algo,env", CASES)
def test_train_evaluate_and_metrics(algo: str, env: str) -> None:
    agent = pl.train(algo, env, total_timesteps=384, seed=0, **TINY)
    rets = agent.evaluate(2)
    assert rets.shape == (2,) and np.all(np.isfinite(rets))
    assert len(agent.history) == 3  # 384 / (2 · 64) iterations
    keys = {"surrogate_improvement", "kl", "entropy", "v_loss", "explained_variance",
            "step_size"}
    if algo == "trpo":
        keys |= {"backtracks", "accepted"}
    for row in agent.history:
        assert keys <= row.keys()
        assert all(math.isfinite(row[k]) for k in keys - {"explained_variance"})
    if algo == "trpo":  # the line search enforces the trust region
        assert all(row["kl"] <= agent.config.max_kl for row in agent.history)


@pytest.mark.parametrize("algo,env", CASES)
def test_same_seed_same_parameters(algo: str, env: str) -> None:
    a = pl.train(algo, env, total_timesteps=256, seed=1, **TINY)
    b = pl.train(algo, env, total_timesteps=256, seed=1, **TINY)
    pa, pb = _params(a), _params(b)
    assert pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)
    c = _params(pl.train(algo, env, total_timesteps=256, seed=2, **TINY))
    assert any(not torch.equal(pa[k], c[k]) for k in pa)


@pytest.mark.parametrize("algo", ["trpo", "tnpg"])
def test_resume_equals_uninterrupted(tmp_path, algo: str) -> None:
    full = pl.train(algo, "Pendulum-v1", total_timesteps=512, seed=0, **TINY)
    pl.train(algo, "Pendulum-v1", total_timesteps=256, seed=0, run_dir=tmp_path / "r", **TINY)
    resumed = pl.train(algo, "Pendulum-v1", resume=tmp_path / "r", total_timesteps=512)
    pa, pb = _params(full), _params(resumed)
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
