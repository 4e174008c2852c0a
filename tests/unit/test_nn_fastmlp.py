"""Closed-form MLP backprop (policylab.nn.fastmlp) against autograd."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from policylab.algos.dqn import dqn_loss, dqn_loss_grad
from policylab.nn import fastmlp
from policylab.nn.qnets import QNetwork, dense


@pytest.mark.parametrize("activation", ["relu", "tanh"])
@pytest.mark.parametrize("hidden", [(), (7,), (16, 9)])
def test_gradients_equal_autograd(activation: str, hidden: tuple[int, ...]) -> None:
    torch.manual_seed(0)
    net = dense(5, hidden, 3, activation)
    assert fastmlp.supports(net)
    x, w = torch.randn(11, 5), torch.randn(11, 3)
    (net(x) * w).sum().backward()
    want = {n: p.grad.clone() for n, p in net.named_parameters()}
    out, tape = fastmlp.mlp_forward(net, x)
    torch.testing.assert_close(out, net(x).detach(), rtol=0, atol=1e-6)
    assert not out.requires_grad
    fastmlp.mlp_backward(tape, w)  # ∂(Σ y ⊙ w)/∂y = w
    for n, p in net.named_parameters():
        torch.testing.assert_close(p.grad, want[n], rtol=1e-5, atol=1e-6)


def test_supports_only_plain_mlps() -> None:
    assert not fastmlp.supports(nn.Sequential(nn.Linear(3, 4), nn.ELU(), nn.Linear(4, 2)))
    assert fastmlp.supports(nn.Sequential(nn.Linear(3, 4), nn.ReLU()))  # a torso
    assert not fastmlp.supports(nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Tanh()))
    assert not fastmlp.supports(nn.Sequential(nn.Linear(3, 4, bias=False)))
    assert not fastmlp.supports(nn.Linear(3, 4))
    assert fastmlp.supports(nn.Sequential(nn.Linear(3, 4)))


@pytest.mark.parametrize("kind", ["huber", "mse"])
def test_dqn_loss_grad_matches_autograd_of_dqn_loss(kind: str) -> None:
    torch.manual_seed(1)
    q_net = QNetwork(4, 3, (8, 8))
    obs, act = torch.randn(32, 4), torch.randint(0, 3, (32,))
    y = torch.randn(32) * 2.0  # some |Q − y| beyond the Huber threshold
    loss, stats = dqn_loss(q_net, obs, act, y, kind=kind)
    loss.backward()
    want = {n: p.grad.clone() for n, p in q_net.named_parameters()}
    q, tape = fastmlp.mlp_forward(q_net.q, obs)
    grad, stats2 = dqn_loss_grad(q, act, y, kind=kind)
    assert ((q.gather(1, act[:, None]) - y[:, None]).abs() > 1).any()
    torch.testing.assert_close(stats2, stats)
    fastmlp.mlp_backward(tape, grad)
    for n, p in q_net.named_parameters():
        torch.testing.assert_close(p.grad, want[n], rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(q_net.act(obs), q_net(obs).argmax(-1))
