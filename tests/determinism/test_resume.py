"""Same seed → same numbers; an interrupted run resumed from its checkpoint ends identically."""

from __future__ import annotations

import csv

import pytest
import torch

import policylab as pl
from policylab.errors import ConfigError


def _params(agent):
    return {k: v.clone() for k, v in agent.policy.state_dict().items()}


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


CASES = [
    ("ppo", "CartPole-v1", dict(num_envs=4, num_steps=64, update_epochs=2)),
    ("ppo", "Pendulum-v1", dict(num_envs=4, num_steps=64, update_epochs=2, normalize_obs=True,
                                normalize_reward=True)),
]


@pytest.mark.parametrize("algo,env,kw", CASES)
def test_same_seed_same_parameters(algo, env, kw):
    a = pl.train(algo, env, total_timesteps=768, seed=3, **kw)
    b = pl.train(algo, env, total_timesteps=768, seed=3, **kw)
    _assert_same(_params(a), _params(b))
    c = pl.train(algo, env, total_timesteps=768, seed=4, **kw)
    assert any(not torch.equal(v, _params(c)[k]) for k, v in _params(a).items())


class _Kill(Exception):
    pass


@pytest.mark.parametrize("algo,env,kw", CASES)
def test_resume_equals_uninterrupted(tmp_path, algo, env, kw):
    total = 1536  # 6 iterations of 256 steps
    full = pl.train(algo, env, total_timesteps=total, seed=0, **kw)

    def kill_at_5(run):
        if run.iteration == 5:
            raise _Kill  # dies after logging iteration 5 but before checkpointing it

    with pytest.raises(_Kill):
        pl.train(algo, env, total_timesteps=total, seed=0, run_dir=tmp_path / "r",
                 checkpoint_every=2, callback=kill_at_5, **kw)
    rows = list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))
    assert len(rows) == 5
    resumed = pl.train(algo, env, resume=tmp_path / "r", total_timesteps=total)
    _assert_same(_params(full), _params(resumed))
    rows = list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert [r["episode_return_mean"] for r in rows] == [
        (f"{h['episode_return_mean']:.6g}" if h["episodes"] else "") for h in full.history]


def test_resume_rejects_changed_options(tmp_path):
    pl.train("ppo", "CartPole-v1", total_timesteps=256, seed=0, run_dir=tmp_path / "r",
             num_envs=2, num_steps=128)
    with pytest.raises(ConfigError,
                       match="keeps its saved config"):
        pl.train("ppo", resume=tmp_path / "r", learning_rate=1.0)
