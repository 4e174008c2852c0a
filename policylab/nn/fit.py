"""Fitting a network to a batch: the critic's regression and the weighted maximum-likelihood fit.

Building blocks that several algorithms share (docs/architecture.md):

- :func:`fit_critic` / :func:`fit_recurrent_critic`: ``epochs`` passes of minibatch steps on
  ½ E[(V_φ(s) − V^targ)²] (:func:`value_loss`): the critic of TRPO, TNPG, Q-Prop, RWR and REINFORCE;
- :func:`fit_policy`: maximise the weighted log-likelihood −Σ u_t log π_θ(a_t|s_t) / Σ u_t
  (:func:`weighted_nll`) with L-BFGS or Adam: RWR's update and REPS's policy fit. The
  closed-form gradient of :mod:`policylab.nn.score` runs where it applies (the same loss and
  gradient to float rounding; ``tests/unit/test_score_closed_form.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from policylab.data import minibatches
from policylab.data.sequence import SequenceBatch, SequenceBuffer, sequence_minibatches
from policylab.nn.actor_critic import ActorCritic
from policylab.nn.score import ScoreResult, choose, numpy_dist, weighted_logp_backward


def value_loss(value: Tensor, v_target: Tensor) -> Tensor:
    """½ E[(V_φ(s) − V^targ)²].  Shapes: value, v_target ``(B,)``."""
    return 0.5 * (value - v_target).square().mean()


def weighted_nll(logp: Tensor, weights: Tensor) -> Tensor:
    """−Σ u_t log π_θ(a_t|s_t) / Σ u_t, the weighted maximum-likelihood loss.  Shapes: (B,)."""
    return -(weights * logp).sum() / weights.sum()


def fit_critic(policy: ActorCritic, opt: torch.optim.Optimizer, obs: Tensor, v_target: Tensor,
               epochs: int, num_minibatches: int = 1, *, batch_size: int | None = None) -> float:
    """Regress V_φ on the targets with ``epochs`` passes of minibatch Adam; returns the mean
    ½ (V − V^targ)² over all minibatches.  Minibatches of ``batch_size`` rows (the last one
    smaller), by default ``B // num_minibatches``.
    Shapes: obs ``(B, *obs_shape)``, v_target ``(B,)``."""
    n = obs.shape[0]
    if batch_size is None:
        batch_size = max(n // num_minibatches, 1)
    total, steps = 0.0, 0
    for _epoch in range(epochs):
        for idx in minibatches(n, batch_size):
            v_loss = value_loss(policy.value(obs[idx]), v_target[idx])
            opt.zero_grad(set_to_none=True)
            v_loss.backward()
            opt.step()
            total, steps = total + float(v_loss.detach()), steps + 1
    return total / max(steps, 1)


def fit_recurrent_critic(policy, opt: torch.optim.Optimizer, buf: SequenceBuffer, epochs: int,
                         num_minibatches: int) -> float:
    """:func:`fit_critic` for a recurrent critic: minibatches of whole env columns (pieces of
    columns, each from its stored critic carry, when there are more minibatches than columns),
    back-propagating through the recurrence."""
    total, steps = 0.0, 0
    for _epoch in range(epochs):
        for mb in buf.minibatches_seq(num_minibatches):
            v_loss = value_loss(policy.value(mb), mb.flat().v_target)
            opt.zero_grad(set_to_none=True)
            v_loss.backward()
            opt.step()
            total, steps = total + float(v_loss.detach()), steps + 1
    return total / max(steps, 1)


def fit_policy(cfg: Any, policy: ActorCritic, obs: Tensor, act: Tensor,
               weights: Tensor, *, passes: Callable[..., ScoreResult] | None = None) -> float:
    """Maximise the weighted log-likelihood of the batch: ``fit_iters`` L-BFGS iterations
    (strong-Wolfe line search) or Adam epochs.  Returns the final loss.

    ``passes`` replaces the L-BFGS evaluations' closed-form pass where that runs (a function
    with :func:`~policylab.nn.score.weighted_logp_backward`'s signature and result: RWR's and
    REPS's ``fit_passes='blocked'`` hands in :mod:`policylab.fast.lbfgs_passes`'s); None is
    ``weighted_logp_backward`` itself.

    Shapes: obs (B, *obs_shape), act (B, *act_shape), weights (B,).  For a recurrent policy
    ``obs`` is the rollout's :class:`~policylab.data.sequence.SequenceBatch` of whole env
    columns whose ``adv`` holds the weights; Adam then steps on groups of whole columns (at
    most one column per minibatch).
    """
    params = policy.actor_parameters()
    # the speed path: the same loss and gradient, the backward written out (policylab.nn.score)
    closed = (not isinstance(obs, SequenceBatch)
              and choose(getattr(cfg, "gradient", "autograd"), policy))
    if cfg.optimizer == "lbfgs":
        opt = torch.optim.LBFGS(params, lr=1.0, max_iter=cfg.fit_iters,
                                line_search_fn="strong_wolfe")
        coef = weights / weights.sum()  # −Σ u_t log π_t / Σ u_t = −Σ c_t log π_t
        backward = passes or weighted_logp_backward

        def closure() -> Tensor:
            opt.zero_grad(set_to_none=True)
            if closed:
                return torch.tensor(backward(policy, obs, act, coef).loss)
            loss = weighted_nll(policy.dist(obs).log_prob(act), weights)
            loss.backward()
            return loss

        opt.step(closure)
    else:
        opt = torch.optim.Adam(params, lr=cfg.learning_rate)
        for _ in range(cfg.fit_iters):
            if isinstance(obs, SequenceBatch):  # recurrent: groups of whole env columns
                n_mb = min(obs.obs.shape[1], -(-len(weights) // cfg.batch_size))
                for mb in sequence_minibatches(obs, n_mb):
                    b = mb.flat()
                    loss = weighted_nll(policy.dist(mb).log_prob(b.act), b.adv)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                continue
            for idx in minibatches(len(weights), cfg.batch_size):
                opt.zero_grad(set_to_none=True)
                if closed:
                    w = weights[idx]
                    weighted_logp_backward(policy, obs[idx], act[idx], w / w.sum())
                else:
                    loss = weighted_nll(policy.dist(obs[idx]).log_prob(act[idx]), weights[idx])
                    loss.backward()
                opt.step()
    with torch.no_grad():
        dist = numpy_dist(policy, obs) if closed else policy.dist(obs)
        return float(weighted_nll(dist.log_prob(act), weights))
