"""Fast passes of a plain MLP: closed-form backward without autograd, NumPy forward for acting.

For the small networks of RL on a CPU, autograd's bookkeeping (recording the graph, then
walking it) costs more than the arithmetic: a DQN step of a 256-256 Q-network on a batch of 64
is ~1 ms eager, of which the matrix products are ~0.3 ms. For ``Linear → φ → … → Linear``
the backward pass is known in closed form. With ``h_0 = x``, ``z_l = h_{l−1} W_lᵀ + b_l``,
``h_l = φ(z_l)`` for hidden layers and ``y = z_L``, and ``δ_l = ∂L/∂z_l``:

    ∂L/∂W_l = δ_lᵀ h_{l−1},   ∂L/∂b_l = Σ_rows δ_l,   δ_{l−1} = (δ_l W_l) ⊙ φ'(z_{l−1}),

where φ' is read from the stored outputs: ReLU ``h > 0``, tanh ``1 − h²``.

:func:`mlp_forward` runs the network and keeps the layer inputs (a :class:`Tape`);
:func:`mlp_backward` takes ``∂L/∂y`` and writes every parameter's ``.grad``. Together with a
loss whose gradient with respect to the outputs is written out (DQN's Huber loss), one gradient
step needs no autograd graph at all. :func:`supports` says whether a module has this form;
callers keep autograd for anything else (dueling heads, other activations).

Acting runs one forward pass on a handful of observations per environment step, where a torch
call costs several µs of dispatch whatever the size: :func:`numpy_forward` computes the same
network with NumPy on zero-copy views of the (CPU) parameters, ~3× faster at batch 1-8.
:func:`numpy_layers_forward` / :func:`numpy_layers_backward` are the one NumPy MLP of the
package: acting, population evaluation (``blackbox/population.py``), the closed-form score
gradients (``nn/score.py``), PPO's NumPy step (``policylab/fast/ppo.py``) and DDPG's
(``policylab/fast/ddpg.py``) all run it, on :func:`numpy_layers`' views.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

_ACTIVATIONS = (nn.ReLU, nn.Tanh)

NUMPY_ACT_MAX_BATCH = 64
"""Acting (``QNetwork.act``, ``ActorCritic.act_logp``) uses :func:`numpy_forward` up to this many
observations; beyond it torch's kernels win."""


class Tape(NamedTuple):
    """What :func:`mlp_backward` needs: the network's layers and each layer's input."""

    linears: list[nn.Linear]
    acts: list[type[nn.Module] | None]
    """The activation class after each linear layer (None where there is none)."""
    inputs: list[Tensor]
    """``h_{l−1}`` for every linear layer ``l`` (``inputs[0]`` is ``x``)."""
    output: Tensor
    """The network's output."""


_Layers = list[tuple[nn.Linear, type[nn.Module] | None]]
_CACHE: weakref.WeakKeyDictionary[nn.Module, tuple[tuple[int, ...], _Layers | None]] = (
    weakref.WeakKeyDictionary())


def _layers(net: nn.Module) -> _Layers | None:
    """``[(linear, activation class or None), …]`` for a supported network, else None.

    Parsed once per network (acting calls this every env step); a network whose modules are
    replaced afterwards is parsed again.
    """
    key = tuple(map(id, net._modules.values()))
    hit = _CACHE.get(net)
    if hit is not None and hit[0] == key:
        return hit[1]
    layers = _parse(net)
    _CACHE[net] = (key, layers)
    return layers


def _parse(net: nn.Module) -> _Layers | None:
    if not isinstance(net, nn.Sequential) or len(net) == 0:
        return None
    layers: list[tuple[nn.Linear, type[nn.Module] | None]] = []
    for m in net:
        if isinstance(m, nn.Linear) and m.bias is not None:
            layers.append((m, None))
        elif type(m) in _ACTIVATIONS and layers and layers[-1][1] is None:
            layers[-1] = (layers[-1][0], type(m))
        else:
            return None
    return layers


def activation_code(act: type[nn.Module] | None) -> int:
    """The NumPy passes' activation code: 1 ReLU, 2 tanh, 0 none."""
    return 1 if act is nn.ReLU else 2 if act is nn.Tanh else 0


def coded_linears(net: nn.Module) -> list[tuple[nn.Linear, int]] | None:
    """``[(linear, activation code), …]`` of a :func:`supports` network, else None."""
    layers = _layers(net)
    return None if layers is None else [(lin, activation_code(act)) for lin, act in layers]


def supports(net: nn.Module) -> bool:
    """True for an ``nn.Sequential`` of biased ``Linear`` layers, each optionally followed by
    one ReLU or Tanh."""
    return _layers(net) is not None


