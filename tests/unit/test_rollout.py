"""policylab.data.rollout: collect with a fake vector env, flat views, minibatch coverage."""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np
import pytest
import torch

from policylab.data import Batch, RolloutBuffer, collect, gae, minibatches
from policylab.errors import ConfigError
from policylab.nn import ActorCritic


class FakeTransition(NamedTuple):
    obs: np.ndarray
    rew: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    final_obs: np.ndarray
    episode_return: np.ndarray
    episode_length: np.ndarray


class CounterVecEnv:
    """N copies; obs_i = [i, steps so far in the episode] (float64, like real envs).

    Env i ends its episode after ``lengths[i]`` steps: terminated for even i, truncated for
    odd i, then autoresets (``obs`` shows the reset state, ``final_obs`` the true last one).
    Reward = the action + 1, so the stored actions can be checked against the rewards.
    """

    def __init__(self, lengths: list[int]) -> None:
        self.num_envs = len(lengths)
        self.lengths = np.array(lengths)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.ret = np.zeros(self.num_envs)
        self.actions: list[np.ndarray] = []

    def _obs(self) -> np.ndarray:
        return np.stack([np.arange(self.num_envs), self.steps], axis=1).astype(np.float64)

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.steps[:] = 0
        return self._obs()

    def step(self, actions: np.ndarray) -> FakeTransition:
        assert isinstance(actions, np.ndarray) and actions.shape == (self.num_envs,)
        self.actions.append(actions.copy())
        rew = (actions + 1).astype(np.float32)
        self.steps += 1
        self.ret += rew
        final_obs = self._obs()
        done = self.steps >= self.lengths
        even = np.arange(self.num_envs) % 2 == 0
        ep_ret = np.where(done, self.ret, np.nan)
        ep_len = np.where(done, self.steps, 0)
        self.steps[done] = 0
        self.ret[done] = 0.0
        return FakeTransition(
            self._obs(), rew, done & even, done & ~even, final_obs, ep_ret, ep_len
        )


def value_of(obs: torch.Tensor) -> torch.Tensor:
    """A value function that tells reset observations (step 0) from final ones."""
    return 100.0 * obs[..., 1] + obs[..., 0]


