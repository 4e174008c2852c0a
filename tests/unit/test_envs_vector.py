"""VecEnv: same-step autoreset for every backend, actions, NaN checks, exact save/restore."""

from __future__ import annotations

import io
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from policylab.envs import Transition, VecEnv, make_vec
from policylab.errors import EnvError


def _cartpole_action(obs: np.ndarray, rng: np.random.Generator, t: int) -> np.ndarray:
    """Random for the first 400 steps (short episodes), then a balancing controller (time limit)."""
    if t < 400:
        return rng.integers(0, 2, size=obs.shape[0])
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


def test_cartpole_many_copies_episode_stats() -> None:
    venv = make_vec("CartPole-v1", num_envs=6, seed=0)
    obs = venv.reset()
    rng = np.random.default_rng(1)
    ret = np.zeros(6)
    n_done = 0
    for t in range(300):
        tr = venv.step(_cartpole_action(obs, rng, t))
        ret += tr.rew
        done = tr.terminated | tr.truncated
        np.testing.assert_array_equal(tr.episode_return[done], ret[done])
        np.testing.assert_array_equal(tr.episode_length[done], ret[done].astype(np.int64))
        assert np.isnan(tr.episode_return[~done]).all() and (tr.episode_length[~done] == 0).all()
        np.testing.assert_array_equal(tr.obs[~done], tr.final_obs[~done])
        assert (np.abs(tr.obs[done]) <= 0.05).all()  # fresh reset states
        fo = tr.final_obs[tr.terminated]  # a terminal s_{t+1} is outside the thresholds
        assert ((np.abs(fo[:, 0]) > 2.4) | (np.abs(fo[:, 2]) > 12 * 2 * np.pi / 360)).all()
        ret[done] = 0.0
        n_done += int(done.sum())
        obs = tr.obs
    assert n_done > 20


