"""DDPG's speed path: :func:`policylab.algos.ddpg.ddpg_loss`'s backward written out.

``ddpg.py``'s update (autograd on ``ddpg_loss``, one backward for J_Q + J_μ) is DDPG's
definition. :func:`make_step` computes the same update with the same kernels in the same
order: the critic's layers as ``baddbmm`` on ``EnsembleQ``'s own weights, the actor's with
:mod:`policylab.nn.fastmlp` (``addmm``), and each backward op as autograd's derivative formula
calls it (``bmm`` with the transposed operands, ``threshold_backward`` / ``tanh_backward``, the
bias gradient as a row sum), then the same fused Adam step (:func:`policylab.nn.qnets.adam_step`)
and Polyak averaging. No autograd graph is recorded and no module is called, which at the
paper's batch of 32 is most of what the step costs beyond its matrix products. The loss's
gradients with respect to the critic's outputs, exact for a power-of-two batch:

    ∂J_Q/∂Q(s, a) = (Q(s, a) − y) / B,    ∂J_μ/∂Q(s, μ(s)) = −1 / B.

``tests/unit/test_ddpg_fast.py`` holds the parameters, Adam's moments and the statistics after
several updates bit for bit equal to the autograd update. :func:`make_numpy_step` runs the same
passes in NumPy (``update='numpy'``; to float rounding, faster where MKL's reproducible branch
is slow). ``ddpg.py`` reaches this module through :func:`choose_step`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor, nn

from policylab.nn import fastmlp
from policylab.nn.qnets import DeterministicActor, EnsembleQ, adam_step, polyak_tensors

if TYPE_CHECKING:  # types only: the algorithm file imports this module, not the reverse
    from policylab.algos.ddpg import Config
    from policylab.data.replay import ReplayBatch

Step = Callable[["ReplayBatch"], Tensor]


def _critic_code(critic: EnsembleQ) -> int | None:
    """The critic's activation as fastmlp's code (1 ReLU, 2 tanh), None where unsupported."""
    code = fastmlp.activation_code(type(critic.activation))
    return code if code and critic.k == 1 else None


def supports(actor: nn.Module, critic: nn.Module) -> bool:
    """True where :func:`make_step` computes the autograd update: a :class:`DeterministicActor`
    whose torso ``fastmlp.supports`` and a one-member :class:`EnsembleQ` with ReLU or tanh."""
    return (isinstance(actor, DeterministicActor) and fastmlp.supports(actor.net)
            and isinstance(critic, EnsembleQ) and _critic_code(critic) is not None)


def _critic_forward(critic: EnsembleQ, code: int, x: Tensor) -> tuple[Tensor, list[Tensor]]:
    """``EnsembleQ.forward`` on ``x = [s, a]`` ``(B, in)`` with its own ops; returns the
    output ``(1, B, 1)`` and each layer's input (the first as the expanded ``(1, B, in)``)."""
    h = x.expand(1, *x.shape)
    inputs = []
    last = len(critic.layers) - 1
    for i, layer in enumerate(critic.layers):
        inputs.append(h)
        h = torch.baddbmm(layer.bias, h, layer.weight)
        if i < last:
            h = torch.relu(h) if code == 1 else torch.tanh(h)
    return h, inputs


def _critic_backward(critic: EnsembleQ, code: int, inputs: list[Tensor], grad: Tensor,
                     weights: bool) -> Tensor | None:
    """baddbmm's backward down the critic from ``grad = ∂L/∂Q`` ``(1, B, 1)``: sets each
    layer's ``.grad`` (``weights=True``; autograd's ``bmm(xᵀ, δ)`` and ``δ.sum(1)``), or
    returns ∂L/∂x ``(B, in)`` of the first layer's input (``weights=False``: the frozen pass,
    whose weights autograd treats as constants)."""
    delta = grad
    for i in range(len(critic.layers) - 1, -1, -1):
        layer = critic.layers[i]
        if i < len(critic.layers) - 1:
            h = inputs[i + 1]  # this layer's activation output
            delta = (torch.ops.aten.threshold_backward(delta, h, 0.0) if code == 1
                     else torch.ops.aten.tanh_backward(delta, h))
        if weights:
            layer.weight.grad = inputs[i].transpose(1, 2).bmm(delta)
            layer.bias.grad = delta.sum(1, keepdim=True)
        if i > 0 or not weights:  # the J_Q pass needs no gradient of its data
            delta = delta.bmm(layer.weight.transpose(1, 2))
    return None if weights else delta.sum(0)


