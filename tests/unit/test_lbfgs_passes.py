"""policylab/fast/lbfgs_passes.py: RWR's and REPS's L-BFGS passes in row blocks equal the
whole-batch closed-form pass (bit for bit in one block, to float rounding in several), the
blocked fit follows the whole one, and the options select it only where it applies."""

from __future__ import annotations

import copy
from functools import partial
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.bench.protocol import load_protocol
from policylab.errors import ConfigError
from policylab.fast.lbfgs_passes import blocked_logp_backward, choose_fit
from policylab.nn import ActorCritic
from policylab.nn.fit import fit_policy
from policylab.nn.score import weighted_logp_backward

PAPER = (100, 50, 25)


def _batch(discrete: bool, B: int, seed: int = 0):
    torch.manual_seed(seed)
    obs_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    act_space = gym.spaces.Discrete(3) if discrete else gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    policy = ActorCritic(obs_space, act_space, hidden=PAPER, activation="tanh", critic=False)
    g = torch.Generator().manual_seed(seed + 1)
    obs = torch.randn(B, 4, generator=g)
    act = (torch.randint(0, 3, (B,), generator=g) if discrete
           else torch.randn(B, 2, generator=g))
    w = torch.rand(B, generator=g)
    return policy, obs, act, w / w.sum()


def _grads(policy) -> list[np.ndarray]:
    return [p.grad.numpy().copy() for p in policy.actor_parameters()]


@pytest.mark.parametrize("discrete", [False, True])
def test_one_block_is_the_whole_pass_bit_for_bit(discrete: bool) -> None:
    policy, obs, act, coef = _batch(discrete, 700)
    ref = weighted_logp_backward(policy, obs, act, coef, 0.01)
    want = _grads(policy)
    got = blocked_logp_backward(policy, obs, act, coef, 0.01, rows=1024)
    assert got == ref
    for a, b in zip(_grads(policy), want):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("discrete", [False, True])
def test_blocks_sum_to_the_whole_pass(discrete: bool) -> None:
    policy, obs, act, coef = _batch(discrete, 5000)
    ref = weighted_logp_backward(policy, obs, act, coef, 0.01)
    want = _grads(policy)
    got = blocked_logp_backward(policy, obs, act, coef, 0.01, rows=384)  # 14 blocks, one short
    for name in ("loss", "nll", "entropy"):
        assert getattr(got, name) == pytest.approx(getattr(ref, name), rel=1e-5, abs=1e-7)
    for a, b in zip(_grads(policy), want):
        scale = float(np.abs(b).max())
        assert float(np.abs(a - b).max()) <= 1e-5 * scale  # float32 rounding, not a bug


def test_the_blocked_fit_follows_the_whole_fit() -> None:
    cfg = SimpleNamespace(optimizer="lbfgs", fit_iters=4, gradient="closed_form",
                          fit_passes="blocked")
    policy, obs, act, coef = _batch(False, 3000, seed=3)
    twin = copy.deepcopy(policy)
    start = copy.deepcopy(policy)
    weights = coef * len(coef)
    loss_whole = fit_policy(cfg, policy, obs, act, weights)
    loss_blocked = fit_policy(cfg, twin, obs, act, weights,
                              passes=partial(blocked_logp_backward, rows=512))
    assert loss_blocked == pytest.approx(loss_whole, rel=1e-4)
    moved = [(b - a).abs().max().item() for a, b in zip(
        twin.actor_parameters(), start.actor_parameters())]
    assert max(moved) > 1e-3  # the fit moved the parameters, so the comparison means something
    for a, b in zip(policy.actor_parameters(), twin.actor_parameters()):
        assert (a - b).abs().max().item() <= 1e-4 * max(1.0, a.abs().max().item())


def test_the_options_select_blocks_only_where_they_apply() -> None:
    policy, *_ = _batch(False, 10)
    cfg = SimpleNamespace(gradient="auto", fit_passes="blocked", optimizer="lbfgs")
    assert choose_fit(cfg, policy) == (True, blocked_logp_backward)
    assert choose_fit(SimpleNamespace(**{**vars(cfg), "optimizer": "adam"}), policy) == (
        True, None)
    assert choose_fit(SimpleNamespace(**{**vars(cfg), "gradient": "autograd"}), policy) == (
        False, None)
    assert choose_fit(SimpleNamespace(**{**vars(cfg), "fit_passes": "whole"}), policy) == (
        True, None)
    assert choose_fit(cfg, policy, sequences=True) == (False, None)
    with pytest.raises(ConfigError, match="fit_passes"):
        pl.train("rwr", "Pendulum-v1", total_timesteps=100, config={"fit_passes": "tiles"})


@pytest.mark.parametrize("algo", ["reps", "rwr"])
def test_blocked_runs_train_and_stay_outside_the_hash(algo: str, monkeypatch) -> None:
    from policylab.bench.store import config_hash
    from policylab.fast import lbfgs_passes

    calls = []  # the algorithm's fit runs the blocked pass (through nn.fit's fit_policy)
    monkeypatch.setattr(lbfgs_passes, "blocked_logp_backward",
                        lambda *a, **k: calls.append(1) or blocked_logp_backward(*a, **k))
    cfg = {"total_timesteps": 400, "num_envs": 2, "num_steps": 100, "hidden": [16],
           "fit_iters": 3, "fit_passes": "blocked"}
    agent = pl.train(algo, "Pendulum-v1", seed=0, config=cfg)
    assert np.isfinite(agent.evaluate(n_episodes=1, seed=0)).all()
    assert len(calls) >= 2  # two iterations, at least one L-BFGS evaluation each
    calls.clear()
    pl.train(algo, "Pendulum-v1", seed=0, config={**cfg, "fit_passes": "whole"})
    assert not calls
    paper = load_protocol("paper").run_config("rllab/CartPoleBalancing-v0", "basic", algo)
    quick = load_protocol("quick").run_config("rllab/CartPoleBalancing-v0", "basic", algo)
    assert paper["options"]["fit_passes"] == "blocked"
    assert quick["options"]["fit_passes"] == "whole"  # the committed quick store's passes
    whole = {**paper, "options": {**paper["options"], "fit_passes": "whole"}}
    assert config_hash(paper) == config_hash(whole)
