"""Image rollouts stored as bytes (:class:`RolloutBuffer` ``obs_dtype=torch.uint8``, NHWC
memory order with ``channels_last``): PPO and A2C train to the same bits as with float32 copies;
``take_rows`` is ``x[idx]``; ``nbytes`` is the formula; one-sentence errors."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos import a2c, ppo
from policylab.data.rollout import Batch, RolloutBuffer, collect, take_rows
from policylab.envs import make_vec
from policylab.errors import ConfigError
from policylab.nn.cnn import CNNActorCritic, MinAtarCNN, NatureCNN, rollout_storage, scaled_input


class Frames(gym.Env):
    """Random uint8 frame stacks (4, 36, 36) — the Nature CNN's smallest input — with a reward
    for the action that matches one pixel, episodes ending at random (terminated) or after 25
    steps (truncated), so final observations differ from the next step's."""

    observation_space = gym.spaces.Box(0, 255, (4, 36, 36), np.uint8)
    action_space = gym.spaces.Discrete(3)

    def _frame(self) -> np.ndarray:
        return self.np_random.integers(0, 256, (4, 36, 36), dtype=np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.obs = 0, self._frame()
        return self.obs, {}

    def step(self, a):
        rew = float(int(a) == int(self.obs[0, 0, 0]) % 3)
        self.t += 1
        self.obs = self._frame()
        return self.obs, rew, bool(self.np_random.random() < 0.05), self.t >= 25, {}


def _float32_storage(monkeypatch, module) -> None:
    """The algorithm's rollouts as before uint8 storage: float32 copies, NCHW."""
    monkeypatch.setattr(module, "rollout_storage", lambda policy, space: {})


def _buffers(monkeypatch) -> list[RolloutBuffer]:
    """Every RolloutBuffer built through ``for_spaces`` from now on."""
    made: list[RolloutBuffer] = []
    real = RolloutBuffer.for_spaces.__func__

    def spy(cls, *args, **kwargs):
        made.append(real(cls, *args, **kwargs))
        return made[-1]

    monkeypatch.setattr(RolloutBuffer, "for_spaces", classmethod(spy))
    return made


def _params(agent) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in agent.policy.state_dict().items()}


def _assert_bit_identical(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), f"{k} differs"


RUNS = [
    # the Nature CNN (NHWC storage and training) on synthetic frames
    ("ppo", Frames, 1024, dict(num_envs=4, num_steps=64, num_minibatches=4, update_epochs=2),
     NatureCNN, True),
    ("a2c", Frames, 320, dict(num_envs=4, num_steps=16), NatureCNN, True),
    # MinAtar's CNN (uint8, NCHW) on a real game
    ("ppo", "MinAtar/Breakout-v1", 1024,
     dict(num_envs=4, num_steps=64, num_minibatches=4, update_epochs=2), MinAtarCNN, False),
]


@pytest.mark.parametrize("algo,env,steps,kw,torso,nhwc", RUNS,
                         ids=["ppo-nature", "a2c-nature", "ppo-minatar"])
def test_training_is_bit_identical_with_uint8_storage(monkeypatch, algo, env, steps, kw, torso,
                                                      nhwc):
    if isinstance(env, str):
        pytest.importorskip("minatar")
    module = {"ppo": ppo, "a2c": a2c}[algo]
    made = _buffers(monkeypatch)
    byte = pl.train(algo, env, total_timesteps=steps, seed=0, **kw)
    assert isinstance(byte.policy.body, torso)
    (buf,) = made
    assert buf.obs.dtype == buf.final_obs.dtype == torch.uint8
    assert buf.obs[0].is_contiguous(memory_format=torch.channels_last) == nhwc
    assert buf.flat().obs.is_contiguous() != nhwc
    with monkeypatch.context() as m:
        _float32_storage(m, module)
        wide = pl.train(algo, env, total_timesteps=steps, seed=0, **kw)
    assert made[1].obs.dtype == torch.float32 and made[1].obs.is_contiguous()
    _assert_bit_identical(_params(byte), _params(wide))
    assert [h["timesteps"] for h in byte.history] == [h["timesteps"] for h in wide.history]
    loss = "pg_loss" if algo == "ppo" else "v_loss"
    assert [h[loss] for h in byte.history] == [h[loss] for h in wide.history]
    # the comparison can tell runs apart: the same seed (same initial parameters) with another
    # learning rate ends elsewhere
    other = pl.train(algo, env, total_timesteps=steps, seed=0, learning_rate=1.234e-3, **kw)
    assert any(not torch.equal(v, _params(other)[k]) for k, v in _params(byte).items())


