"""The flat parameter view: θ round trips, stacked unflattening, its inverse."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from policylab.blackbox import ParamView, get_flat, num_params, set_flat


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))


def test_get_set_round_trip() -> None:
    net = _net()
    view = ParamView(net)
    assert view.dim == num_params(net) == 3 * 4 + 4 + 4 * 2 + 2
    theta = view.get()
    assert theta.shape == (view.dim,) and theta.dtype == np.float64
    # θ order is named_parameters order, each flattened row-major
    expected = np.concatenate([p.detach().numpy().ravel() for p in net.parameters()])
    np.testing.assert_allclose(theta, expected)
    new = np.arange(view.dim, dtype=np.float64)
    view.set(new)
    np.testing.assert_array_equal(get_flat(net), new)
    assert net[0].weight[1, 0].item() == 3.0  # row 1, col 0 of a (4, 3) weight
    set_flat(net, theta)
    np.testing.assert_allclose(view.get(), theta)


def test_set_rejects_wrong_shape() -> None:
    view = ParamView(_net())
    with pytest.raises(ValueError, match="dim"):
        view.set(np.zeros(view.dim + 1))


def test_unflatten_stacks_members_and_flatten_inverts() -> None:
    net = _net()
    view = ParamView(net)
    rng = np.random.default_rng(0)
    thetas = rng.standard_normal((5, view.dim))
    stacked = view.unflatten(thetas)
    assert stacked["0.weight"].shape == (5, 4, 3) and stacked["2.bias"].shape == (5, 2)
    for m in (0, 3):
        view.set(thetas[m])
        for name, p in net.named_parameters():
            torch.testing.assert_close(stacked[name][m], p.detach())
    torch.testing.assert_close(view.flatten(stacked), torch.as_tensor(thetas, dtype=torch.float32))
    with pytest.raises(ValueError, match="P,"):
        view.unflatten(thetas[:, :-1])