def act_fn(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    assert obs.dtype == torch.float32 and obs.shape == (3, 2)
    action = obs[:, 1].long() % 2  # (N,) long
    return action, -obs[:, 1], value_of(obs)


def test_collect_fills_buffer_and_bootstraps_from_final_obs() -> None:
    T, N = 7, 3
    venv = CounterVecEnv([2, 3, 4])
    buf = RolloutBuffer(T, N, obs_shape=(2,), act_shape=(), act_dtype=torch.long)
    calls: list[tuple[int, ...]] = []

    def value_fn(obs: torch.Tensor) -> torch.Tensor:
        calls.append(tuple(obs.shape))
        return value_of(obs)

    seen: list[FakeTransition] = []
    obs = collect(venv, buf, venv.reset(), act_fn, value_fn, on_transition=seen.append)

    assert calls == [(T * N, 2)]  # one batched call
    assert len(seen) == T
    # obs: the counter before each step; episode of env i restarts after lengths[i] steps
    steps = torch.tensor([[t % L for L in (2, 3, 4)] for t in range(T)], dtype=torch.float32)
    torch.testing.assert_close(buf.obs[..., 1], steps)
    torch.testing.assert_close(buf.obs[..., 0], torch.arange(N).float().expand(T, N))
    torch.testing.assert_close(buf.final_obs[..., 1], steps + 1)
    assert buf.act.dtype == torch.long
    torch.testing.assert_close(buf.act, steps.long() % 2)
    torch.testing.assert_close(buf.rew, buf.act.float() + 1)
    torch.testing.assert_close(buf.logp, -steps)
    torch.testing.assert_close(buf.value, value_of(buf.obs))
    # V(final_obs), not V of the reset observation: 100·(steps + 1) + i
    torch.testing.assert_close(buf.next_value, value_of(buf.final_obs))
    done = (steps + 1) == torch.tensor([2.0, 3.0, 4.0])
    even = torch.tensor([True, False, True])
    torch.testing.assert_close(buf.terminated, (done & even).float())
    torch.testing.assert_close(buf.truncated, (done & ~even).float())
    assert buf.terminated.dtype == torch.float32
    # the returned obs continues the episode
    np.testing.assert_array_equal(obs, [[0, T % 2], [1, T % 3], [2, T % 4]])
    np.testing.assert_array_equal(np.stack(venv.actions), buf.act.numpy())

    # GAE from the buffer equals GAE of its tensors
    buf.compute_gae(gamma=0.9, gae_lambda=0.8)
    adv, v_target = gae(buf.rew, buf.value, buf.next_value, buf.terminated, buf.truncated, 0.9, 0.8)
    torch.testing.assert_close(buf.adv, adv)
    torch.testing.assert_close(buf.v_target, v_target)

    # a second collect continues from the returned obs
    collect(venv, buf, obs, act_fn, value_fn)
    torch.testing.assert_close(buf.obs[0], torch.as_tensor(obs, dtype=torch.float32))


def test_collect_without_value_fn_gives_zero_next_values() -> None:
    venv = CounterVecEnv([2, 2, 2])
    buf = RolloutBuffer(4, 3, (2,), (), torch.long)
    buf.next_value.fill_(5.0)

    def act_no_value(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, None]:
        return torch.zeros(3, dtype=torch.long), torch.zeros(3), None

    buf.value.fill_(5.0)
    collect(venv, buf, venv.reset(), act_no_value)
    assert torch.count_nonzero(buf.next_value) == 0
    assert torch.count_nonzero(buf.value) == 0


def test_flat_and_select() -> None:
    T, N = 3, 2
    buf = RolloutBuffer(T, N, obs_shape=(4,), act_shape=(2,))
    buf.obs.copy_(torch.arange(T * N * 4, dtype=torch.float32).reshape(T, N, 4))
    buf.adv.copy_(torch.arange(T * N, dtype=torch.float32).reshape(T, N))
    b = buf.flat()
    assert isinstance(b, Batch)
    assert b.obs.shape == (T * N, 4) and b.act.shape == (T * N, 2) and b.adv.shape == (T * N,)
    torch.testing.assert_close(b.obs[1 * N + 1], buf.obs[1, 1])  # row t*N + i
    assert b.obs.data_ptr() == buf.obs.data_ptr()  # a view, no copy
    sub = b.select(torch.tensor([5, 0]))
    torch.testing.assert_close(sub.adv, torch.tensor([5.0, 0.0]))
    assert sub.obs.shape == (2, 4)


@pytest.mark.parametrize("n, batch_size", [(12, 4), (10, 4), (5, 5), (3, 10)])
def test_minibatches_cover_every_index_once(n: int, batch_size: int) -> None:
    g = torch.Generator().manual_seed(0)
    parts = list(minibatches(n, batch_size, g))
    sizes = [len(p) for p in parts]
    assert sizes[:-1] == [batch_size] * (len(parts) - 1) and sum(sizes) == n
    torch.testing.assert_close(torch.cat(parts).sort().values, torch.arange(n))
    # same generator seed → same order; a random order, not arange
    again = torch.cat(list(minibatches(n, batch_size, torch.Generator().manual_seed(0))))
    torch.testing.assert_close(again, torch.cat(parts))


def test_buffer_minibatches_and_bad_size() -> None:
    buf = RolloutBuffer(4, 3, (1,), ())
    idx = torch.cat(list(buf.minibatches(5, torch.Generator().manual_seed(1))))
    torch.testing.assert_close(idx.sort().values, torch.arange(12))
    assert not torch.equal(idx, torch.arange(12))
    with pytest.raises(ConfigError, match="batch_size"):
        list(minibatches(4, 0))


OBS_SPACE = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)


def test_for_spaces() -> None:
    buf = RolloutBuffer.for_spaces(5, 3, OBS_SPACE, gym.spaces.Discrete(2))
    assert buf.act.dtype == torch.long and buf.act.shape == (5, 3)
    buf = RolloutBuffer.for_spaces(5, 3, OBS_SPACE, gym.spaces.Box(-1.0, 1.0, shape=(4,)))
    assert buf.act.dtype == torch.float32 and buf.act.shape == (5, 3, 4)
    assert buf.obs.shape == buf.final_obs.shape == (5, 3, 2)


@pytest.mark.parametrize("act_name", ["act_value", "act_logp"])
def test_actor_critic_rollout(act_name: str) -> None:
    """act_value gives V per step; act_logp gives none, and collect fills V(s_t) and
    V(s_{t+1}) in one batched call — the same buffer either way."""
    torch.manual_seed(0)
    space = gym.spaces.Discrete(2)
    buf = RolloutBuffer.for_spaces(5, 3, OBS_SPACE, space)
    ac = ActorCritic(OBS_SPACE, space, hidden=(8,))
    venv = CounterVecEnv([2, 3, 4])
    collect(venv, buf, venv.reset(), getattr(ac, act_name), ac.value)
    torch.testing.assert_close(buf.logp, ac.dist(buf.obs).log_prob(buf.act), rtol=1e-5,
                               atol=1e-5)
    torch.testing.assert_close(buf.value, ac.value(buf.obs).detach())
    torch.testing.assert_close(buf.next_value, ac.value(buf.final_obs).detach())
    assert buf.value.abs().sum() > 0