def mlp_forward(net: nn.Sequential, x: Tensor) -> tuple[Tensor, Tape]:
    """``net(x)`` for a :func:`supports` network, and the tape for :func:`mlp_backward`.

    Shapes: x ``(B, in_dim)`` → ``(B, out_dim)``. Nothing is recorded for autograd.
    """
    if torch.is_grad_enabled():
        with torch.no_grad():
            return mlp_forward(net, x)
    layers = _layers(net)
    assert layers is not None, "mlp_forward needs a network that fastmlp.supports()"
    inputs = []
    h = x
    for lin, act in layers:
        inputs.append(h)
        h = torch.addmm(lin.bias, h, lin.weight.t())
        if act is nn.ReLU:
            h = h.relu_()
        elif act is nn.Tanh:
            h = h.tanh_()
    return h, Tape([lin for lin, _ in layers], [act for _, act in layers], inputs, h)


def mlp_jvp(tape: Tape, tangent: Tensor) -> Tensor:
    """The forward-mode derivative ``J v`` of the network's output at the taped input, for a
    parameter tangent ``v`` (one flat vector in ``net.parameters()`` order):

        dz_l = dh_{l−1} W_lᵀ + h_{l−1} dW_lᵀ + db_l,   dh_l = φ'(z_l) ⊙ dz_l,   dh_0 = 0.

    Shapes: tangent ``(P,)`` → ``(B, out_dim)``. Nothing is recorded for autograd.
    """
    if torch.is_grad_enabled():
        with torch.no_grad():
            return mlp_jvp(tape, tangent)
    sizes = []
    for lin in tape.linears:
        sizes += [lin.weight.numel(), lin.bias.numel()]
    parts = tangent.split(sizes)
    n = len(tape.linears)
    dh: Tensor | None = None
    for i, lin in enumerate(tape.linears):
        dw, db = parts[2 * i].view(lin.weight.shape), parts[2 * i + 1]
        dz = torch.addmm(db, tape.inputs[i], dw.t())
        if dh is not None:
            dz.addmm_(dh, lin.weight.t())
        out = tape.inputs[i + 1] if i + 1 < n else tape.output
        if tape.acts[i] is nn.ReLU:
            dz = torch.ops.aten.threshold_backward(dz, out, 0.0)
        elif tape.acts[i] is nn.Tanh:
            dz = torch.ops.aten.tanh_backward(dz, out)
        dh = dz
    assert dh is not None
    return dh


def mlp_backward(tape: Tape, grad_out: Tensor, set_grad: bool = True) -> Tensor:
    """Set ``.grad`` of every weight and bias from ``grad_out = ∂L/∂y`` ``(B, out_dim)``.

    Existing gradients are overwritten (not accumulated). Returns the gradients as one flat
    vector (in ``net.parameters()`` order) of which every ``.grad`` is a view, so a global-norm
    clip is one norm and one multiply. ``set_grad=False`` only returns the vector (a
    vector-Jacobian product ``Jᵀ u``; the parameters' ``.grad`` stay as they were).
    """
    if torch.is_grad_enabled():
        with torch.no_grad():
            return mlp_backward(tape, grad_out, set_grad)
    sizes = []
    for lin in tape.linears:
        sizes += [lin.weight.numel(), lin.bias.numel()]
    flat = torch.empty(sum(sizes), dtype=grad_out.dtype, device=grad_out.device)
    views = flat.split(sizes)
    delta = grad_out
    n = len(tape.linears)
    for i in range(n - 1, -1, -1):
        # φ' from the stored layer output φ(z_l): ReLU 1[h > 0], tanh 1 − h²
        out = tape.inputs[i + 1] if i + 1 < n else tape.output
        if tape.acts[i] is nn.ReLU:
            delta = torch.ops.aten.threshold_backward(delta, out, 0.0)
        elif tape.acts[i] is nn.Tanh:
            delta = torch.ops.aten.tanh_backward(delta, out)
        lin = tape.linears[i]
        w_grad = views[2 * i].view(lin.weight.shape)
        torch.mm(delta.t(), tape.inputs[i], out=w_grad)
        b_grad = torch.sum(delta, 0, out=views[2 * i + 1])
        if set_grad:
            lin.weight.grad, lin.bias.grad = w_grad, b_grad
        if i > 0:
            delta = torch.mm(delta, lin.weight)
    return flat


_VIEWS: weakref.WeakKeyDictionary[nn.Module, tuple] = weakref.WeakKeyDictionary()