def test_rollout_storage_only_for_cnn_policies_on_image_spaces():
    atari = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    minatar = gym.spaces.Box(0, 1, (4, 10, 10), np.uint8)
    cube = gym.spaces.Box(0.0, 1.0, (3, 36, 36), np.float32)  # policy='cnn' on a float Box
    act = gym.spaces.Discrete(3)
    assert rollout_storage(CNNActorCritic(atari, act), atari) == {
        "obs_dtype": torch.uint8, "channels_last": True}
    assert rollout_storage(CNNActorCritic(minatar, act), minatar) == {
        "obs_dtype": torch.uint8, "channels_last": False}
    assert rollout_storage(CNNActorCritic(cube, act), cube) == {}
    flat = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert rollout_storage(pl.nn.ActorCritic(flat, act), flat) == {}


def test_collect_stores_the_same_values_in_either_storage():
    """A rollout of one policy into a uint8 NHWC buffer and a float32 one: the same observations,
    final observations, actions, log-probabilities and values."""
    space = Frames.observation_space
    torch.manual_seed(0)
    policy = CNNActorCritic(space, Frames.action_space)
    out = []
    for kw in ({"obs_dtype": torch.uint8, "channels_last": True}, {}):
        buf = RolloutBuffer.for_spaces(32, 3, space, Frames.action_space, **kw)
        venv = make_vec(Frames, num_envs=3, seed=5)
        torch.manual_seed(1)
        collect(venv, buf, venv.reset(), policy.act_logp, policy.value)
        out.append(buf)
    byte, wide = out
    assert byte.terminated.sum() + byte.truncated.sum() > 0  # final_obs differ from obs somewhere
    for name in ("obs", "final_obs"):
        assert torch.equal(getattr(byte, name).float(), getattr(wide, name))
    for name in ("act", "logp", "value", "next_value", "rew", "terminated", "truncated"):
        assert torch.equal(getattr(byte, name), getattr(wide, name)), name


@pytest.mark.parametrize("layout", ["contiguous", "channels_last"])
@pytest.mark.parametrize("dtype", [torch.uint8, torch.float32])
def test_take_rows_is_fancy_indexing(layout, dtype):
    g = torch.Generator().manual_seed(0)
    x = torch.randint(0, 256, (40, 4, 7, 5), generator=g).to(dtype)
    if layout == "channels_last":
        x = x.contiguous(memory_format=torch.channels_last)
    for idx in (torch.randperm(40, generator=g)[:13], torch.tensor([3, 3, 0, 39, 3]),
                torch.tensor([], dtype=torch.long)):
        got = take_rows(x, idx)
        assert got.shape == x[idx].shape and got.dtype == dtype
        assert torch.equal(got, x[idx])
        # the rollout's memory order is kept (a minibatch of an NHWC rollout stays NHWC)
        if layout == "channels_last" and len(idx) > 1:
            assert got.is_contiguous(memory_format=torch.channels_last)
            assert not got.is_contiguous()
        elif len(idx) > 1:
            assert got.is_contiguous()
    assert torch.equal(take_rows(x, slice(None)), x) and torch.equal(take_rows(x, slice(2, 9)),
                                                                      x[2:9])
    v = torch.arange(40.0)
    assert torch.equal(take_rows(v, torch.tensor([5, 1, 1])), v[torch.tensor([5, 1, 1])])


def test_batch_select_matches_indexing_every_field():
    buf = RolloutBuffer(6, 4, (4, 9, 9), (), torch.long, obs_dtype=torch.uint8,
                        channels_last=True)
    g = torch.Generator().manual_seed(3)
    buf.obs.copy_(torch.randint(0, 256, buf.obs.shape, generator=g))
    buf.act.copy_(torch.randint(0, 3, buf.act.shape, generator=g))
    for name in ("logp", "adv", "v_target", "value"):
        getattr(buf, name).copy_(torch.randn(6, 4, generator=g))
    b = buf.flat()
    idx = next(buf.minibatches(10, torch.Generator().manual_seed(1)))
    sel = b.select(idx)
    assert isinstance(sel, Batch)
    for got, full in zip(sel, b, strict=True):
        assert torch.equal(got, full[idx])


def test_scaled_input_same_bits_for_bytes_and_their_float_copy():
    g = torch.Generator().manual_seed(0)
    x = torch.randint(0, 256, (5, 4, 12, 11), dtype=torch.uint8, generator=g)
    ref = x.float() * (1 / 255)
    for src in (x, x.float(), x.contiguous(memory_format=torch.channels_last),
                x.float().contiguous(memory_format=torch.channels_last)):
        for nhwc in (False, True):
            y = scaled_input(src, 1 / 255, torch.float32, nhwc)
            assert torch.equal(y, ref) and y.dtype == torch.float32
            fmt = torch.channels_last if nhwc else torch.contiguous_format
            assert y.is_contiguous(memory_format=fmt)


def _formula(T: int, N: int, obs_shape, obs_bytes: int, act_shape=(), act_bytes: int = 8) -> int:
    return (2 * T * N * math.prod(obs_shape) * obs_bytes + T * N * math.prod(act_shape) * act_bytes
            + 8 * T * N * 4)


