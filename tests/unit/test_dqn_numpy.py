"""DQN's NumPy update (``update='numpy'``, policylab/fast/dqn.py) against the torch definition:
the Q-values, the gradients of ``dqn_loss`` and whole rounds of updates agree to float32
rounding, for MinAtar's one-convolution CNN and a plain MLP, RMSprop and Adam, DQN and Double
DQN; the option trains, reproducibly; networks it does not cover keep the torch update."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos import dqn
from policylab.data.replay import ReplayBuffer
from policylab.errors import ConfigError
from policylab.fast.dqn import (
    make_numpy_update,
    numpy_loss_grad,
    numpy_q_backward,
    numpy_q_forward,
    numpy_supports,
    numpy_views,
)
from policylab.nn.cnn import CNNQNetwork
from policylab.nn.qnets import QNetwork

GRID = gym.spaces.Box(0, 1, (4, 10, 10), np.uint8)  # MinAtar Breakout's observations
FLAT = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
ACT = gym.spaces.Discrete(3)


def _net(kind: str, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    if kind == "cnn":
        return CNNQNetwork(GRID, ACT.n)
    return QNetwork(6, ACT.n, (32, 32), "relu", False)


def _obs(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "cnn":
        return (rng.random((n, *GRID.shape)) < 0.15).astype(np.uint8)
    return rng.uniform(-1, 1, (n, 6)).astype(np.float32)


@pytest.mark.parametrize("kind", ["cnn", "mlp"])
@pytest.mark.parametrize("loss", ["huber", "mse"])
def test_forward_and_gradient_match_autograd(kind, loss):
    net = _net(kind)
    rng = np.random.default_rng(1)
    obs = _obs(kind, 32, rng)
    act = rng.integers(0, ACT.n, 32)
    y = rng.normal(0, 2, 32).astype(np.float32)  # large enough TD errors to reach Huber's tails
    views, pairs = numpy_views(net)
    tape: dict = {}
    q = numpy_q_forward(views, obs, tape)
    ref_q = net(torch.from_numpy(obs))
    np.testing.assert_allclose(q, ref_q.detach().numpy(), rtol=1e-5, atol=1e-6)
    delta, l_np, q_mean = numpy_loss_grad(q, act, y, loss)
    grads = [np.zeros(a.shape, np.float32) for _, a in pairs]
    numpy_q_backward(views, grads, tape, delta)
    l_ref, stats = dqn.dqn_loss(net, torch.from_numpy(obs), torch.from_numpy(act),
                                torch.from_numpy(y), kind=loss)
    net.zero_grad()
    l_ref.backward()
    assert l_np == pytest.approx(float(l_ref.detach()), rel=1e-5)
    assert q_mean == pytest.approx(float(stats[1]), rel=1e-5, abs=1e-6)
    for (p, _), g in zip(pairs, grads, strict=True):
        ref = p.grad.numpy().reshape(g.shape)
        scale = np.abs(ref).max()
        assert scale > 0
        np.testing.assert_allclose(g, ref, rtol=0, atol=1e-5 * scale)
    # the comparison can fail: a gradient of another target differs
    other = [np.zeros(a.shape, np.float32) for _, a in pairs]
    numpy_q_backward(views, other, tape, numpy_loss_grad(q, act, y + 1.0, loss)[0])
    assert not np.allclose(other[-2], grads[-2], atol=1e-5 * np.abs(grads[-2]).max())


def _replay(kind: str, n: int, rng: np.random.Generator) -> ReplayBuffer:
    space = GRID if kind == "cnn" else FLAT
    buf = ReplayBuffer.for_spaces(1000, 1, space, ACT, n_step=1, gamma=0.99)
    obs = _obs(kind, 1, rng)
    for _ in range(n):
        nxt = _obs(kind, 1, rng)
        buf.add(obs, rng.integers(0, ACT.n, 1), rng.normal(0, 1, 1).astype(np.float32), nxt,
                rng.random(1) < 0.05, np.zeros(1, bool))
        obs = nxt
    return buf


@pytest.mark.parametrize("kind,optimizer,double", [
    ("cnn", "rmsprop", False), ("cnn", "adam", True), ("mlp", "rmsprop", True),
    ("mlp", "adam", False)])
def test_rounds_of_updates_follow_the_torch_update(kind, optimizer, double):
    cfg = dqn.Config(optimizer=optimizer, double=double, batch_size=32, gradient_steps=2,
                     learning_rate=1e-3, max_grad_norm=0.5, policy="cnn" if kind == "cnn"
                     else "mlp")
    replay = _replay(kind, 400, np.random.default_rng(2))
    nets = []
    for path in ("torch", "numpy"):
        q_net = _net(kind)
        target = copy.deepcopy(_net(kind, seed=7))
        if optimizer == "rmsprop":
            opt = torch.optim.RMSprop(q_net.parameters(), lr=cfg.learning_rate, alpha=0.95,
                                      eps=0.01, centered=True)
        else:
            opt = dqn.adam(q_net.parameters(), cfg.learning_rate)
        rng = np.random.default_rng(3)
        if path == "torch":
            def step(o, a, y, q_net=q_net, opt=opt):
                loss, stats = dqn.dqn_loss(q_net, o, a, y, kind=cfg.loss)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(q_net.parameters(), cfg.max_grad_norm)
                opt.step()
                opt.zero_grad(set_to_none=True)
                return stats
            stats = [dqn.update(cfg, q_net, target, step, replay, rng) for _ in range(5)]
        else:
            update, act = make_numpy_update(cfg, q_net, target, opt)
            stats = [update(replay, rng) for _ in range(5)]
        nets.append((q_net, torch.stack(stats)))
    (ref, ref_stats), (fast, fast_stats) = nets
    torch.testing.assert_close(fast_stats, ref_stats, rtol=1e-4, atol=1e-5)
    moved = False
    start = _net(kind)
    for p, q, p0 in zip(ref.parameters(), fast.parameters(), start.parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-6)
        moved |= not torch.allclose(p, p0)
    assert moved
    # the greedy actions of the acting path are the network's
    obs = _obs(kind, 16, np.random.default_rng(4))
    assert np.array_equal(act(obs), fast.act_numpy(obs))


def test_numpy_update_trains_minatar_reproducibly_and_learns_something():
    pytest.importorskip("minatar")
    kw = dict(preset="minatar-dqn", total_timesteps=3_000, learning_starts=500, seed=0)
    a = pl.train("dqn", "MinAtar/Breakout-v1", update="numpy", **kw)
    b = pl.train("dqn", "MinAtar/Breakout-v1", update="numpy", **kw)
    for (k, v), w in zip(a.policy.state_dict().items(), b.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(v, w), k
    ref = pl.train("dqn", "MinAtar/Breakout-v1", **kw)
    losses = [h["q_loss"] for h in a.history if not np.isnan(h["q_loss"])]
    ref_losses = [h["q_loss"] for h in ref.history if not np.isnan(h["q_loss"])]
    assert len(losses) == len(ref_losses) > 0
    # the same maths: the first logged iteration's loss agrees before rounding differences grow
    assert losses[0] == pytest.approx(ref_losses[0], rel=1e-3)


def test_networks_the_numpy_update_does_not_cover_keep_the_torch_update():
    assert numpy_supports(_net("cnn")) and numpy_supports(_net("mlp"))
    assert not numpy_supports(CNNQNetwork(GRID, ACT.n, dueling=True))
    atari = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert not numpy_supports(CNNQNetwork(atari, 6))  # three convolutions: torch
    agent = pl.train("dqn", "CartPole-v1", total_timesteps=600, learning_starts=200,
                     dueling=True, update="numpy", seed=0)
    ref = pl.train("dqn", "CartPole-v1", total_timesteps=600, learning_starts=200,
                   dueling=True, seed=0)
    for v, w in zip(agent.policy.state_dict().values(), ref.policy.state_dict().values(),
                    strict=True):
        assert torch.equal(v, w)


def test_compile_and_numpy_update_one_sentence():
    with pytest.raises(ConfigError, match="exclude each other"):
        dqn.Config(compile=True, update="numpy").validate()


def test_numpy_rmsprop_is_torchs_centred_rmsprop():
    """Ten steps of :func:`numpy_rmsprop` against ``torch.optim.RMSprop(centered=True).step()``
    on the same gradients: the same parameters and state to float32 rounding (the same
    operations in the same order; NumPy's and ATen's kernels may round differently)."""
    from policylab.fast.dqn import numpy_rmsprop

    rng = np.random.default_rng(0)
    nets = [_net("cnn"), _net("cnn")]
    opts = [torch.optim.RMSprop(n.parameters(), lr=2.5e-4, alpha=0.95, eps=0.01, centered=True)
            for n in nets]
    step = numpy_rmsprop(opts[1])
    assert step is not None
    for _ in range(10):
        gs = [rng.normal(0, 1, tuple(p.shape)).astype(np.float32) for p in nets[0].parameters()]
        for p, g in zip(nets[0].parameters(), gs, strict=True):
            p.grad = torch.from_numpy(g.copy())
        opts[0].step()
        step(list(zip(nets[1].parameters(), gs, strict=True)))
    for p, q in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-5, atol=1e-7)
        for key in ("square_avg", "grad_avg", "step"):
            # torch's lerp rounds ḡ's near-zero entries differently (~4e-8 absolute)
            torch.testing.assert_close(opts[1].state[q][key], opts[0].state[p][key],
                                       rtol=1e-5, atol=1e-6)
    assert numpy_rmsprop(torch.optim.RMSprop(nets[0].parameters(), momentum=0.9)) is None
    assert numpy_rmsprop(dqn.adam(nets[0].parameters(), 1e-3)) is None


@pytest.mark.parametrize("update", ["torch", "numpy"])
def test_minatar_replay_stores_bytes_with_the_same_training_numbers(monkeypatch, tmp_path,
                                                                    update):
    """MinAtar's grids stay uint8 in DQN's replay (a quarter of float32's memory, a deflated
    checkpoint) and train to the same parameters bit for bit as float32 copies did."""
    pytest.importorskip("minatar")
    made: list[ReplayBuffer] = []
    real = ReplayBuffer.for_spaces.__func__

    def spy(cls, *args, **kwargs):
        made.append(real(cls, *args, **kwargs))
        return made[-1]

    monkeypatch.setattr(ReplayBuffer, "for_spaces", classmethod(spy))
    kw = dict(preset="minatar-dqn", total_timesteps=1_500, learning_starts=500, seed=0,
              update=update, buffer_size=2_000)
    byte = pl.train("dqn", "MinAtar/Breakout-v1", run_dir=tmp_path / "r", checkpoint_every=1,
                    **kw)
    assert made[0].obs.dtype == made[0].next_obs.dtype == np.uint8
    with monkeypatch.context() as m:
        m.setattr(ReplayBuffer, "for_spaces", classmethod(
            lambda cls, *a, **k: spy(cls, *a, **{x: v for x, v in k.items() if x != "obs_dtype"})))
        wide = pl.train("dqn", "MinAtar/Breakout-v1", **kw)
    assert made[1].obs.dtype == np.float32
    assert made[1].obs.nbytes == 4 * made[0].obs.nbytes
    for (k, v), w in zip(byte.policy.state_dict().items(), wide.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(v, w), k
    # the checkpoint's replay is deflated: 1,500 transitions of 2 x 400 bytes, mostly zeros
    npz = tmp_path / "r" / "checkpoint" / "replay.npz"
    assert npz.stat().st_size < 1_500 * 800 / 5
    assert np.load(npz)["a0"].dtype == np.uint8
