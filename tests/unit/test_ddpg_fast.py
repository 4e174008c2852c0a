"""policylab.fast.ddpg's written-out update equals ddpg.py's autograd update, bit for bit."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos import ddpg
from policylab.bench.store import config_hash
from policylab.data.replay import ReplayBuffer
from policylab.errors import ConfigError
from policylab.fast.ddpg import choose_step, supports
from policylab.nn.qnets import DeterministicActor, EnsembleQ, adam


def _setup(hidden, activation, o_dim, a_dim, two_opts, seed=0):
    torch.manual_seed(seed)
    actor = DeterministicActor(o_dim, a_dim, hidden, activation)
    actor_t = copy.deepcopy(actor).requires_grad_(False)
    critic = EnsembleQ(o_dim, a_dim, hidden, 1, activation)
    critic_t = copy.deepcopy(critic).requires_grad_(False)
    # targets apart from the online nets, so Polyak averaging moves them
    with torch.no_grad():
        for p in [*actor_t.parameters(), *critic_t.parameters()]:
            p.add_(0.05 * torch.randn_like(p))
    if two_opts:
        opt, actor_opt = adam(critic.parameters(), 1e-3), adam(actor.parameters(), 3e-4)
    else:
        opt, actor_opt = adam([*critic.parameters(), *actor.parameters()], 1e-3), None
    return (actor, actor_t, critic, critic_t), opt, actor_opt


def _replay(o_dim, a_dim, n=300, seed=1):
    rng = np.random.default_rng(seed)
    rb = ReplayBuffer(n, 1, (o_dim,), (a_dim,), np.float32)
    for _ in range(n):
        term = rng.random(1) < 0.05
        rb.add(rng.standard_normal((1, o_dim)).astype(np.float32),
               rng.uniform(-1, 1, (1, a_dim)).astype(np.float32),
               rng.standard_normal(1).astype(np.float32),
               rng.standard_normal((1, o_dim)).astype(np.float32), term, ~term)
    return rb


def _state(nets, opt, actor_opt):
    out = [p.detach().clone() for net in nets for p in net.parameters()]
    for o in (opt, actor_opt):
        if o is not None:
            for st in o.state.values():
                out += [st["exp_avg"].clone(), st["exp_avg_sq"].clone(), st["step"].clone()]
    return out


@pytest.mark.parametrize("hidden, activation, o_dim, a_dim, batch, two_opts", [
    ((400, 300), "relu", 4, 1, 32, False),   # the paper's setting (Cart-Pole, batch 32)
    ((32, 24), "tanh", 5, 3, 16, True),      # tanh, several actions, the actor's own Adam
    ((20,), "relu", 3, 2, 20, False),        # one hidden layer, a batch that is no power of 2
])
def test_fast_update_equals_autograd_bit_for_bit(hidden, activation, o_dim, a_dim, batch,
                                                  two_opts):
    cfg = ddpg.Config(batch_size=batch, tau=0.01, gradient_steps=3, hidden=hidden,
                      activation=activation)
    ref = _setup(hidden, activation, o_dim, a_dim, two_opts)
    fst = _setup(hidden, activation, o_dim, a_dim, two_opts)
    step = choose_step(cfg, *fst)
    assert step is not None
    rb = _replay(o_dim, a_dim)
    rng_r, rng_f = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(4):  # 12 updates: Adam's moments and the targets carry the history
        s_ref = ddpg.update(cfg, ref[0], ref[1], rb, rng_r, ref[2])
        s_fst = ddpg.update(cfg, fst[0], fst[1], rb, rng_f, fst[2], step)
        assert torch.equal(s_ref, s_fst), (s_ref, s_fst)
    a, b = _state(*ref), _state(*fst)
    assert len(a) == len(b) and len(a) > 0
    start = _state(*_setup(hidden, activation, o_dim, a_dim, two_opts))  # parameters only
    assert not any(torch.equal(x, y) for x, y in zip(start, a))  # every parameter moved
    for x, y in zip(a, b):
        assert torch.equal(x, y), (x - y).abs().max()


def test_choose_step_falls_back_to_autograd():
    nets, opt, _ = _setup((8,), "relu", 3, 1, False)
    assert choose_step(ddpg.Config(update="autograd"), nets, opt, None) is None
    assert choose_step(ddpg.Config(), nets, opt, None) is not None
    twin = EnsembleQ(3, 1, (8,), 2)
    assert not supports(nets[0], twin)
    assert not supports(nets[0], EnsembleQ(3, 1, (8,), 1, activation="elu"))


def test_training_on_either_path_gives_the_same_agent():
    env = "Pendulum-v1"
    base = dict(total_timesteps=400, learning_starts=100, batch_size=16, hidden=(16, 16),
                log_interval=200, noise_type="ou", reward_scale=0.1)
    agents = [pl.train("ddpg", env, seed=3, config={**base, "update": u}, num_threads=1)
              for u in ("autograd", "auto")]
    pa, pb = (list(a.policy.parameters()) for a in agents)
    assert all(torch.equal(x, y) for x, y in zip(pa, pb))
    # update='numpy' trains the same networks (to float rounding: not compared bit for bit)
    c = pl.train("ddpg", env, seed=3, config={**base, "update": "numpy"}, num_threads=1)
    assert all(torch.isfinite(p).all() for p in c.policy.parameters())
    steps, ret, episodes = c.iteration_stats[0][:3]
    assert (steps, episodes) == tuple(agents[0].iteration_stats[0][:3:2])
    assert ret == pytest.approx(agents[0].iteration_stats[0][1], rel=1e-4)
    # (steps, mean return, episodes) per iteration; the last entry is wall time
    assert [r[:3] for r in agents[0].iteration_stats] == [r[:3] for r in agents[1].iteration_stats]


def test_update_option_stays_out_of_the_config_hash():
    c = {"algo": "ddpg", "env": "rllab/CartPoleBalancing-v0", "seed": 0,
         "options": {"batch_size": 32}}
    assert config_hash(c) == config_hash({**c, "options": {"batch_size": 32,
                                                            "update": "autograd"}})
    with pytest.raises(ConfigError, match="update"):
        ddpg.Config(update="fast").validate()


@pytest.mark.parametrize("hidden, activation, o_dim, a_dim, batch, two_opts", [
    ((400, 300), "tanh", 4, 1, 32, False),
    ((32, 24), "tanh", 5, 3, 16, True),
])
def test_numpy_update_equals_autograd_to_float_rounding(hidden, activation, o_dim, a_dim,
                                                        batch, two_opts):
    """update='numpy': OpenBLAS orders the products' additions otherwise than MKL, so the
    gradients agree to float32 rounding, not bit for bit. Compared through Adam's moments at
    lr 0 (parameters fixed, targets moving): after a rounding-level difference Adam's first
    steps (±lr where |g| is tiny) can differ by 2·lr, so parameters are no fair comparison.
    tanh networks: with ReLU a pre-activation within rounding of 0 (1.5e-8 seen at 400-300)
    can switch a unit on in one path and off in the other, which moves that row's action
    gradient by the unit's share (percents of the row) — the next test covers ReLU."""
    cfg = ddpg.Config(batch_size=batch, tau=0.01, gradient_steps=5, hidden=hidden,
                      activation=activation, update="numpy")
    ref = _setup(hidden, activation, o_dim, a_dim, two_opts)
    fst = _setup(hidden, activation, o_dim, a_dim, two_opts)
    for o in (*ref[1:], *fst[1:]):
        if o is not None:
            o.param_groups[0]["lr"] = 0.0
    step = choose_step(cfg, *fst)
    assert step is not None and step.__qualname__.startswith("make_numpy_step")
    rb = _replay(o_dim, a_dim)
    rng_r, rng_f = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(2):  # 10 updates
        s_ref = ddpg.update(cfg, ref[0], ref[1], rb, rng_r, ref[2])
        s_fst = ddpg.update(cfg, fst[0], fst[1], rb, rng_f, fst[2], step)
        torch.testing.assert_close(s_fst, s_ref, rtol=1e-5, atol=1e-6)
    a, b = _state(*ref), _state(*fst)
    assert len(a) == len(b)
    for x, y in zip(a, b):  # parameters, targets, Σ-moments of the gradients
        err = ((x.double() - y.double()).norm() / x.double().norm().clamp_min(1e-30)).item()
        assert err < 1e-5, err