def _numpy_layers(net: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray, int]] | None:
    """``[(Wᵀ, b, activation code), …]`` as NumPy views sharing the parameters' memory, or
    None where that is not possible (an unsupported network, parameters off the CPU or not
    float32). Cached per network; rebuilt when a weight's storage moves (``.to()``,
    reassigned ``.data``; in-place updates keep it)."""
    layers = _layers(net)
    if layers is None:
        return None
    ptrs = tuple(lin.weight.data_ptr() for lin, _ in layers)
    hit = _VIEWS.get(net)
    if hit is not None and hit[0] == ptrs and hit[1] is layers:
        return hit[2]
    views = None
    if all(lin.weight.device.type == "cpu" and lin.weight.dtype == torch.float32
           for lin, _ in layers):
        views = numpy_layers(net)
    _VIEWS[net] = (ptrs, layers, views)
    return views


def numpy_layers(net: nn.Module) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """``[(Wᵀ (in, out), b (out,), activation code), …]`` of a :func:`supports` network on the
    CPU, in its own dtype: zero-copy views, so in-place optimizer steps and ``load_state_dict``
    show through (the layers :func:`numpy_layers_forward` / :func:`numpy_layers_backward` take).
    """
    return [(lin.weight.detach().numpy().T, lin.bias.detach().numpy(), code)
            for lin, code in coded_linears(net) or []]


def numpy_supports(net: nn.Module) -> bool:
    """True where :func:`numpy_forward` can run ``net`` (a plain MLP of float32 CPU weights)."""
    return _numpy_layers(net) is not None


def numpy_forward(net: nn.Sequential, x: np.ndarray) -> np.ndarray | None:
    """``net(x)`` computed with NumPy, or None where :func:`numpy_supports` is False.

    Shapes: x ``(B, in_dim)`` float32 → ``(B, out_dim)`` float32. Values agree with the torch
    forward to float32 rounding (the matrix-product kernels differ).
    """
    views = _numpy_layers(net)
    if views is None:
        return None
    return numpy_layers_forward(views, x)


def numpy_layers_forward(layers: Sequence[tuple[np.ndarray, np.ndarray, int]],
                         h: np.ndarray, outputs: list[np.ndarray] | None = None) -> np.ndarray:
    """``h ← φ(h @ Wᵀ + b)`` through ``(Wᵀ, b, activation code)`` layers (code 1 ReLU, 2 tanh,
    0 none), activations in place.

    One network: Wᵀ ``(in, out)``, b ``(out,)``, h ``(B, in)``. Or P stacked members (population
    evaluation): Wᵀ ``(P, in, out)``, b ``(P, 1, out)``, h ``(P, k, in)`` — member m's rows
    times member m's weights, one ``matmul`` per layer for all. ``outputs``: every layer's
    output is appended to it (pass ``[x]`` to keep the tape :func:`numpy_layers_backward` reads).
    """
    for w_t, b, code in layers:
        h = h @ w_t
        h += b
        if code == 1:
            np.maximum(h, 0.0, out=h)
        elif code == 2:
            np.tanh(h, out=h)
        if outputs is not None:
            outputs.append(h)
    return h


def numpy_layers_backward(layers: Sequence[tuple[np.ndarray, np.ndarray, int]],
                          grads: Sequence[tuple[np.ndarray, np.ndarray]] | None,
                          outputs: list[np.ndarray], delta: np.ndarray,
                          input_grad: bool = False) -> np.ndarray | None:
    """:func:`mlp_backward` in NumPy for one network: from ``delta = ∂L/∂y`` ``(B, out_dim)``
    write ∂L/∂W_l = δ_lᵀ h_{l−1} and ∂L/∂b_l = Σ δ_l into ``grads`` (``(∂W (out, in), ∂b)``
    per layer, e.g. views of one flat gradient vector); δ_{l−1} = (δ_l W_l) ⊙ φ'.
    ``grads=None``: no weight gradients (a network read with constant weights); returns
    ∂L/∂x ``(B, in_dim)`` instead. ``input_grad``: both (the input's gradient returned too, for
    layers below these, e.g. a convolution).

    ``outputs`` is the tape of ``numpy_layers_forward(layers, x, outputs=[x])``; tanh layers'
    entries are overwritten (φ' computed in place on them).
    """
    ones = None
    for i in range(len(layers) - 1, -1, -1):
        w_t, _b, code = layers[i]
        out = outputs[i + 1]
        if code == 1:
            delta = delta * (out > 0)
        elif code == 2:  # in place on the layer's own output: 1 − h², then δ ⊙ (1 − h²)
            np.multiply(out, out, out=out)
            np.subtract(1.0, out, out=out)
            delta = np.multiply(delta, out, out=out)
        if grads is not None:
            gw, gb = grads[i]
            np.matmul(delta.T, outputs[i], out=gw)
            if ones is None:
                ones = np.ones(delta.shape[0], delta.dtype)
            np.matmul(ones, delta, out=gb)  # Σ_rows δ as a product: ~5× faster than np.sum
        if i > 0 or grads is None or input_grad:
            delta = delta @ w_t.T
    return None if grads is not None and not input_grad else delta
