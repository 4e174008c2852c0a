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
memory for every elementwise pass: ~1.4× faster a pass on one core (benchmarks/paper_costs.py,
docs/bench.md). The weight gradients then sum in another order, so they equal the whole-batch
pass to float rounding, not bit for bit (a batch of at most one block is bit for bit the same;
tests/unit/test_lbfgs_passes.py). ``fit_passes='blocked'`` (a speed option of both algorithms,
outside a benchmark run's identity) selects it where the closed-form gradient runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from policylab.nn.actor_critic import ActorCritic
from policylab.nn.score import GRAD_MODES, ScoreResult, choose, numpy_dist, weighted_logp_backward

__all__ = ["BLOCK_ROWS", "FIT_PASSES", "GRAD_MODES", "blocked_logp_backward", "choose_fit",
           "fit_policy_blocked", "numpy_dist"]

FIT_PASSES = ("whole", "blocked")
"""The ``fit_passes`` option of RWR and REPS."""

BLOCK_ROWS = 2048
"""Rows per block: 1,024-4,096 ran alike at the paper's policy (8,192 slower: out of cache)."""


def choose_fit(cfg: Any, policy: Any, sequences: bool = False) -> tuple[bool, bool]:
    """(whether the closed-form gradient runs, whether its L-BFGS passes run in blocks): the
    config's ``gradient`` (``policylab.nn.score.choose``) and ``fit_passes`` options; blocks
    only for the L-BFGS fit of a feed-forward policy (``sequences``: a recurrent policy's whole
    env columns keep autograd)."""
    fast = not sequences and choose(cfg.gradient, policy)
    return fast, fast and cfg.fit_passes == "blocked" and cfg.optimizer == "lbfgs"


def blocked_logp_backward(policy: ActorCritic, obs: Tensor, act: Tensor, coef: Tensor,
                          ent_coef: float = 0.0, rows: int = BLOCK_ROWS) -> ScoreResult:
    """:func:`~policylab.nn.score.weighted_logp_backward` over row blocks, summed: writes ∂L/∂θ
    into ``.grad`` of every actor parameter (overwriting) and returns L and its parts.

    Shapes: obs ``(B, *obs_shape)``; act ``(B,)`` or ``(B, d)``; coef ``(B,)``.
    """
    B = obs.shape[0]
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


def fit_policy_blocked(cfg: Any, policy: ActorCritic, obs: Tensor, act: Tensor,
                       weights: Tensor, rows: int = BLOCK_ROWS) -> float:
    """:func:`policylab.nn.fit.fit_policy`'s L-BFGS fit (the same optimizer and settings:
    ``fit_iters`` iterations, step 1, strong-Wolfe line search) on :func:`blocked_logp_backward`.
    Returns the final weighted negative log-likelihood. Shapes as ``fit_policy``'s."""
    from policylab.nn.fit import weighted_nll

    opt = torch.optim.LBFGS(policy.actor_parameters(), lr=1.0, max_iter=cfg.fit_iters,
                            line_search_fn="strong_wolfe")
    coef = weights / weights.sum()  # −Σ u_t log π_t / Σ u_t = −Σ c_t log π_t

    def closure() -> Tensor:
        return torch.tensor(blocked_logp_backward(policy, obs, act, coef, rows=rows).loss)

    opt.step(closure)
    with torch.no_grad():
        return float(weighted_nll(numpy_dist(policy, obs).log_prob(act), weights))
