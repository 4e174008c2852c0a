"""DQN's speed paths: the loss's gradient in closed form, and the train steps built on it.

:func:`policylab.algos.dqn.dqn_loss` (autograd) is DQN's definition; :func:`dqn_loss_grad`
writes its gradient with respect to the Q-network's outputs, so with
:mod:`policylab.nn.fastmlp`'s closed-form backward one step needs no autograd graph (~2× faster
on small networks). ``tests/unit/test_nn_fastmlp.py`` holds it equal to autograd on
``dqn_loss``. ``dqn.py`` reaches this module through :func:`choose_step`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from policylab.nn import fastmlp
from policylab.nn.qnets import QNetwork, adam_step
from policylab.optim.fused import make_train_step

if TYPE_CHECKING:  # types only: the algorithm file imports this module, not the reverse
    from policylab.algos.dqn import Config

Step = Callable[..., Tensor]


def dqn_loss_grad(q: Tensor, act: Tensor, y: Tensor, *, kind: str = "huber"
                  ) -> tuple[Tensor, Tensor]:
    """∂L/∂Q(s, ·) of ``dqn_loss`` in closed form, from the outputs q ``(B, n)``.

    With d = Q(s, a) − y, ∂L/∂Q(s, a) = clip(d, −1, 1) / B (Huber) or d / B (½x²), and 0 for
    the other actions. Returns (grad ``(B, n)``, [loss, mean Q(s, a)]).
    """
    q_sa = q.gather(1, act[:, None]).squeeze(1)
    d = q_sa - y
    if kind == "huber":
        g = d.clamp(-1.0, 1.0)
        # Huber(d) = g·(d − g/2) with g = clip(d, −1, 1): ½d² inside, |d| − ½ outside (a few
        # 64-element ops instead of smooth_l1_loss's ~30 µs)
        loss = torch.dot(g, d - 0.5 * g) / d.shape[0]
    else:
        g = d
        loss = 0.5 * torch.dot(d, d) / d.shape[0]
    grad = torch.zeros_like(q).scatter_(1, act[:, None], (g / d.shape[0])[:, None])
    return grad, torch.stack([loss, q_sa.mean()])


def choose_step(q_net: torch.nn.Module, opt: torch.optim.Optimizer, cfg: Config, loss_fn,
                steps_per_call: int = 1) -> Step | None:
    """A faster Adam train step ``step(obs, act, y) -> stats`` for ``q_net``, or None where
    none fits (then the algorithm file's eager autograd step runs).

    ``cfg.compile``: :func:`policylab.optim.fused.make_train_step` on ``loss_fn`` (taking
    ``steps_per_call`` minibatches per call); a plain-MLP :class:`QNetwork` (no dueling head):
    :func:`dqn_loss_grad` and :func:`policylab.nn.fastmlp.mlp_backward`, no autograd.
    """
    if cfg.optimizer != "adam":
        return None
    if cfg.compile:
        return make_train_step(q_net, loss_fn, opt, cfg.max_grad_norm, compile=True,
                               steps_per_call=steps_per_call)
    if isinstance(q_net, QNetwork) and not q_net.dueling and fastmlp.supports(q_net.q):
        # the same gradient without autograd: ~2× faster steps on small networks
        def step(o: Tensor, a: Tensor, y: Tensor) -> Tensor:
            q, tape = fastmlp.mlp_forward(q_net.q, o)
            grad, stats = dqn_loss_grad(q, a, y, kind=cfg.loss)
            flat_grad = fastmlp.mlp_backward(tape, grad)
            adam_step(opt, cfg.max_grad_norm, flat_grad)
            return stats

        return step
    return None
