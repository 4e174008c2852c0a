"""REINFORCE and A2C end to end on a few hundred steps: Discrete and Box actions, finite
evaluation, predict shapes, per-iteration metrics in progress.csv, same seed → same parameters,
resume → same parameters (the linear baseline's fit and episode clock included)."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch

import policylab as pl

TINY = {
    "reinforce": dict(num_envs=2, num_steps=64, vf_iters=2, vf_batch_size=64),
    "a2c": dict(num_envs=2, num_steps=8),
}
STEPS = {"reinforce": 384, "a2c": 256}
CASES = [(algo, env) for algo in ("reinforce", "a2c") for env in ("CartPole-v1", "Pendulum-v1")]
RUN_COLUMNS = ["iteration", "timesteps", "time", "fps", "episodes", "episode_return_mean",
               "episode_return_std", "episode_length_mean"]
METRICS = {
    "reinforce": {"pg_loss", "v_loss", "entropy", "explained_variance", "approx_kl",
                  "learning_rate"},
    "a2c": {"pg_loss", "v_loss", "entropy", "explained_variance", "learning_rate"},
}


def _params(agent) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in agent.policy.state_dict().items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_registered() -> None:
    names = pl.algorithms()
    assert "reinforce" in names and "a2c" in names


@pytest.mark.parametrize("algo,env", CASES)
def test_train_evaluate_predict(algo: str, env: str) -> None:
    agent = pl.train(algo, env, total_timesteps=STEPS[algo], seed=0, **TINY[algo])
    rets = agent.evaluate(2)
    assert rets.shape == (2,) and np.all(np.isfinite(rets))
    obs = np.zeros(agent.observation_space.shape)
    a = agent.predict(obs)
    batch = agent.predict(np.zeros((3, *agent.observation_space.shape)))
    if env == "CartPole-v1":
        assert np.shape(a) == () and batch.shape == (3,)
    else:
        assert a.shape == (1,) and batch.shape == (3, 1) and np.all(np.abs(batch) <= 2.0)
    per_iter = TINY[algo]["num_envs"] * TINY[algo]["num_steps"]
    assert len(agent.history) == math.ceil(STEPS[algo] / per_iter)
    for row in agent.history:
        assert METRICS[algo] <= row.keys()
        assert all(math.isfinite(row[k]) for k in METRICS[algo] - {"explained_variance"})


@pytest.mark.parametrize("baseline", ["none", "linear"])
@pytest.mark.parametrize("env", ["CartPole-v1", "Pendulum-v1"])
def test_reinforce_other_baselines(baseline: str, env: str) -> None:
    agent = pl.train("reinforce", env, total_timesteps=384, seed=0, baseline=baseline,
                     **TINY["reinforce"])
    assert agent.policy.v is None
    assert np.all(np.isfinite(agent.evaluate(2)))
    for row in agent.history:
        assert math.isfinite(row["pg_loss"]) and math.isfinite(row["approx_kl"])
        assert math.isnan(row["v_loss"]) == (baseline == "none")


@pytest.mark.parametrize("algo,env", CASES)
def test_same_seed_same_parameters(algo: str, env: str) -> None:
    a = _params(pl.train(algo, env, total_timesteps=256, seed=1, **TINY[algo]))
    b = _params(pl.train(algo, env, total_timesteps=256, seed=1, **TINY[algo]))
    assert _same(a, b)
    c = _params(pl.train(algo, env, total_timesteps=256, seed=2, **TINY[algo]))
    assert not _same(a, c)


@pytest.mark.parametrize("algo", ["reinforce", "a2c"])
def test_progress_csv_columns(tmp_path, algo: str) -> None:
    pl.train(algo, "CartPole-v1", total_timesteps=STEPS[algo], seed=0, run_dir=tmp_path / "r",
             **TINY[algo])
    with open(tmp_path / "r" / "progress.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = reader.fieldnames or []
    assert header[: len(RUN_COLUMNS)] == RUN_COLUMNS
    assert METRICS[algo] <= set(header)
    assert [int(r["iteration"]) for r in rows] == list(range(1, len(rows) + 1))


@pytest.mark.parametrize("algo,kw", [("reinforce", {"baseline": "linear"}),
                                     ("reinforce", {"baseline": "value"}), ("a2c", {})])
def test_resume_equals_uninterrupted(tmp_path, algo: str, kw: dict) -> None:
    opts = {**TINY[algo], **kw}
    full = pl.train(algo, "CartPole-v1", total_timesteps=512, seed=0, **opts)
    pl.train(algo, "CartPole-v1", total_timesteps=256, seed=0, run_dir=tmp_path / "r", **opts)
    resumed = pl.train(algo, "CartPole-v1", resume=tmp_path / "r", total_timesteps=512)
    assert _same(_params(full), _params(resumed))
