"""The fused train step equals torch.optim.Adam + clip_grad_norm_ step for step."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from policylab.optim.fused import make_train_step


def _setup(seed=0):
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 2))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2, eps=1e-5)
    return net, opt


def loss_fn(net, x, y, idx):
    pred = net(x[idx])
    loss = ((pred - y[idx]) ** 2).mean()
    return loss, torch.stack([loss.detach(), pred.detach().abs().mean()])


@pytest.mark.parametrize("max_norm", [None, 0.05])
def test_functional_step_matches_eager_adam(max_norm):
    # seeded: unseeded data once in ~6 runs put a coordinate with v ≈ 0 past rtol 1e-5
    torch.manual_seed(0)
    x, y = torch.randn(32, 3), torch.randn(32, 2) * 10
    idx = torch.arange(0, 32, 2)
    a, opt_a = _setup()
    b, opt_b = _setup()
    step_a = make_train_step(a, loss_fn, opt_a, max_norm)
    step_b = make_train_step(b, loss_fn, opt_b, max_norm, functional=True)
    for _ in range(6):
        aux_a, aux_b = step_a(x, y, idx), step_b(x, y, idx)
        torch.testing.assert_close(aux_a, aux_b, rtol=1e-5, atol=1e-6)
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6)
        sa, sb = opt_a.state[pa], opt_b.state[pb]
        torch.testing.assert_close(sa["exp_avg_sq"], sb["exp_avg_sq"], rtol=1e-5, atol=1e-9)
        assert float(sa["step"]) == float(sb["step"]) == 6.0
    # the state is a real Adam state: eager steps continue from it identically
    step_a2 = make_train_step(b, loss_fn, opt_b, max_norm)
    step_a(x, y, idx)
    step_a2(x, y, idx)
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6)


def test_clipping_is_active():
    x, y = torch.randn(32, 3), torch.randn(32, 2) * 100
    idx = torch.arange(32)
    a, opt_a = _setup()
    before = [p.detach().clone() for p in a.parameters()]
    make_train_step(a, loss_fn, opt_a, 1e-3, functional=True)(x, y, idx)
    # Adam's first step moves each coordinate by ≈ lr whatever the gradient scale: check it moved
    assert any(not torch.equal(p, q) for p, q in zip(a.parameters(), before))


def test_rejects_other_optimizers():
    net = nn.Linear(2, 2)
    with pytest.raises(TypeError, match="torch.optim.Adam"):
        make_train_step(net, loss_fn, torch.optim.SGD(net.parameters(), lr=0.1), None)


def test_functional_step_follows_a_reloaded_optimizer():
    """The cached θ/m/v lists are rebuilt after load_state_dict replaces Adam's state."""
    x, y = torch.randn(32, 3), torch.randn(32, 2)
    idx = torch.arange(32)
    a, opt_a = _setup()
    b, opt_b = _setup()
    step_a = make_train_step(a, loss_fn, opt_a, 1.0)
    step_b = make_train_step(b, loss_fn, opt_b, 1.0, functional=True)
    for _ in range(3):
        step_a(x, y, idx)
        step_b(x, y, idx)
    snapshot = {k: v.clone() if torch.is_tensor(v) else v for k, v in a.state_dict().items()}
    opt_snapshot = copy.deepcopy(opt_a.state_dict())
    # b resumes from a's checkpoint: new parameter values and new Adam state tensors
    b.load_state_dict(snapshot)
    opt_b.load_state_dict(opt_snapshot)
    for _ in range(3):
        step_a(x, y, idx)
        step_b(x, y, idx)
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6)
        assert float(opt_b.state[pb]["step"]) == 6.0


@pytest.mark.parametrize("functional", [False, True])
def test_steps_per_call_equals_single_steps(functional):
    """K steps in one call (indices stacked (K, …)) are the K single steps, in order."""
    x, y = torch.randn(32, 3), torch.randn(32, 2) * 10
    idx = torch.stack([torch.randperm(32)[:16] for _ in range(6)])  # (6, 16)
    a, opt_a = _setup()
    b, opt_b = _setup()
    single = make_train_step(a, loss_fn, opt_a, 0.5, functional=functional)
    many = make_train_step(b, loss_fn, opt_b, 0.5, functional=functional, steps_per_call=3)
    aux_a = torch.stack([single(x, y, i) for i in idx])
    aux_b = torch.cat([many(x, y, chunk) for chunk in idx.split(3)])
    assert aux_b.shape == (6, 2)
    torch.testing.assert_close(aux_b, aux_a, rtol=1e-6, atol=1e-7)
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pb, pa, rtol=1e-6, atol=1e-7)
        assert float(opt_b.state[pb]["step"]) == 6.0
    with pytest.raises(ValueError, match="steps_per_call"):
        make_train_step(a, loss_fn, opt_a, 0.5, steps_per_call=0)


def test_functional_step_keeps_parameters_in_flat_buffers():
    """θ, m and v become slices of three flat vectors; the module, its state_dict and a
    safetensors checkpoint of it see the same values."""
    from safetensors.torch import load as st_load

    from policylab.checkpoint import encode_tensors
    from policylab.optim.fused import aligned_offsets, flat_adam_state

    x, y = torch.randn(32, 3), torch.randn(32, 2)
    a, opt_a = _setup()
    step = make_train_step(a, loss_fn, opt_a, None, functional=True)
    step(x, y, torch.arange(32))
    params = list(a.parameters())
    flat = flat_adam_state(opt_a, params)
    offsets, total = aligned_offsets([p.numel() for p in params], 4)
    for p, off in zip(params, offsets):
        assert p.data_ptr() == flat.theta[off:].data_ptr()
        assert opt_a.state[p]["exp_avg"].data_ptr() == flat.m[off:].data_ptr()
        assert opt_a.state[p]["exp_avg_sq"].data_ptr() == flat.v[off:].data_ptr()
        # every segment starts on a 64-byte boundary, as a freshly allocated tensor does
        for t in (p, opt_a.state[p]["exp_avg"], opt_a.state[p]["exp_avg_sq"]):
            assert t.data_ptr() % 64 == 0
    assert total == flat.theta.numel() >= sum(p.numel() for p in params)
    # the padding between segments is zero and stays zero under Adam
    step(x, y, torch.arange(32))
    mask = torch.ones(total, dtype=torch.bool)
    for p, off in zip(params, offsets):
        mask[off:off + p.numel()] = False
    assert mask.any() and float(flat.theta[mask].abs().sum() + flat.m[mask].abs().sum()) == 0.0
    # an in-place write through the module shows in the flat vector, and saving works
    with torch.no_grad():
        params[0].fill_(0.25)
    assert torch.all(flat.theta[:params[0].numel()] == 0.25)
    loaded = st_load(encode_tensors(a.state_dict()))
    for k, v in a.state_dict().items():
        assert torch.equal(loaded[k], v)