@pytest.mark.parametrize("channels_last", [False, True])
def test_nbytes_is_the_formula_and_uint8_a_quarter(channels_last):
    T, N, shape = 16, 3, (4, 21, 21)
    byte = RolloutBuffer(T, N, shape, (), torch.long, obs_dtype=torch.uint8,
                         channels_last=channels_last)
    wide = RolloutBuffer(T, N, shape, (), torch.long)
    assert byte.nbytes == _formula(T, N, shape, 1)
    assert wide.nbytes == _formula(T, N, shape, 4)
    for name in ("obs", "final_obs"):
        b, w = getattr(byte, name), getattr(wide, name)
        # what the tensor holds is all its storage holds (the NHWC view allocates no more)
        assert b.untyped_storage().nbytes() == b.numel() * b.element_size() == T * N * 4 * 21 * 21
        assert 4 * b.untyped_storage().nbytes() == w.untyped_storage().nbytes()
    box = RolloutBuffer(T, N, (5,), (2,))
    assert box.nbytes == _formula(T, N, (5,), 4, (2,), 4)
    # the Atari rollout of the zoo / CleanRL settings: 8 envs × 128 steps of (4, 84, 84)
    assert _formula(128, 8, (4, 84, 84), 1) == 57_843_712  # 57.8 MB; float32: 231.3 MB
    assert _formula(128, 8, (4, 84, 84), 4) == 231_251_968


@pytest.mark.parametrize("shape", [(4,), (10, 10), (2, 3, 4, 5)])
def test_channels_last_needs_chw_one_sentence(shape):
    with pytest.raises(ConfigError, match=r"channels_last storage needs \(C, H, W\) "
                                          r"observations") as e:
        RolloutBuffer(4, 2, shape, (), torch.long, obs_dtype=torch.uint8, channels_last=True)
    msg = str(e.value)
    assert "\n" not in msg and msg.endswith("pass channels_last=False.")
    assert f"got shape {tuple(shape)}" in msg
    space = gym.spaces.Box(0, 255, shape, np.uint8)
    with pytest.raises(ConfigError, match="channels_last storage needs"):
        RolloutBuffer.for_spaces(4, 2, space, gym.spaces.Discrete(2), channels_last=True)


@pytest.mark.parametrize("kw", [{"obs_dtype": torch.uint8, "channels_last": True}, {}],
                         ids=["uint8-nhwc", "float32"])
def test_next_values_reused_from_the_next_step_equal_the_full_pass(kw):
    """The rollout's V(final_obs) taken from the next step's V(s_{t+1}) where the episode goes
    on, a value pass only for the rows that ended one and the last step, against the definition
    (one pass over every final observation): the same values up to rounding, the same
    everything else; and the rows that ended an episode do not take the next step's value."""
    space = Frames.observation_space
    torch.manual_seed(0)
    policy = CNNActorCritic(space, Frames.action_space)
    out = []
    for full in (False, True):
        buf = RolloutBuffer.for_spaces(40, 3, space, Frames.action_space, **kw)
        venv = make_vec(Frames, num_envs=3, seed=5)
        torch.manual_seed(1)
        collect(venv, buf, venv.reset(), policy.act_logp, policy.value, full_next_pass=full)
        out.append(buf)
    fast, ref = out
    ended = (ref.terminated + ref.truncated) > 0
    assert ended.sum() >= 3 and (~ended[:-1]).sum() > 0
    for name in ("obs", "final_obs", "act", "logp", "value", "rew", "terminated", "truncated"):
        assert torch.equal(getattr(fast, name), getattr(ref, name)), name
    torch.testing.assert_close(fast.next_value, ref.next_value, rtol=1e-5, atol=1e-6)
    # where an episode went on, next_value[t] is the next step's value itself
    assert torch.equal(fast.next_value[:-1][~ended[:-1]], fast.value[1:][~ended[:-1]])
    # where it ended, the next step acted on a reset observation: its value is not V(final_obs)
    assert not torch.allclose(ref.value[1:][ended[:-1]], ref.next_value[:-1][ended[:-1]])


def test_next_values_are_not_reused_from_an_act_fn_of_another_object():
    """A behaviour ``act_fn`` that is not the critic's (Off-PAC's returns zeros as values) gets
    the full pass: ``next_value`` is V(final_obs), not the zeros."""
    space = Frames.observation_space
    torch.manual_seed(0)
    policy = CNNActorCritic(space, Frames.action_space)

    def behaviour(obs):
        a, logp, v = policy.act_logp(obs)
        return a, logp, torch.zeros_like(v)

    bufs = []
    for fn, full in ((behaviour, False), (policy.act_logp, True)):
        buf = RolloutBuffer.for_spaces(8, 2, space, Frames.action_space)
        venv = make_vec(Frames, num_envs=2, seed=3)
        torch.manual_seed(1)
        collect(venv, buf, venv.reset(), fn, policy.value, full_next_pass=full)
        bufs.append(buf)
    assert torch.equal(bufs[0].value, torch.zeros_like(bufs[0].value))
    assert torch.equal(bufs[0].next_value, bufs[1].next_value)
    assert bufs[0].next_value.abs().sum() > 0
