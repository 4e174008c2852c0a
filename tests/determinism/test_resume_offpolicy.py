"""Off-policy determinism: same seed → same parameters, and an interrupted run resumed from its
checkpoint — replay buffer, target networks, noise and temperature included — ends with exactly
the parameters of an uninterrupted one."""

from __future__ import annotations

import csv
import importlib.util

import pytest
import torch

import policylab as pl

CASES = [
    ("dqn", "CartPole-v1", dict(learning_starts=100, train_frequency=4, gradient_steps=2,
                                batch_size=16, hidden=(16,), log_interval=100, n_step=2)),
    # the NumPy update (policylab/fast/dqn.py) with centred RMSprop stepped on torch's state
    ("dqn", "CartPole-v1", dict(learning_starts=100, train_frequency=2, batch_size=16,
                                hidden=(16,), log_interval=100, n_step=1, update="numpy",
                                optimizer="rmsprop", learning_rate=1e-3)),
    # MinAtar: the games' exact state is in the checkpoint (policylab/envs/minatar.py)
    pytest.param("dqn", "MinAtar/Breakout-v0",
                 dict(preset="minatar-dqn", learning_starts=100, buffer_size=2_000,
                      log_interval=100, update="numpy"),
                 marks=pytest.mark.skipif(importlib.util.find_spec("minatar") is None,
                                          reason="minatar is not installed")),
    ("sac", "Pendulum-v1", dict(learning_starts=100, batch_size=16, hidden=(16,),
                                log_interval=100)),
    ("td3", "Pendulum-v1", dict(learning_starts=100, batch_size=16, hidden=(16,),
                                log_interval=100, policy_frequency=3)),
    ("ddpg", "Pendulum-v1", dict(learning_starts=100, batch_size=16, hidden=(16,),
                                 log_interval=100, noise_type="ou")),
    ("linear_q", "MountainCar-v0", dict(log_interval=100, epsilon=0.2)),
    ("linear_q", "MountainCar-v0", dict(log_interval=100, epsilon=0.2, method="sarsa")),
    ("offpac", "CartPole-v1", dict(num_envs=2, num_steps=50)),
]


def _params(agent):
    return {k: v.clone() for k, v in agent.policy.state_dict().items()}


def _same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("algo,env,kw", CASES)
def test_same_seed_same_parameters(algo, env, kw):
    a = _params(pl.train(algo, env, total_timesteps=300, seed=3, **kw))
    b = _params(pl.train(algo, env, total_timesteps=300, seed=3, **kw))
    c = _params(pl.train(algo, env, total_timesteps=300, seed=4, **kw))
    assert _same(a, b) and not _same(a, c)


class _Kill(Exception):
    pass


@pytest.mark.parametrize("algo,env,kw", CASES)
def test_resume_with_replay_equals_uninterrupted(tmp_path, algo, env, kw):
    total = 600  # 6 iterations of 100 steps; learning starts in the first
    full = pl.train(algo, env, total_timesteps=total, seed=0, **kw)

    def kill_at_5(run):
        if run.iteration == 5:
            raise _Kill  # after logging iteration 5, before checkpointing it

    with pytest.raises(_Kill):
        pl.train(algo, env, total_timesteps=total, seed=0, run_dir=tmp_path / "r",
                 checkpoint_every=2, callback=kill_at_5, **kw)
    if algo in ("dqn", "sac", "td3", "ddpg"):
        assert (tmp_path / "r" / "checkpoint" / "replay.npz").exists()
    resumed = pl.train(algo, env, resume=tmp_path / "r", total_timesteps=total)
    assert _same(_params(full), _params(resumed))
    rows = list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4, 5, 6]
