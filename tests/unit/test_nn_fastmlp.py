"""Closed-form MLP backprop (policylab.nn.fastmlp) against autograd."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from policylab.algos.dqn import dqn_loss
from policylab.fast.dqn import dqn_loss_grad
from policylab.nn import ActorCritic, fastmlp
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
    np.testing.assert_array_equal(q_net.act_numpy(obs.numpy()), q_net(obs).argmax(-1).numpy())


@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_numpy_forward_equals_torch_and_follows_parameter_updates(activation: str) -> None:
    torch.manual_seed(2)
    net = dense(4, (16, 16), 3, activation)
    x = torch.randn(5, 4)
    np.testing.assert_allclose(backprop_np(net, x), net(x).detach().numpy(), atol=1e-5)
    opt = torch.optim.Adam(net.parameters(), lr=0.1)
    net(x).pow(2).sum().backward()
    opt.step()  # in place: the cached NumPy views see the new weights
    np.testing.assert_allclose(backprop_np(net, x), net(x).detach().numpy(), atol=1e-5)
    other = dense(4, (16, 16), 3, activation)
    net.load_state_dict(other.state_dict())
    np.testing.assert_allclose(backprop_np(net, x), other(x).detach().numpy(), atol=1e-5)
    net[0] = nn.Linear(4, 16)  # a replaced module is parsed again
    np.testing.assert_allclose(backprop_np(net, x), net(x).detach().numpy(), atol=1e-5)


def backprop_np(net: nn.Sequential, x: torch.Tensor) -> np.ndarray:
    out = fastmlp.numpy_forward(net, x.numpy())
    assert out is not None and out.dtype == np.float32
    return out


def test_numpy_forward_declines_what_it_cannot_run() -> None:
    assert fastmlp.numpy_forward(nn.Sequential(nn.Linear(3, 2), nn.ELU()), np.zeros((1, 3))) is None
    double = dense(3, (4,), 2).double()
    assert fastmlp.numpy_forward(double, np.zeros((1, 3))) is None
    assert not fastmlp.numpy_supports(double)


def test_act_logp_samples_like_the_torch_distribution() -> None:
    """Same torch generator draws → the same actions, and logp = log π(a|s) of the torch path."""
    box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    for action_space in (gym.spaces.Discrete(4), gym.spaces.Box(-1.0, 1.0, (2,), np.float32)):
        torch.manual_seed(3)
        ac = ActorCritic(box, action_space, (16, 16))
        obs = torch.randn(9, 3)
        torch.manual_seed(7)
        a, logp, v = ac.act_logp(obs)
        assert v is None
        torch.manual_seed(7)
        d = ac.dist(obs)
        want = d.sample()
        if ac.discrete:
            assert a.dtype == torch.long
            torch.testing.assert_close(a, want)
        else:
            torch.testing.assert_close(a, want, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(logp, d.log_prob(a).detach(), rtol=1e-5, atol=1e-5)


def test_flat_gradient_is_shared_and_clips_like_the_per_tensor_path() -> None:
    from policylab.nn.qnets import adam, adam_step

    torch.manual_seed(4)
    a, b = dense(3, (6,), 2), dense(3, (6,), 2)
    b.load_state_dict(a.state_dict())
    oa, ob = adam(a.parameters(), 0.1), adam(b.parameters(), 0.1)
    x, w = torch.randn(7, 3), torch.randn(7, 2) * 50  # a norm far above the clip
    for net, opt, use_flat in ((a, oa, False), (b, ob, True)):
        out, tape = fastmlp.mlp_forward(net, x)
        flat = fastmlp.mlp_backward(tape, w)
        torch.testing.assert_close(flat, torch.cat([p.grad.flatten() for p in net.parameters()]))
        adam_step(opt, 0.5, flat if use_flat else None)
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb)
