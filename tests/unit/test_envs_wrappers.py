"""NormalizeVec: exact running statistics, frozen evaluation, raw episode returns, state."""

from __future__ import annotations

import numpy as np
import pytest

from policylab.envs import NormalizeVec, VecEnv, make_vec
from policylab.envs.wrappers import RunningMoments
from policylab.errors import ConfigError, EnvError

GAMMA, EPS, CLIP = 0.9, 1e-8, 10.0


def _run(env_id: str, steps: int, n: int = 3):
    """Drive a plain venv and a NormalizeVec over an identical copy with the same actions."""
    raw = make_vec(env_id, num_envs=n, seed=0)
    norm = NormalizeVec(make_vec(env_id, num_envs=n, seed=0), gamma=GAMMA, clip=CLIP, epsilon=EPS)
    rng = np.random.default_rng(0)
    obs_stream, ret_stream, pairs = [raw.reset()], [], []
    norm.reset()
    ret = np.zeros(n)
    for _ in range(steps):
        a = rng.uniform(-1, 1, size=(n, *raw.single_action_space.shape)).astype(np.float32)
        tr, tn = raw.step(a), norm.step(a)
        obs_stream.append(tr.obs)
        ret = ret * GAMMA + tr.rew
        ret_stream.append(ret.copy())
        ret[tr.terminated | tr.truncated] = 0.0
        pairs.append((tr, tn))
    obs = np.concatenate(obs_stream).astype(np.float64)
    return raw, norm, obs, np.concatenate(ret_stream), pairs


def test_statistics_match_numpy_over_the_stream() -> None:
    _, norm, obs, rets, pairs = _run("Pendulum-v1", 450)
    np.testing.assert_allclose(norm.obs_rms.mean, obs.mean(0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(norm.obs_rms.var, obs.var(0), rtol=1e-10)
    assert norm.obs_rms.count == len(obs)
    np.testing.assert_allclose(norm.ret_rms.var, rets.var(), rtol=1e-10)
    tr, tn = pairs[-1]
    want = np.clip((tr.obs - obs.mean(0)) / np.sqrt(obs.var(0) + EPS), -CLIP, CLIP)
    np.testing.assert_allclose(tn.obs, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        tn.rew, np.clip(tr.rew / np.sqrt(rets.var() + EPS), -CLIP, CLIP), rtol=1e-5
    )
    assert tn.obs.dtype == np.float32 and tn.rew.dtype == np.float32


def test_episode_return_stays_raw_and_final_obs_is_normalized() -> None:
    _, norm, _, _, pairs = _run("Pendulum-v1", 420)
    ended = 0
    for tr, tn in pairs:
        np.testing.assert_array_equal(tn.episode_return, tr.episode_return)
        np.testing.assert_array_equal(tn.truncated, tr.truncated)
        done = tr.truncated
        if done.any():
            ended += 1
            assert not np.allclose(tn.final_obs[done], tn.obs[done])
    assert ended == 2  # the 200-step limit, twice
    tr, tn = pairs[-1]
    np.testing.assert_allclose(tn.final_obs, norm.normalize_obs(tr.final_obs), rtol=1e-6)


def test_training_false_freezes_statistics_and_state_round_trips() -> None:
    _, norm, _, _, _ = _run("MountainCarContinuous-v0", 50)
    sd = norm.state_dict()
    assert all(isinstance(v, np.ndarray) for v in sd.values())
    norm.training = False
    for _ in range(20):
        norm.step(np.ones((3, 1), dtype=np.float32))
    for k, v in norm.state_dict().items():
        if k != "ret":  # the per-copy discounted return keeps running
            np.testing.assert_array_equal(v, sd[k])
    other = NormalizeVec(make_vec("MountainCarContinuous-v0", num_envs=3))
    other.load_state_dict(sd)
    x = np.random.default_rng(0).normal(size=(5, 2))
    np.testing.assert_array_equal(other.normalize_obs(x), norm.normalize_obs(x))
    with pytest.raises(EnvError, match="same environment"):
        NormalizeVec(make_vec("Pendulum-v1", num_envs=3)).load_state_dict(sd)


def test_get_state_includes_statistics_and_resumes() -> None:
    a = NormalizeVec(make_vec("Acrobot-v1", num_envs=2, seed=0))
    a.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        a.step(rng.integers(0, 3, size=2))
    state = a.get_state()
    acts = [rng.integers(0, 3, size=2) for _ in range(40)]
    ref = [a.step(x) for x in acts]
    b = NormalizeVec(make_vec("Acrobot-v1", num_envs=2, seed=5))
    b.set_state(state)
    for r, x in zip(ref, acts):
        g = b.step(x)
        np.testing.assert_array_equal(r.obs, g.obs)
        np.testing.assert_array_equal(r.rew, g.rew)
    assert isinstance(b, VecEnv) and b.unwrapped is b.venv


def test_running_moments_parallel_update_is_exact() -> None:
    rng = np.random.default_rng(3)
    batches = [rng.normal(2.0, 3.0, size=(k, 4)) for k in (1, 7, 64, 3)]
    rm = RunningMoments((4,))
    for b in batches:
        rm.update(b)
    x = np.concatenate(batches)
    np.testing.assert_allclose(rm.mean, x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(rm.var, x.var(0), rtol=1e-12)


def test_bad_hyperparameters() -> None:
    venv = make_vec("Pendulum-v1")
    with pytest.raises(ConfigError, match="gamma"):
        NormalizeVec(venv, gamma=1.5)
    with pytest.raises(ConfigError, match="clip"):
        NormalizeVec(venv, clip=0.0)
