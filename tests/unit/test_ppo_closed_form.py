"""PPO's closed-form gradient (the eager speed path) against autograd on ``ppo_loss``."""

from __future__ import annotations

import copy
from functools import partial

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos.ppo import Config, ppo_loss
from policylab.fast.ppo import (
    closed_form_supported,
    make_closed_form_step,
    make_numpy_step,
    numpy_step_supported,
)
from policylab.nn import ActorCritic
from policylab.nn.qnets import adam

OBS = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)


def _batch(policy: ActorCritic, B: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(B, 5, generator=g, dtype=torch.float64)
    with torch.no_grad():
        d = policy.dist(obs)
        act = d.sample()
        # old log-probs a little away from the current ones, so some ratios leave [1−ε, 1+ε]
        logp_old = d.log_prob(act) + 0.3 * torch.randn(B, generator=g, dtype=torch.float64)
        value_old = policy.value(obs) + 0.2 * torch.randn(B, generator=g, dtype=torch.float64)
    adv = torch.randn(B, generator=g, dtype=torch.float64)
    v_target = torch.randn(B, generator=g, dtype=torch.float64)
    idx = torch.randperm(B, generator=g)[: B // 2]
    clip, beta = torch.tensor(0.2, dtype=torch.float64), torch.tensor(0.7, dtype=torch.float64)
    return obs, act, logp_old, adv, v_target, value_old, clip, beta, idx


@pytest.mark.parametrize("space", [gym.spaces.Discrete(4),
                                   gym.spaces.Box(-1.0, 1.0, (3,), np.float32)],
                         ids=["discrete", "box"])
@pytest.mark.parametrize("loss", ["clip", "kl"])
@pytest.mark.parametrize("clip_vloss,ent_coef,norm_adv", [(False, 0.0, True),
                                                         (True, 0.01, False)])
def test_closed_form_gradient_equals_autograd(space, loss, clip_vloss, ent_coef, norm_adv):
    torch.manual_seed(0)
    policy = ActorCritic(OBS, space, hidden=(16, 8), log_std_init=-0.3).double()
    assert closed_form_supported(policy)
    cfg = Config(loss=loss, clip_vloss=clip_vloss, ent_coef=ent_coef, norm_adv=norm_adv,
                 max_grad_norm=1e9)
    args = _batch(policy, 64, seed=1)
    loss_fn = partial(ppo_loss, loss_kind=loss, norm_adv=norm_adv, clip_vloss=clip_vloss,
                      vf_coef=cfg.vf_coef, ent_coef=ent_coef)
    total, want_stats = loss_fn(policy, *args)
    want = torch.autograd.grad(total, list(policy.parameters()))
    # the step applies Adam; capture the gradients it hands to the optimizer instead
    opt = adam(policy.parameters(), lr=0.0)
    seen: list[torch.Tensor] = []
    real_step = torch._fused_adam_
    try:
        torch._fused_adam_ = lambda params, grads, *a, **k: seen.extend(g.clone() for g in grads)
        stats = make_closed_form_step(policy, opt, cfg)(*args)
    finally:
        torch._fused_adam_ = real_step
    assert len(seen) == len(want)
    for got, ref in zip(seen, want):
        torch.testing.assert_close(got, ref, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(stats, want_stats, atol=1e-9, rtol=1e-9)


def test_closed_form_training_matches_autograd_training():
    """Whole runs, float32: the two eager paths follow each other to float rounding."""
    common = dict(total_timesteps=2048, num_envs=4, num_steps=64, update_epochs=2, seed=0)
    a = pl.train("ppo", "CartPole-v1", closed_form=True, **common)
    b = pl.train("ppo", "CartPole-v1", closed_form=False, **common)
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters()):
        torch.testing.assert_close(pa, pb, atol=2e-4, rtol=1e-3)


@pytest.mark.parametrize("space", [gym.spaces.Discrete(4),
                                   gym.spaces.Box(-1.0, 1.0, (3,), np.float32)],
                         ids=["discrete", "box"])
@pytest.mark.parametrize("loss", ["clip", "kl"])
@pytest.mark.parametrize("clip_vloss,ent_coef,norm_adv,max_grad_norm", [
    (False, 0.0, True, 1e9), (True, 0.01, False, 0.05)])
def test_numpy_step_equals_autograd_and_torch_adam(space, loss, clip_vloss, ent_coef, norm_adv,
                                                   max_grad_norm):
    """Two NumPy steps against autograd on ``ppo_loss``, the global-norm clip and
    ``torch.optim.Adam``: the same moments (m/(1−β₁) is the clipped gradient), the same θ."""
    torch.manual_seed(0)
    policy = ActorCritic(OBS, space, hidden=(16, 8), log_std_init=-0.3).double()
    ref = copy.deepcopy(policy)
    cfg = Config(loss=loss, clip_vloss=clip_vloss, ent_coef=ent_coef, norm_adv=norm_adv,
                 max_grad_norm=max_grad_norm)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-2, eps=1e-5)
    ref_opt = torch.optim.Adam(ref.parameters(), lr=1e-2, eps=1e-5, foreach=False)
    assert numpy_step_supported(policy, opt)
    step = make_numpy_step(policy, opt, cfg)
    loss_fn = partial(ppo_loss, loss_kind=loss, norm_adv=norm_adv, clip_vloss=clip_vloss,
                      vf_coef=cfg.vf_coef, ent_coef=ent_coef)
    for k in range(2):
        args = _batch(ref, 64, seed=1 + k)
        total, want_stats = loss_fn(ref, *args)
        ref_opt.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(ref.parameters(), max_grad_norm)
        ref_opt.step()
        stats = step(*args)
        torch.testing.assert_close(stats, want_stats, atol=1e-9, rtol=1e-9)
        for p, q in zip(policy.parameters(), ref.parameters()):
            got, want = opt.state[p], ref_opt.state[q]
            torch.testing.assert_close(got["exp_avg"], want["exp_avg"], atol=1e-9, rtol=1e-7)
            torch.testing.assert_close(got["exp_avg_sq"], want["exp_avg_sq"], atol=1e-12,
                                       rtol=1e-7)
            assert float(got["step"]) == float(want["step"]) == k + 1
            torch.testing.assert_close(p, q, atol=1e-9, rtol=1e-7)


def test_numpy_step_survives_optimizer_reload():
    """``opt.load_state_dict`` (resume) re-points Adam's moments; the step lays them out again
    and goes on from the loaded values."""
    torch.manual_seed(0)
    policy = ActorCritic(OBS, gym.spaces.Discrete(3), hidden=(8,)).double()
    opt = torch.optim.Adam(policy.parameters(), lr=1e-2, eps=1e-5)
    step = make_numpy_step(policy, opt, Config())
    args = _batch(policy, 32, seed=0)
    step(*args)
    saved = copy.deepcopy(opt.state_dict())
    before = [p.detach().clone() for p in policy.parameters()]
    step(*args)
    twice = [p.detach().clone() for p in policy.parameters()]
    with torch.no_grad():
        for p, b in zip(policy.parameters(), before):
            p.copy_(b)
    opt.load_state_dict(saved)
    step(*args)
    for p, t in zip(policy.parameters(), twice):
        torch.testing.assert_close(p, t, atol=0, rtol=0)
    assert float(opt.state[next(policy.parameters())]["step"]) == 2


def test_ppo_trains_with_the_numpy_step():
    """The default CPU path is the NumPy step; a whole run follows the autograd path."""
    common = dict(total_timesteps=2048, num_envs=4, num_steps=64, update_epochs=2, seed=0)
    a = pl.train("ppo", "CartPole-v1", closed_form=True, **common)
    b = pl.train("ppo", "CartPole-v1", closed_form=False, **common)
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters()):
        torch.testing.assert_close(pa, pb, atol=2e-4, rtol=1e-3)
    c = pl.train("ppo", "CartPole-v1", closed_form=True, **common)
    for pa, pc in zip(a.policy.parameters(), c.policy.parameters()):
        assert torch.equal(pa, pc)  # same seed, same numbers
