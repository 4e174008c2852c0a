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
several updates bit for bit equal to the autograd update. ``ddpg.py`` reaches this module
through :func:`choose_step`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from policylab.nn import fastmlp
from policylab.nn.qnets import DeterministicActor, EnsembleQ, adam_step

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
    # Polyak over both pairs in one foreach call (per tensor the same lerp as qnets.polyak)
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
        if tau < 1.0:
            torch._foreach_lerp_(targets, onlines, tau)
        else:
            torch._foreach_copy_(targets, onlines)
        return torch.stack([q_loss, pi_loss, q.mean()])

    return step


def choose_step(cfg: Config, nets: tuple, opt: torch.optim.Optimizer,
                actor_opt: torch.optim.Optimizer | None) -> Step | None:
    """The closed-form step for ``nets = (actor, actor_target, critic, critic_target)`` where
    ``cfg.update == 'auto'`` and :func:`supports` holds, else None (then ``ddpg.py``'s autograd
    update runs)."""
    actor, actor_target, critic, critic_target = nets
    if cfg.update != "auto" or not supports(actor, critic):
        return None
    return make_step(actor, actor_target, critic, critic_target, opt, actor_opt, cfg.tau)
