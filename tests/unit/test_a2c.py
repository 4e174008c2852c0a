"""A2C: the loss against hand-computed values, one update moves log π of positive-advantage
actions up (and of negative-advantage ones down), optimizer choice and config validation."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from policylab.algos import a2c
from policylab.algos.a2c import (
    Config,
    a2c_loss,
    build_policy,
    make_optimizer,
    policy_gradient_loss,
    update,
    value_loss,
)
from policylab.config import build_config
from policylab.data import RolloutBuffer
from policylab.errors import ConfigError


def test_loss_matches_hand_computation() -> None:
    logp = torch.tensor([math.log(0.5), math.log(0.25)], requires_grad=True)
    adv = torch.tensor([1.0, -2.0])
    value = torch.tensor([0.5, 1.0], requires_grad=True)
    v_target = torch.tensor([1.0, 0.0])
    entropy = torch.tensor([0.7, 0.3])
    loss, pg_loss, v_loss = a2c_loss(logp, adv, value, v_target, entropy, vf_coef=0.5,
                                     ent_coef=0.01)
    # pg = −½ (log ½ · 1 + log ¼ · (−2)) = −½ (−0.693147 + 2.772589) = −1.039721
    assert pg_loss.item() == pytest.approx(-0.5 * (math.log(0.5) - 2 * math.log(0.25)))
    assert pg_loss.item() == pytest.approx(-1.039721, abs=1e-6)
    # v = ½ ((0.5 − 1)² + (1 − 0)²) = 0.625
    assert v_loss.item() == pytest.approx(0.625)
    # L = pg + 0.5 · 0.625 − 0.01 · 0.5
    assert loss.item() == pytest.approx(-1.039721 + 0.3125 - 0.005, abs=1e-6)
    loss.backward()
    np.testing.assert_allclose(logp.grad.numpy(), [-0.5, 1.0])  # −Â / B
    np.testing.assert_allclose(value.grad.numpy(), [-0.25, 0.5])  # c_v · 2 (V − V^targ) / B


def test_targets_and_advantages_are_constants() -> None:
    logp = torch.zeros(3, requires_grad=True)
    adv = torch.ones(3, requires_grad=True)
    v_target = torch.ones(3, requires_grad=True)
    (policy_gradient_loss(logp, adv) + value_loss(torch.zeros(3), v_target)).backward()
    assert adv.grad is None and v_target.grad is None and logp.grad is not None


def _buffer(policy, obs_dim: int, T: int = 4, N: int = 3, seed: int = 0) -> RolloutBuffer:
    g = torch.Generator().manual_seed(seed)
    buf = RolloutBuffer(T, N, (obs_dim,), (), act_dtype=torch.long)
    buf.obs.copy_(torch.randn(T, N, obs_dim, generator=g))
    with torch.no_grad():
        buf.act.copy_(policy.act(buf.obs.reshape(T * N, obs_dim)).reshape(T, N))
        buf.logp.copy_(policy.dist(buf.obs).log_prob(buf.act))
        buf.value.copy_(policy.value(buf.obs))
    return buf


@pytest.mark.parametrize("optimizer", ["rmsprop", "adam"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_one_update_moves_logp_with_the_advantage(optimizer: str, sign: float) -> None:
    torch.manual_seed(0)
    cfg = Config(optimizer=optimizer, learning_rate=1e-3, max_grad_norm=10.0)
    policy = build_policy(cfg, gym.spaces.Box(-1, 1, (3,)), gym.spaces.Discrete(2))
    opt = make_optimizer(cfg, policy.parameters())
    buf = _buffer(policy, 3)
    buf.adv.fill_(sign)  # every taken action better (or worse) than expected
    buf.v_target.copy_(buf.value + 1.0)
    before = policy.dist(buf.obs).log_prob(buf.act).detach()
    v_before = policy.value(buf.obs).detach()
    stats = update(cfg, policy, opt, buf)
    after = policy.dist(buf.obs).log_prob(buf.act).detach()
    moved = after - before
    assert sign * moved.mean() > 0
    assert (sign * moved > 0).float().mean() >= 0.75  # nearly every sample, not just on average
    assert (policy.value(buf.obs).detach() - v_before).mean() > 0  # V moves towards V^targ
    assert set(stats) == {"pg_loss", "v_loss", "entropy"}
    assert stats["v_loss"] == pytest.approx(1.0, rel=1e-5)  # (V − (V + 1))² before the step


def test_positive_and_negative_advantages_in_one_batch() -> None:
    torch.manual_seed(1)
    cfg = Config(learning_rate=1e-3, max_grad_norm=10.0)
    policy = build_policy(cfg, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Discrete(3))
    opt = make_optimizer(cfg, policy.parameters())
    buf = _buffer(policy, 2, T=2, N=1)
    buf.obs[1] = buf.obs[0]  # one state, two different actions
    buf.act[0, 0], buf.act[1, 0] = 0, 2
    buf.adv[0, 0], buf.adv[1, 0] = 1.0, -1.0
    buf.v_target.copy_(buf.value)
    obs = buf.obs[0]
    p_before = policy.dist(obs).probs.detach()[0]
    update(cfg, policy, opt, buf)
    p_after = policy.dist(obs).probs.detach()[0]
    assert p_after[0] > p_before[0] and p_after[2] < p_before[2]


def test_optimizer_defaults_follow_baselines() -> None:
    policy = build_policy(Config(), gym.spaces.Box(-1, 1, (3,)), gym.spaces.Discrete(2))
    opt = make_optimizer(Config(), policy.parameters())
    assert isinstance(opt, torch.optim.RMSprop)
    g = opt.param_groups[0]
    assert (g["lr"], g["alpha"], g["eps"]) == (7e-4, 0.99, 1e-5)
    adam = make_optimizer(Config(optimizer="adam"), policy.parameters())
    assert isinstance(adam, torch.optim.Adam)


def test_defaults() -> None:
    cfg = Config()
    assert (cfg.num_envs, cfg.num_steps, cfg.gamma, cfg.gae_lambda) == (8, 5, 0.98, 1.0)
    assert (cfg.vf_coef, cfg.ent_coef, cfg.max_grad_norm, cfg.norm_adv) == (0.5, 0.0, 0.5, False)


def test_config_rejects_bad_values_by_name() -> None:
    for key, value in [("optimizer", "sgd"), ("learning_rate", 0.0), ("gae_lambda", 1.5),
                       ("num_steps", 0), ("rms_alpha", 1.0), ("vf_coef", -1.0)]:
        with pytest.raises(ConfigError, match=key):
            build_config(Config, {key: value}, algo="a2c")


def test_registered() -> None:
    from policylab import registry

    spec = registry.get("a2c")
    assert spec.config_cls is a2c.Config and spec.paper == "Mnih et al. 2016"
    assert spec.action_spaces == ("discrete", "box")
