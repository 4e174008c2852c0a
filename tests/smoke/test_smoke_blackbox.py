"""Random, CEM, CMA-ES, PGPE, natural PGPE, RWR and REPS end to end on tiny budgets: Discrete
and Box actions, finite evaluation, per-iteration metrics, same seed → same parameters,
save/load, and resume → the same parameters as an uninterrupted run (optimizer state included)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import policylab as pl

ALGOS = ["random", "cem", "cmaes", "pgpe", "npgpe", "rwr", "reps"]
POPULATION = ("cem", "cmaes", "pgpe", "npgpe")  # whole episodes per iteration
ENVS = ["CartPole-v1", "Pendulum-v1"]
TINY = {
    "random": dict(num_envs=2, num_steps=50),
    "cem": dict(popsize=8, elite_frac=0.25),
    "cmaes": dict(popsize=6),
    "pgpe": dict(n_pairs=4),
    "npgpe": dict(n_pairs=4),
    "rwr": dict(num_envs=2, num_steps=64, fit_iters=3, hidden=(16,)),
    "reps": dict(num_envs=2, num_steps=64, fit_iters=3, hidden=(16,)),
}
METRICS = {
    "random": set(),
    "cem": {"fitness_mean", "fitness_max", "fitness_std", "elite_return_mean", "std_mean"},
    "cmaes": {"fitness_mean", "fitness_max", "sigma", "std_mean"},
    "pgpe": {"fitness_mean", "fitness_max", "sigma_mean", "baseline"},
    "npgpe": {"fitness_mean", "fitness_max", "sigma_mean", "baseline"},
    "rwr": {"weighted_nll", "kl", "entropy", "weight_ess"},
    "reps": {"eta", "sample_kl", "dual", "policy_kl", "weighted_nll", "entropy"},
}


def _budget(algo: str, env: str) -> int:
    # population methods count Σ episode lengths; Pendulum episodes are 200 steps
    if algo in POPULATION:
        return 3000 if env == "Pendulum-v1" else 600
    return 256


def _params(agent) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in agent.policy.state_dict().items()}


def _same(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_registered() -> None:
    assert set(ALGOS) <= set(pl.algorithms())


@pytest.mark.parametrize("env", ENVS)
@pytest.mark.parametrize("algo", ALGOS)
def test_train_evaluate_and_metrics(algo: str, env: str) -> None:
    agent = pl.train(algo, env, total_timesteps=_budget(algo, env), seed=0, **TINY[algo])
    rets = agent.evaluate(2, seed=5)
    assert rets.shape == (2,) and np.all(np.isfinite(rets))
    assert len(agent.history) >= 2
    for row in agent.history:
        assert METRICS[algo] <= row.keys()
        assert all(math.isfinite(row[k]) for k in METRICS[algo])
        if algo in POPULATION:
            assert row["episodes"] > 0
    assert agent.history[-1]["timesteps"] >= _budget(algo, env)
    a = agent.predict(np.zeros(agent.observation_space.shape))
    assert np.all(np.isfinite(a))


@pytest.mark.parametrize("algo", POPULATION)
def test_population_counts_real_steps(algo: str) -> None:
    agent = pl.train(algo, "CartPole-v1", total_timesteps=300, seed=0, **TINY[algo])
    for prev, row in zip([{"timesteps": 0}] + agent.history, agent.history):
        # every member plays one episode: the steps are exactly Σ of their lengths
        assert row["timesteps"] - prev["timesteps"] == round(
            row["episodes"] * row["episode_length_mean"])


@pytest.mark.parametrize("algo", ALGOS)
def test_same_seed_same_parameters(algo: str) -> None:
    env = "Pendulum-v1" if algo != "random" else "CartPole-v1"
    kw = dict(total_timesteps=_budget(algo, env), **TINY[algo])
    a, b = pl.train(algo, env, seed=1, **kw), pl.train(algo, env, seed=1, **kw)
    assert _same(_params(a), _params(b))
    assert [r["episode_return_mean"] for r in a.history] == [
        r["episode_return_mean"] for r in b.history]
    c = pl.train(algo, env, seed=2, **kw)
    if algo == "random":  # no parameters: the seed changes the episodes
        assert [r["episode_return_mean"] for r in a.history] != [
            r["episode_return_mean"] for r in c.history]
    else:
        assert not _same(_params(a), _params(c))


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load_round_trip(tmp_path, algo: str) -> None:
    agent = pl.train(algo, "CartPole-v1", total_timesteps=_budget(algo, "CartPole-v1"), seed=0,
                     **TINY[algo])
    agent.save(tmp_path / "a")
    loaded = pl.load(tmp_path / "a")
    assert loaded.algo == algo and _same(_params(agent), _params(loaded))
    obs = np.random.default_rng(0).standard_normal((5, 4))
    if algo != "random":
        np.testing.assert_array_equal(agent.predict(obs), loaded.predict(obs))


@pytest.mark.parametrize("algo", ALGOS)
def test_resume_equals_uninterrupted(tmp_path, algo: str) -> None:
    env = "CartPole-v1"
    kw = TINY[algo]
    total = 4 * _budget(algo, env)  # whole generations: room for more than one in each half
    full = pl.train(algo, env, total_timesteps=total, seed=0, **kw)
    half = pl.train(algo, env, total_timesteps=total // 2, seed=0, run_dir=tmp_path / "r",
                    checkpoint_every=1, **kw)
    assert len(half.history) < len(full.history)
    resumed = pl.train(algo, env, resume=tmp_path / "r", total_timesteps=total)
    assert _same(_params(full), _params(resumed))
    assert resumed.history[-1]["timesteps"] == full.history[-1]["timesteps"]


def test_blackbox_rejects_normalization() -> None:
    with pytest.raises(pl.errors.ConfigError if hasattr(pl, "errors") else Exception,
                       match="normalize_obs"):
        pl.train("cem", "CartPole-v1", total_timesteps=100, normalize_obs=True)


class _Kill(Exception):
    pass


@pytest.mark.parametrize("algo", ["cmaes", "npgpe"])
def test_resume_after_a_crash_mid_run(tmp_path, algo: str) -> None:
    kw = dict(total_timesteps=1500, seed=0, **TINY[algo])
    full = pl.train(algo, "CartPole-v1", **kw)
    assert len(full.history) >= 6

    def kill_at_5(run):
        if run.iteration == 5:
            raise _Kill  # after logging iteration 5, before any checkpoint of it

    with pytest.raises(_Kill):
        pl.train(algo, "CartPole-v1", run_dir=tmp_path / "r", checkpoint_every=2,
                 callback=kill_at_5, **kw)
    resumed = pl.train(algo, "CartPole-v1", resume=tmp_path / "r", total_timesteps=1500)
    assert _same(_params(full), _params(resumed))