class _Recorder(gym.Env):
    """Box(low=[0, -3], high=[1, 5]) actions; the observation echoes the last action."""

    def __init__(self, horizon: int = 4) -> None:
        self.action_space = spaces.Box(
            np.array([0.0, -3.0], np.float32), np.array([1.0, 5.0], np.float32)
        )
        self.observation_space = spaces.Box(-10.0, 10.0, (2,), np.float32)
        self.horizon, self.t = horizon, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.full(2, -1.0, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.asarray(action, dtype=np.float32)
        return obs, float(self.t), self.t >= self.horizon, False, {}


def test_sync_factory_same_step_autoreset_and_rescaling() -> None:
    venv = make_vec(lambda: _Recorder(horizon=3), num_envs=2, seed=0)
    assert venv.env_id is None and venv.backend.kind == "sync" and venv.get_state() is None
    assert venv.single_action_space == spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert venv.raw_action_space == _Recorder().action_space
    venv.reset()
    t = venv.step(np.array([[-1.0, -1.0], [1.0, 1.0]]))
    np.testing.assert_allclose(t.final_obs, [[0.0, -3.0], [1.0, 5.0]])
    t = venv.step(np.array([[0.0, 0.0], [7.0, -9.0]]))  # centre; out of range is clipped
    np.testing.assert_allclose(t.final_obs, [[0.5, 1.0], [1.0, -3.0]])
    t = venv.step(np.array([[0.5, 0.5], [0.5, 0.5]]))
    assert t.terminated.all()
    np.testing.assert_allclose(t.final_obs, [[0.75, 3.0], [0.75, 3.0]])  # true s_{t+1}
    np.testing.assert_array_equal(t.obs, -np.ones((2, 2)))  # reset obs, same step
    np.testing.assert_array_equal(t.episode_return, [6.0, 6.0])
    np.testing.assert_array_equal(t.episode_length, [3, 3])
    assert isinstance(t, Transition) and t.rew.dtype == np.float32


def test_no_rescale_still_clips_and_checks_shapes() -> None:
    venv = make_vec(lambda: _Recorder(), num_envs=2, rescale_actions=False)
    assert venv.single_action_space == venv.raw_action_space
    venv.reset()
    t = venv.step(np.array([[0.5, 9.0], [-2.0, 2.0]]))
    np.testing.assert_allclose(t.final_obs, [[0.5, 5.0], [0.0, 2.0]])
    with pytest.raises(EnvError, match="shape"):
        venv.step(np.zeros((3, 2)))


def test_discrete_actions_validated() -> None:
    venv = make_vec("CartPole-v1", num_envs=3, seed=0)
    venv.reset()
    venv.step([0, 1, 1])
    venv.step(np.array([[1], [0], [1]], dtype=np.int32))
    with pytest.raises(EnvError, match="copy 1 is outside"):
        venv.step(np.array([0, 2, 1]))
    with pytest.raises(EnvError, match="integer actions"):
        venv.step(np.array([0.5, 1.0, 0.0]))


def test_step_before_reset_is_an_error() -> None:
    with pytest.raises(EnvError, match="reset"):
        make_vec("Pendulum-v1", 2).step(np.zeros((2, 1)))


class _NaNEnv(gym.Env):
    """Emits a NaN (reward or observation) at step ``at`` when ``bad`` is True."""

    def __init__(self, bad: bool, what: str, at: int = 3) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.bad, self.what, self.at, self.t = bad, what, at, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        nan = self.bad and self.t == self.at
        obs = np.array([np.nan if nan and self.what == "obs" else 0.0, 0.0], dtype=np.float32)
        rew = np.nan if nan and self.what == "reward" else 1.0
        return obs, rew, False, False, {}


@pytest.mark.parametrize("what", ["reward", "obs"])
def test_nan_is_reported_with_step_and_copy(what: str) -> None:
    made = iter(range(4))
    venv = make_vec(lambda: _NaNEnv(next(made) == 2, what), num_envs=4)
    venv.reset()
    venv.step(np.zeros(4, dtype=np.int64))
    venv.step(np.zeros(4, dtype=np.int64))
    label = "reward" if what == "reward" else "observation"
    with pytest.raises(EnvError, match=f"environment copy 2 returned a NaN {label} at step 3"):
        venv.step(np.zeros(4, dtype=np.int64))


def _roundtrip(state: dict) -> dict:
    """Save like a checkpoint (npz for arrays, JSON for the 'json' entry) and load back."""
    arrays = {k: v for k, v in state.items() if k != "json"}
    assert all(isinstance(v, np.ndarray) for v in arrays.values())
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as z:
        loaded = {k: z[k] for k in z.files}
    loaded["json"] = json.loads(json.dumps(state["json"]))
    return loaded


def _actions(venv: VecEnv, rng: np.random.Generator) -> np.ndarray:
    space = venv.single_action_space
    if isinstance(space, spaces.Discrete):
        return rng.integers(0, space.n, size=venv.num_envs)
    return rng.uniform(-1, 1, size=(venv.num_envs, *space.shape)).astype(np.float32)


@pytest.mark.parametrize(
    "env_id",
    ["Pendulum-v1", "MountainCar-v0", "MountainCarContinuous-v0", "Acrobot-v1", "CartPole-v1"],
)
def test_get_state_set_state_resumes_identically(env_id: str) -> None:
    n, rng = 4, np.random.default_rng(0)
    a = make_vec(env_id, num_envs=n, seed=1)
    a.reset()
    for _ in range(950 if env_id == "MountainCarContinuous-v0" else 230):  # past a time limit
        a.step(_actions(a, rng))
    state = _roundtrip(a.get_state())
    acts = [_actions(a, rng) for _ in range(300)]  # crosses resets: RNG states matter
    ref = [a.step(x) for x in acts]
    b = make_vec(env_id, num_envs=n, seed=999)
    b.reset()
    obs = b.set_state(state)
    np.testing.assert_array_equal(obs, state["obs"])
    got = [b.step(x) for x in acts]
    ended = 0
    for r, g in zip(ref, got):
        for field in Transition._fields:
            np.testing.assert_array_equal(getattr(r, field), getattr(g, field), err_msg=field)
        ended += int((r.terminated | r.truncated).sum())
    assert ended > 0


def test_set_state_rejects_a_mismatched_env() -> None:
    a = make_vec("Pendulum-v1", num_envs=2, seed=0)
    a.reset()
    state = a.get_state()
    b = make_vec("Pendulum-v1", num_envs=3, seed=0)
    with pytest.raises(EnvError, match="same id and num_envs"):
        b.set_state(state)
    c = make_vec("Acrobot-v1", num_envs=2, seed=0)
    with pytest.raises(EnvError, match="is for 'Pendulum-v1'"):
        c.set_state(state)
    with pytest.raises(EnvError, match="json"):
        a.set_state({k: v for k, v in state.items() if k != "json"})


def test_reset_seed_semantics() -> None:
    a = make_vec("Acrobot-v1", num_envs=3, seed=4)
    first = a.reset()
    np.testing.assert_array_equal(first, make_vec("Acrobot-v1", 3).reset(seed=4))
    np.testing.assert_array_equal(first[1], make_vec("Acrobot-v1", 1).reset(seed=5)[0])
    assert not np.array_equal(a.reset(), first)  # later resets continue the streams
    np.testing.assert_array_equal(a.reset(seed=4), first)


def test_discrete_observations_are_one_hot() -> None:
    venv = make_vec("FrozenLake-v1", num_envs=2, seed=0)
    assert venv.single_observation_space == spaces.Box(0.0, 1.0, (16,), np.float32)
    obs = venv.reset()
    assert obs.shape == (2, 16) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs.argmax(1), [0, 0])
    for _ in range(20):
        t = venv.step(np.array([1, 2]))
        assert (t.obs.sum(1) == 1).all() and (t.final_obs.sum(1) == 1).all()


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCarContinuous-v0", "Acrobot-v1"])
def test_subset_continues_the_chosen_copies_exactly(env_id: str) -> None:
    """A subset VecEnv steps copies idx exactly as the full env would (resets included)."""
    n, idx = 6, np.array([1, 4, 5])
    full, twin = make_vec(env_id, num_envs=n, seed=3), make_vec(env_id, num_envs=n, seed=3)
    full.reset()
    twin.reset()
    rng = np.random.default_rng(0)

    def actions(m: int) -> np.ndarray:
        space = full.single_action_space
        if isinstance(space, spaces.Discrete):
            return rng.integers(0, int(space.n), size=m)
        return rng.uniform(-1, 1, size=(m, *space.shape)).astype(np.float32)

    for _ in range(7):  # some history before the split
        a = actions(n)
        full.step(a)
        twin.step(a)
    sub = twin.subset(idx)
    assert sub is not None and sub.num_envs == 3
    ends = 0
    for _ in range(1100):  # past a time limit of each env (MountainCarContinuous: 999)
        a = actions(n)
        tf, ts = full.step(a), sub.step(a[idx])
        for name in ("obs", "rew", "terminated", "truncated", "final_obs"):
            np.testing.assert_array_equal(getattr(tf, name)[idx], getattr(ts, name))
        np.testing.assert_array_equal(tf.episode_length[idx], ts.episode_length)
        ends += int(ts.episode_length.astype(bool).sum())
    assert ends > 0


def test_subset_of_a_sync_env_is_none() -> None:
    venv = make_vec(lambda: gym.make("CartPole-v1"), num_envs=3, seed=0)
    venv.reset()
    assert venv.subset(np.array([0, 2])) is None
