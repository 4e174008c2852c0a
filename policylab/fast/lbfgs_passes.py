"""RWR's and REPS's speed path: the full-batch L-BFGS fit's passes in row blocks.

Both fit the policy by maximising the weighted log-likelihood −Σ_t c_t log π_θ(a_t|s_t) over the
whole batch (:func:`policylab.nn.fit.fit_policy`), one closed-form loss-and-gradient pass
(:func:`policylab.nn.score.weighted_logp_backward`) per L-BFGS evaluation: at the paper's
50,000 rows × the 100-50-25 tanh policy, ~22 evaluations an RWR iteration and ~52 a REPS one
are nearly all of their time. The loss is a sum over rows, so its gradient is the sum of the
gradients of row blocks,

    ∂L/∂θ = Σ_b ∂L_b/∂θ,    L_b = −Σ_{t ∈ b} c_t log π_θ(a_t|s_t) − β (|b|/B) H̄_b,

and :func:`blocked_logp_backward` runs the same closed-form pass block by block (``BLOCK_ROWS``
rows), summing. A block's layers (2,048 × 175 floats) stay in the core's caches between the
forward, the tanh derivative and the backward, where the whole batch's (35 MB) streams through
memory for every elementwise pass: ~1.25× faster a pass on one core (69 against 87 ms at
50,000 rows; 1.1-1.3× an iteration's update in benchmarks/paper_costs.py; docs/bench.md).
The weight gradients then sum in another order, so they equal the whole-batch pass to float
rounding, not bit for bit (a batch of at most one block is bit for bit the same;
tests/unit/test_lbfgs_passes.py). ``fit_passes='blocked'`` (a speed option of both algorithms,
outside a benchmark run's identity) selects it where the closed-form gradient runs
(:func:`choose_fit`); the fit itself stays :func:`policylab.nn.fit.fit_policy`'s L-BFGS, which
takes the blocked pass as its ``passes``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from policylab.nn.actor_critic import ActorCritic
from policylab.nn.score import GRAD_MODES, ScoreResult, choose, numpy_dist, weighted_logp_backward

__all__ = ["BLOCK_ROWS", "FIT_PASSES", "GRAD_MODES", "blocked_logp_backward", "choose_fit",
           "numpy_dist"]

FIT_PASSES = ("whole", "blocked")
"""The ``fit_passes`` option of RWR and REPS."""

BLOCK_ROWS = 2048
"""Rows per block: 2,048-8,192 ran alike at the paper's policy (a pass 68-72 ms at 50,000
rows; 1,024: 77 ms, whole: 87-89 ms, min of 7 alternated on one core, docs/bench.md)."""


def choose_fit(cfg: Any, policy: Any, sequences: bool = False
               ) -> tuple[bool, Callable[..., ScoreResult] | None]:
    """(whether the closed-form gradient runs, the pass its L-BFGS fit runs or None): the
    config's ``gradient`` (``policylab.nn.score.choose``) and ``fit_passes`` options. The pass
    is :func:`blocked_logp_backward` only for the L-BFGS fit of a feed-forward policy
    (``sequences``: a recurrent policy's whole env columns keep autograd), handed to
    :func:`policylab.nn.fit.fit_policy` as its ``passes``; None keeps fit_policy's whole-batch
    pass."""
    fast = not sequences and choose(cfg.gradient, policy)
    blocked = fast and cfg.fit_passes == "blocked" and cfg.optimizer == "lbfgs"
    return fast, blocked_logp_backward if blocked else None


def blocked_logp_backward(policy: ActorCritic, obs: Tensor, act: Tensor, coef: Tensor,
                          ent_coef: float = 0.0, rows: int | None = None) -> ScoreResult:
    """:func:`~policylab.nn.score.weighted_logp_backward` over row blocks of ``rows`` rows
    (None: :data:`BLOCK_ROWS`), summed: writes ∂L/∂θ into ``.grad`` of every actor parameter
    (overwriting) and returns L and its parts.

    Shapes: obs ``(B, *obs_shape)``; act ``(B,)`` or ``(B, d)``; coef ``(B,)``.
    """
    B = obs.shape[0]
    rows = BLOCK_ROWS if rows is None else int(rows)
    params = list(policy.actor_parameters())
    total = [np.zeros(tuple(p.shape), dtype=p.detach().numpy().dtype) for p in params]
    loss = nll = entropy = 0.0
    for start in range(0, B, rows):
        stop = min(start + rows, B)
        share = (stop - start) / B  # the entropy bonus is a batch mean: each block its share
        part = weighted_logp_backward(policy, obs[start:stop], act[start:stop],
                                      coef[start:stop], ent_coef * share)
        for acc, p in zip(total, params):
            acc += p.grad.numpy()
        loss, nll, entropy = loss + part.loss, nll + part.nll, entropy + share * part.entropy
    for acc, p in zip(total, params):
        p.grad = torch.from_numpy(acc)
    return ScoreResult(loss, nll, entropy)