def make_step(actor: DeterministicActor, actor_target: DeterministicActor, critic: EnsembleQ,
              critic_target: EnsembleQ, opt: torch.optim.Optimizer,
              actor_opt: torch.optim.Optimizer | None, tau: float) -> Step:
    """``step(batch) -> STATS``: one DDPG update (``ddpg.update``'s loop body) on ``batch``.

    The caller checks :func:`supports`. Parameters, Adam states and targets are updated in place,
    as the autograd update does, so checkpoints and the two paths stay interchangeable.
    """
    code = _critic_code(critic)
    t_code = _critic_code(critic_target)
    assert code is not None and t_code is not None, "make_step needs supports(actor, critic)"
    # Polyak over both pairs in one foreach call, the parameters listed once
    targets = [*critic_target.parameters(), *actor_target.parameters()]
    onlines = [*critic.parameters(), *actor.parameters()]

    @torch.no_grad()
    def step(b: ReplayBatch) -> Tensor:
        # y = r + γ (1 − terminated) Q_θ̄(s', μ_φ̄(s'))
        mu_next = torch.tanh(fastmlp.mlp_forward(actor_target.net, b.next_obs)[0])
        q_next = _critic_forward(critic_target, t_code, torch.cat([b.next_obs, mu_next], -1))[0]
        y = b.rew + b.discount * (1.0 - b.terminated) * q_next.squeeze(-1)[0]
        # J_Q through Q(s, a)
        q_out, q_in = _critic_forward(critic, code, torch.cat([b.obs, b.act], -1))
        q = q_out.squeeze(-1)[0]
        # J_μ through the frozen critic at μ(s). Two B-row passes as the reference runs them,
        # not one 2B-row pass: MKL's small-matrix kernels round a row differently with other
        # rows beside it (measured: equal bits at 400-300 × 32, not at 32-24 × 16), for ~3 %
        n = q.shape[0]
        pre, tape = fastmlp.mlp_forward(actor.net, b.obs)
        mu = torch.tanh(pre)
        p_out, p_in = _critic_forward(critic, code, torch.cat([b.obs, mu], -1))
        q_pi = p_out.squeeze(-1)[0]
        d = q - y
        q_loss = 0.5 * d.pow(2).mean()
        pi_loss = -q_pi.mean()
        # autograd's chain for ½ mean(d²): (1/B · ½) · 2d; for −mean: −(1/B)
        inv_b = torch.ones((), dtype=q.dtype) / n
        _critic_backward(critic, code, q_in, ((inv_b * 0.5) * (2.0 * d)).view(1, n, 1),
                         weights=True)
        g_x = _critic_backward(critic, code, p_in, (-inv_b).expand(1, n, 1).contiguous(),
                               weights=False)
        assert g_x is not None
        g_mu = torch.ops.aten.tanh_backward(g_x[:, b.obs.shape[1]:], mu)
        fastmlp.mlp_backward(tape, g_mu)
        adam_step(opt)
        if actor_opt is not None:
            adam_step(actor_opt)
        polyak_tensors(targets, onlines, tau)
        return torch.stack([q_loss, pi_loss, q.mean()])

    return step


def _numpy_views(actor: DeterministicActor, critic: EnsembleQ) -> tuple[list, list]:
    """(actor, critic) as fastmlp's NumPy layers ``(Wᵀ (in, out), b, code)``, zero-copy views of
    the parameters (in-place Adam steps and ``load_state_dict`` show through)."""
    a = fastmlp.numpy_layers(actor.net)
    code = _critic_code(critic)
    last = len(critic.layers) - 1
    c = [(layer.weight.detach().numpy()[0], layer.bias.detach().numpy()[0, 0],
          0 if i == last else code) for i, layer in enumerate(critic.layers)]
    return a, c


