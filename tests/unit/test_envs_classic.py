"""Native vectorized tasks replay Gymnasium's single envs exactly, copy i seeded seed + i."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import policylab.envs  # noqa: F401  (registers policylab/ ids)
from policylab.envs import make_vec
from policylab.envs.classic import NATIVE_ENVS, register_native_envs

N, SEED = 3, 11


def _policy(env_id: str, obs: np.ndarray, rng: np.random.Generator, raw: bool) -> np.ndarray:
    """Copy 0 acts at random (reaches the time limit); the others pump energy (reach the goal).

    ``raw`` actions may leave the action bounds (the env must clip like Gymnasium does).
    """
    n = obs.shape[0]
    if env_id == "Pendulum-v1":
        hi = 3.0 if raw else 2.0
        return rng.uniform(-hi, hi, size=(n, 1)).astype(np.float32)
    if env_id == "MountainCarContinuous-v0":
        mag = rng.uniform(0.3, 1.6 if raw else 1.0, size=n)
        a = np.where(obs[:, 1] >= 0, mag, -mag)
        a[0] = rng.uniform(-1.6 if raw else -1.0, 1.6 if raw else 1.0)
        return a.reshape(n, 1).astype(np.float32)
    if env_id.startswith("CartPole"):
        # copy 0 at random (fails fast); the others balance, so they reach the time limit
        a = (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)
        a[0] = rng.integers(0, 2)
        return a
    vel = obs[:, 1] if env_id == "MountainCar-v0" else obs[:, 5]
    a = np.where(vel >= 0, 2, 0)
    noise = rng.random(n) < 0.2
    a = np.where(noise, rng.integers(0, 3, size=n), a)
    a[0] = rng.integers(0, 3)
    return a.astype(np.int64)


STEPS = {
    "CartPole-v1": 1100,
    "CartPole-v0": 450,
    "Pendulum-v1": 450,
    "MountainCar-v0": 450,
    "MountainCarContinuous-v0": 1100,
    "Acrobot-v1": 1100,
}
ENDS = {"Pendulum-v1": (False, True)}  # (expect a termination, expect a truncation)


def _single_action(a: np.ndarray) -> object:
    return int(a) if a.ndim == 0 else a


@pytest.mark.parametrize("env_id", list(NATIVE_ENVS))
def test_native_gym_vector_api_matches_gymnasium(env_id: str) -> None:
    """gym.make_vec('policylab/..') vs N Gymnasium envs, raw (out-of-range) actions included."""
    venv = gym.make_vec(f"policylab/{env_id}", num_envs=N, vectorization_mode="vector_entry_point")
    envs = [gym.make(env_id) for _ in range(N)]
    obs, _ = venv.reset(seed=SEED)
    for i, e in enumerate(envs):
        o, _ = e.reset(seed=SEED + i)
        np.testing.assert_array_equal(obs[i], o)
    assert obs.dtype == np.float32
    rng = np.random.default_rng(0)
    n_term = n_trunc = 0
    for _ in range(STEPS[env_id]):
        act = _policy(env_id, obs, rng, raw=True)
        obs, rew, term, trunc, info = venv.step(act)
        for i, e in enumerate(envs):
            o, r, te, tr, _ = e.step(_single_action(act[i]))
            done = te or tr
            final = info["final_obs"][i] if done else obs[i]
            np.testing.assert_array_equal(final, o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr
            if done:
                o, _ = e.reset()
                np.testing.assert_array_equal(obs[i], o)
        n_term += int(term.sum())
        n_trunc += int(trunc.sum())
    want_term, want_trunc = ENDS.get(env_id, (True, True))
    assert (n_term > 0) == want_term and n_trunc > 0


@pytest.mark.parametrize("env_id", list(NATIVE_ENVS))
def test_native_through_vecenv_matches_gymnasium(env_id: str) -> None:
    """make_vec(plain id) -> native backend; Transition fields and episode stats vs Gymnasium."""
    venv = make_vec(env_id, num_envs=N, seed=SEED, rescale_actions=False)
    assert venv.backend.kind == "native"
    envs = [gym.make(env_id) for _ in range(N)]
    obs = venv.reset()
    for i, e in enumerate(envs):
        np.testing.assert_array_equal(obs[i], e.reset(seed=SEED + i)[0])
    rng = np.random.default_rng(1)
    ret, length = np.zeros(N), np.zeros(N, dtype=np.int64)
    ended = 0
    for _ in range(STEPS[env_id] // 2 + 300):
        act = _policy(env_id, obs, rng, raw=False)
        t = venv.step(act)
        for i, e in enumerate(envs):
            o, r, te, tr, _ = e.step(_single_action(act[i]))
            np.testing.assert_array_equal(t.final_obs[i], o)
            assert t.rew[i] == np.float32(r) and t.terminated[i] == te and t.truncated[i] == tr
            ret[i] += r
            length[i] += 1
            if te or tr:
                assert t.episode_return[i] == ret[i] and t.episode_length[i] == length[i]
                ret[i], length[i] = 0.0, 0
                ended += 1
                np.testing.assert_array_equal(t.obs[i], e.reset()[0])
            else:
                assert np.isnan(t.episode_return[i]) and t.episode_length[i] == 0
                np.testing.assert_array_equal(t.obs[i], o)
        obs = t.obs
    assert ended > 0
    assert t.rew.dtype == np.float32 and t.episode_length.dtype == np.int64


def test_pendulum_rescaled_actions_match_gymnasium() -> None:
    """Policy actions in [-1, 1] reach Gymnasium's Pendulum as clip(2 a, -2, 2)."""
    venv = make_vec("Pendulum-v1", num_envs=2, seed=5)
    assert venv.single_action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    envs = [gym.make("Pendulum-v1") for _ in range(2)]
    venv.reset()
    for i, e in enumerate(envs):
        e.reset(seed=5 + i)
    rng = np.random.default_rng(2)
    for _ in range(250):
        act = rng.uniform(-1.5, 1.5, size=(2, 1)).astype(np.float32)
        t = venv.step(act)
        for i, e in enumerate(envs):
            o, r, *_ = e.step(np.clip(2 * act[i], -2.0, 2.0).astype(np.float32))
            np.testing.assert_array_equal(t.final_obs[i], o)
            assert t.rew[i] == np.float32(r)
            if t.truncated[i]:
                e.reset()


def test_registration_is_idempotent_and_complete() -> None:
    register_native_envs()
    register_native_envs()
    for env_id, (_, _, max_steps) in NATIVE_ENVS.items():
        spec = gym.spec(f"policylab/{env_id}")
        assert spec.max_episode_steps == max_steps == gym.spec(env_id).max_episode_steps
        single = gym.make(f"policylab/{env_id}")
        assert single.spec.max_episode_steps == max_steps
        single.close()
