"""The Nature and MinAtar CNNs: shapes, scaling inside, a gradient check, automatic choice."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from policylab.errors import ConfigError
from policylab.nn.cnn import (
    CNNActorCritic,
    CNNQNetwork,
    MinAtarCNN,
    NatureCNN,
    image_torso,
    is_image_space,
    use_cnn,
)

ATARI = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
MINATAR = gym.spaces.Box(0, 1, (4, 10, 10), np.uint8)


def test_nature_cnn_layers_and_shapes():
    net = image_torso(ATARI)
    assert isinstance(net, NatureCNN) and net.flat_dim == 64 * 7 * 7 and net.out_dim == 512
    convs = [m for m in net.convs if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride, c.padding) for c in convs] == [
        (32, (8, 8), (4, 4), (0, 0)), (64, (4, 4), (2, 2), (0, 0)), (64, (3, 3), (1, 1), (0, 0))]
    x = torch.randint(0, 256, (5, 4, 84, 84), dtype=torch.uint8)
    assert net(x).shape == (5, 512)
    assert net(x.reshape(1, 5, 4, 84, 84)).shape == (1, 5, 512)  # any leading batch shape
    q = CNNQNetwork(ATARI, 6)
    assert q(x).shape == (5, 6) and q.act(x).shape == (5,)
    ac = CNNActorCritic(ATARI, gym.spaces.Discrete(6))
    a, logp, v = ac.act_value(x)
    assert a.shape == logp.shape == v.shape == (5,)


def test_minatar_cnn_layers_and_shapes():
    net = image_torso(MINATAR)
    assert isinstance(net, MinAtarCNN) and net.flat_dim == 16 * 8 * 8 and net.out_dim == 128
    x = torch.randint(0, 2, (3, 4, 10, 10), dtype=torch.uint8)
    assert net(x).shape == (3, 128)
    assert CNNQNetwork(MINATAR, 3)(x).shape == (3, 3)


def test_uint8_is_scaled_inside():
    net = image_torso(ATARI)
    x = torch.randint(0, 256, (2, 4, 84, 84), dtype=torch.uint8)
    conv = net.convs[0]
    by_hand = torch.relu(torch.nn.functional.conv2d(x.float() / 255.0, conv.weight, conv.bias,
                                                    stride=4))
    torch.testing.assert_close(net.convs[1](net.convs[0](x.float() / 255.0)), by_hand)
    torch.testing.assert_close(net(x), net(x.float()))  # bytes or their float copy: the same
    assert net.scale == pytest.approx(1 / 255) and image_torso(MINATAR).scale == 1.0


def test_gradient_check_on_a_tiny_input():
    torch.manual_seed(0)
    small = NatureCNN((2, 36, 36), scale=0.5, hidden=3).double()
    x = torch.rand(1, 2, 36, 36, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(small, (x,), eps=1e-6, atol=1e-5)
    tiny = MinAtarCNN((2, 5, 5), hidden=4).double()
    y = torch.rand(2, 2, 5, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tiny, (y,), eps=1e-6, atol=1e-5)


def test_shared_torso_pass_reused_by_value_and_same_as_two_passes():
    torch.manual_seed(0)
    ac = CNNActorCritic(MINATAR, gym.spaces.Discrete(3))
    x = torch.randint(0, 2, (8, 4, 10, 10)).float()
    d = ac.dist(x)
    v = ac.value(x)
    (d.log_prob(torch.zeros(8, dtype=torch.long)).sum() + v.sum()).backward()
    g1 = [p.grad.clone() for p in ac.parameters()]
    ac.zero_grad()
    d2 = ac.pi(ac.body(x))
    v2 = ac.v(ac.body(x)).squeeze(-1)
    (d2.log_prob(torch.zeros(8, dtype=torch.long)).sum() + v2.sum()).backward()
    for a, b in zip(g1, [p.grad for p in ac.parameters()]):
        torch.testing.assert_close(a, b)


def test_chosen_for_images_forced_by_cnn():
    assert is_image_space(ATARI) and is_image_space(MINATAR)
    flat = gym.spaces.Box(-1, 1, (4,), np.float32)
    cube = gym.spaces.Box(0, 1, (3, 12, 12), np.float32)
    assert use_cnn("mlp", ATARI) and not use_cnn("mlp", flat) and not use_cnn("mlp", cube)
    assert use_cnn("cnn", cube)
    with pytest.raises(ConfigError, match="needs \\(C, H, W\\) observations"):
        use_cnn("cnn", flat)


def test_channels_last_speed_path_agrees_with_nchw(monkeypatch):
    """The NHWC layout (training passes and large no-grad batches on CPU) gives the NCHW
    features and gradients up to float rounding, and is only taken where the rule says."""
    from policylab.nn import cnn

    torch.manual_seed(0)
    net = NatureCNN((4, 84, 84))
    x = torch.randint(0, 256, (6, 4, 84, 84), dtype=torch.uint8)
    seen = []
    real = torch.Tensor.contiguous

    def spy(self, *args, **kwargs):
        seen.append(kwargs.get("memory_format"))
        return real(self, *args, **kwargs)

    def run(layout):
        monkeypatch.setattr(cnn.NatureCNN, "channels_last", layout)
        net.zero_grad()
        out = net(x)
        out.square().sum().backward()
        return out.detach(), [p.grad.clone() for p in net.parameters()]

    monkeypatch.setattr(torch.Tensor, "contiguous", spy)
    ref, ref_grads = run(False)
    assert torch.channels_last not in seen
    got, grads = run(True)
    assert torch.channels_last in seen
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
    for g, r in zip(grads, ref_grads, strict=True):
        assert (g - r).abs().max() <= 1e-4 * r.abs().max()  # sums in another order
    seen.clear()
    with torch.no_grad():
        net(x)  # acting: a small batch keeps NCHW
        assert torch.channels_last not in seen
        big = torch.randint(0, 256, (cnn.CHANNELS_LAST_MIN_BATCH, 4, 84, 84), dtype=torch.uint8)
        net(big)
        assert torch.channels_last in seen