def make_numpy_step(actor: DeterministicActor, actor_target: DeterministicActor,
                    critic: EnsembleQ, critic_target: EnsembleQ, opt: torch.optim.Optimizer,
                    actor_opt: torch.optim.Optimizer | None, tau: float) -> Step:
    """``step(batch) -> STATS`` as :func:`make_step`, the passes in NumPy
    (:func:`policylab.nn.fastmlp.numpy_layers_forward` / ``numpy_layers_backward``), Adam and
    Polyak on the torch tensors as before.

    Not the same bits as the autograd update: NumPy's OpenBLAS (one AVX2 kernel,
    ``policylab.numerics``) orders the products' additions differently from MKL, so gradients
    agree to float32 rounding (~3e-7 of their norm against float64, as autograd's own), except
    where a ReLU pre-activation within rounding of 0 switches a unit on one path only. What it buys:
    MKL's reproducible branch (``MKL_CBWR=COMPATIBLE,STRICT``) runs these 32-row products ~3×
    slower than OpenBLAS's Haswell kernel, which is itself the same on every AVX2 machine.
    """
    params = [*critic.parameters(), *actor.parameters()]
    # the gradients' own buffers, reused every step (adam_step drops .grad after use)
    grads = [np.zeros(tuple(p.shape), np.float32) for p in params]
    n_c = 2 * len(critic.layers)
    c_grads = [(grads[2 * i][0].T, grads[2 * i + 1][0, 0]) for i in range(len(critic.layers))]
    a_grads = [(grads[n_c + 2 * i], grads[n_c + 2 * i + 1])
               for i in range((len(params) - n_c) // 2)]
    grad_tensors = [torch.from_numpy(g) for g in grads]
    targets = [*critic_target.parameters(), *actor_target.parameters()]
    views: dict[str, Any] = {}

    def layers() -> tuple[list, list, list, list]:
        ptrs = tuple(p.data_ptr() for p in (*params, *targets))
        if views.get("ptrs") != ptrs:  # rebuilt where a tensor moved (.to(), reassigned .data)
            views["ptrs"] = ptrs
            views["online"] = _numpy_views(actor, critic)
            views["target"] = _numpy_views(actor_target, critic_target)
        return (*views["online"], *views["target"])

    @torch.no_grad()
    def step(b: ReplayBatch) -> Tensor:
        a_l, c_l, at_l, ct_l = layers()
        obs, act, nxt = b.obs.numpy(), b.act.numpy(), b.next_obs.numpy()
        n, o_dim = obs.shape
        mu_next = np.tanh(fastmlp.numpy_layers_forward(at_l, nxt))
        q_next = fastmlp.numpy_layers_forward(ct_l, np.concatenate([nxt, mu_next], 1))[:, 0]
        y = b.rew.numpy() + b.discount.numpy() * (1.0 - b.terminated.numpy()) * q_next
        x_q = np.concatenate([obs, act], 1)
        tape_q = [x_q]
        q = fastmlp.numpy_layers_forward(c_l, x_q, tape_q)[:, 0]
        tape_a = [obs]
        mu = np.tanh(fastmlp.numpy_layers_forward(a_l, obs, tape_a))
        x_p = np.concatenate([obs, mu], 1)
        tape_p = [x_p]
        q_pi = fastmlp.numpy_layers_forward(c_l, x_p, tape_p)[:, 0]
        d = q - y
        stats = torch.tensor([0.5 * float(np.dot(d, d)) / n, -float(q_pi.mean()),
                              float(q.mean())])
        fastmlp.numpy_layers_backward(c_l, c_grads, tape_q, (d / np.float32(n))[:, None])
        # the frozen pass: ∂J_μ/∂x down to the critic's input, no weight gradients
        g_x = fastmlp.numpy_layers_backward(c_l, None, tape_p,
                                            np.full((n, 1), -1.0 / n, np.float32))
        g_pre = g_x[:, o_dim:] * (1.0 - mu * mu)  # through μ = tanh(·)
        fastmlp.numpy_layers_backward(a_l, a_grads, tape_a, g_pre)
        for p, g in zip(params, grad_tensors):
            p.grad = g
        adam_step(opt)
        if actor_opt is not None:
            adam_step(actor_opt)
        polyak_tensors(targets, params, tau)
        return stats

    return step


def choose_step(cfg: Config, nets: tuple, opt: torch.optim.Optimizer,
                actor_opt: torch.optim.Optimizer | None) -> Step | None:
    """The written-out step for ``nets = (actor, actor_target, critic, critic_target)`` where
    :func:`supports` holds: ``cfg.update`` 'auto' :func:`make_step` (torch, bit for bit),
    'numpy' :func:`make_numpy_step` (NumPy, to float rounding); None for 'autograd' or other
    networks (then ``ddpg.py``'s autograd update runs)."""
    actor, actor_target, critic, critic_target = nets
    if cfg.update == "autograd" or not supports(actor, critic):
        return None
    if cfg.update == "numpy" and all(p.device.type == "cpu" and p.dtype == torch.float32
                                     for p in (*actor.parameters(), *critic.parameters())):
        return make_numpy_step(actor, actor_target, critic, critic_target, opt, actor_opt,
                               cfg.tau)
    return make_step(actor, actor_target, critic, critic_target, opt, actor_opt, cfg.tau)