def test_numpy_gradient_is_as_close_to_float64_as_autograd_in_float32():
    """One step's gradients (Adam's first moment / (1 − β₁) at lr 0) against autograd in
    float64, at the paper's 400-300 ReLU networks: the NumPy path's error is float32
    rounding, as autograd's own in float32 (on this batch no ReLU sits within rounding of its
    kink; see the test above)."""
    cfg = ddpg.Config(batch_size=32, hidden=(400, 300), update="numpy")
    batch = _replay(4, 1).sample(32, np.random.default_rng(3))
    nets64 = [copy.deepcopy(n).double() for n in _setup((400, 300), "relu", 4, 1, False)[0]]
    loss, _ = ddpg.ddpg_loss(*nets64, type(batch)(*[t.double() for t in batch]))
    loss.backward()
    exact = [p.grad for n in (nets64[2], nets64[0]) for p in n.parameters()]
    errs = {}
    for mode in ("autograd", "numpy"):
        nets, opt, _ = _setup((400, 300), "relu", 4, 1, False)
        opt.param_groups[0]["lr"] = 0.0
        ddpg.update(ddpg.Config(**{**cfg.__dict__, "update": mode, "gradient_steps": 1}),
                    nets, opt, _One(batch), np.random.default_rng(0), None,
                    choose_step(ddpg.Config(update=mode), nets, opt, None))
        params = [p for n in (nets[2], nets[0]) for p in n.parameters()]
        errs[mode] = [((opt.state[p]["exp_avg"].double() / 0.1 - g).norm() / g.norm()).item()
                      for p, g in zip(params, exact)]
    assert max(errs["autograd"]) < 1e-6 and max(errs["numpy"]) < 1e-6, errs


class _One:
    """A replay buffer that always samples one fixed batch."""

    def __init__(self, batch) -> None:
        self.batch = batch

    def sample(self, n, rng):
        return self.batch
