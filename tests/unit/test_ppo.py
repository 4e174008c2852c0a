"""PPO's losses: the clip zeroes the gradient outside [1 − ε, 1 + ε] on the side the advantage
pushes toward, the KL-penalty and value-clipping forms match hand computations."""

from __future__ import annotations

import math

import pytest
import torch

from policylab.algos.ppo import (
    Config,
    clipped_surrogate_loss,
    kl_penalty_loss,
    value_loss,
)
from policylab.config import build_config
from policylab.errors import ConfigError

EPS = 0.2


def _grad(ratio: float, adv: float) -> float:
    logp_old = torch.tensor([0.0])
    logp = torch.tensor([math.log(ratio)], requires_grad=True)
    clipped_surrogate_loss(logp, logp_old, torch.tensor([adv]), EPS).backward()
    return float(logp.grad)


@pytest.mark.parametrize("ratio,adv,zero", [
    (1.5, +1.0, True),    # r > 1 + ε and Â > 0: clipped, no push further
    (0.5, -1.0, True),    # r < 1 − ε and Â < 0: clipped
    (1.5, -1.0, False),   # r > 1 + ε but Â < 0: the min keeps the unclipped term
    (0.5, +1.0, False),   # r < 1 − ε but Â > 0: unclipped
    (1.1, +1.0, False),   # inside the range
    (0.9, -1.0, False),
])
def test_clip_zeroes_gradient_only_where_it_should(ratio, adv, zero):
    g = _grad(ratio, adv)
    if zero:
        assert g == 0.0
    else:
        # d/dlogp of −r·Â is −r·Â
        assert g == pytest.approx(-ratio * adv, rel=1e-6)


def test_clipped_loss_value_by_hand():
    logp_old = torch.zeros(3)
    logp = torch.log(torch.tensor([1.5, 0.5, 1.0]))
    adv = torch.tensor([2.0, -1.0, 3.0])
    # min(1.5·2, 1.2·2) = 2.4; min(0.5·−1, 0.8·−1) = −0.8; min(3, 3) = 3
    expect = -(2.4 - 0.8 + 3.0) / 3
    assert float(clipped_surrogate_loss(logp, logp_old, adv, EPS)) == pytest.approx(expect)


def test_kl_penalty_loss_by_hand():
    logp_old = torch.zeros(2)
    logp = torch.log(torch.tensor([2.0, 0.5]))
    adv = torch.tensor([1.0, 4.0])
    kl = torch.tensor([0.1, 0.3])
    expect = -(2.0 * 1.0 + 0.5 * 4.0) / 2 + 0.5 * 0.2
    assert float(kl_penalty_loss(logp, logp_old, adv, kl, 0.5)) == pytest.approx(expect)


def test_value_clipping_takes_the_pessimistic_error():
    value_old = torch.tensor([0.0, 0.0])
    value = torch.tensor([1.0, 0.1])
    target = torch.tensor([1.0, 1.0])
    # unclipped errors 0 and 0.81; clipped prediction 0.2 and 0.1: errors 0.64 and 0.81
    assert float(value_loss(value, target)) == pytest.approx(0.5 * 0.81 / 2)
    assert float(value_loss(value, target, value_old, EPS)) == pytest.approx(
        0.5 * (0.64 + 0.81) / 2)


@pytest.mark.parametrize("key,value,match", [
    ("clip_eps", 0.0, "clip_eps"), ("loss", "huber", "loss"), ("gae_lambda", 1.5, "gae_lambda"),
    ("num_minibatches", 7, "must divide"), ("target_kl", -0.1, "target_kl"),
])
def test_config_rejects_bad_values(key, value, match):
    with pytest.raises(ConfigError, match=match):
        build_config(Config, {key: value}, algo="ppo")
