"""Natural-gradient machinery for TNPG and TRPO (Schulman et al. 2015, appendix C).

TRPO maximises the surrogate L(θ) subject to KL(π_old ‖ π_θ) ≤ δ.  With g = ∇_θ L and F the
Fisher matrix (the Hessian of the mean KL at θ_old), one update is

1. s ≈ F⁻¹ g by conjugate gradient, using only Fisher-vector products F v;
2. β = sqrt(2δ / (sᵀ F s)) ≈ sqrt(2δ / (gᵀ F⁻¹ g)) so that ½ (βs)ᵀ F (βs) = δ;
3. a backtracking line search along the full step βs until the surrogate improves and the
   KL constraint holds.

Parameters move as one flat vector: :func:`flat_params` / :func:`set_flat_params`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import NamedTuple

import torch
from torch import Tensor, nn

Params = nn.Module | Iterable[Tensor]
"""A module (all its parameters) or an explicit iterable of parameter tensors."""


def _params(params: Params) -> list[Tensor]:
    return list(params.parameters()) if isinstance(params, nn.Module) else list(params)


def flat_params(params: Params) -> Tensor:
    """θ as one detached vector ``(P,)``, P = total number of parameter entries."""
    return torch.cat([p.detach().reshape(-1) for p in _params(params)])


def set_flat_params(params: Params, flat: Tensor) -> None:
    """Copy ``flat`` ``(P,)`` into the parameters in place (no autograd history).

    Raises:
        ValueError: if ``flat`` does not have exactly P entries.
    """
    ps = _params(params)
    total = sum(p.numel() for p in ps)
    if flat.numel() != total:
        raise ValueError(f"flat vector has {flat.numel()} entries but the parameters have {total}.")
    with torch.no_grad():
        offset = 0
        for p in ps:
            n = p.numel()
            p.copy_(flat[offset : offset + n].view_as(p))
            offset += n


def flat_grad(
    y: Tensor,
    params: Params,
    retain_graph: bool | None = None,
    create_graph: bool = False,
) -> Tensor:
    """∇_θ y for a scalar ``y`` as one vector ``(P,)``; parameters ``y`` does not use give 0.

    ``create_graph=True`` keeps the gradient differentiable (for Hessian-vector products);
    ``retain_graph`` defaults to ``create_graph``, as in ``torch.autograd.grad``.
    """
    ps = _params(params)
    grads = torch.autograd.grad(
        y, ps, retain_graph=retain_graph, create_graph=create_graph, allow_unused=True
    )
    return torch.cat(
        [(torch.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(grads, ps)]
    )


def conjugate_gradient(
    Avp: Callable[[Tensor], Tensor],
    b: Tensor,
    iters: int = 10,
    residual_tol: float = 1e-10,
) -> Tensor:
    """Approximately solve A x = b for symmetric positive-definite A given only v ↦ A v.

    Starting at x₀ = 0, r₀ = p₀ = b, for k = 0, 1, …:
        α = rᵀr / pᵀAp;   x ← x + α p;   r' = r − α A p;
        p ← r' + (r'ᵀr' / rᵀr) p
    stopping after ``iters`` products or once rᵀr < ``residual_tol`` (squared residual norm).
    Exact after dim(b) iterations in exact arithmetic.

    Shapes: b ``(P,)``; returns x ``(P,)``.
    """
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r.dot(r)
    for _ in range(iters):
        if rr < residual_tol:
            break
        Ap = Avp(p)
        alpha = rr / p.dot(Ap)
        x += alpha * p
        r -= alpha * Ap
        rr_new = r.dot(r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def fisher_vector_product(
    kl_fn: Callable[[], Tensor],
    params: Params,
    damping: float = 0.1,
) -> Callable[[Tensor], Tensor]:
    """v ↦ (∇²_θ KL + damping·I) v by double backprop (Pearlmutter's trick).

    ``kl_fn()`` returns the mean KL(π_old ‖ π_θ) as a scalar, with π_old detached (e.g.
    ``dist(obs).detach().kl(dist(obs)).mean()``); at θ = θ_old its Hessian is the Fisher
    matrix F.  The gradient ∇KL is computed once here, with ``create_graph=True``, and each
    product differentiates ∇KL · v again:

        F v = ∇_θ (∇_θ KL · v)

    The returned function is only valid while the parameters keep the values they had when
    this was called.

    Shapes: v ``(P,)`` → ``(P,)``, detached.
    """
    ps = _params(params)
    grad_kl = flat_grad(kl_fn(), ps, retain_graph=True, create_graph=True)  # (P,)

    def fvp(v: Tensor) -> Tensor:
        hv = flat_grad(grad_kl.dot(v.detach()), ps, retain_graph=True)
        return hv.detach() + damping * v

    return fvp


class NaturalGradient(NamedTuple):
    """The natural-gradient direction of an objective under a KL metric (see
    :func:`natural_gradient`).  Shapes: g, step_dir ``(P,)``."""

    g: Tensor
    """∇_θ L at θ_old."""
    step_dir: Tensor
    """s ≈ F⁻¹ g by conjugate gradient."""
    sFs: float
    """sᵀ F s (damped F): the step β·s has quadratic KL ½ β² sᵀFs."""
    gFg: float
    """gᵀ s ≈ gᵀ F⁻¹ g (what :func:`natural_step_size` uses)."""


def natural_gradient(
    objective: Tensor,
    kl_fn: Callable[[], Tensor],
    params: Params,
    damping: float = 0.1,
    cg_iters: int = 10,
    residual_tol: float = 1e-10,
    fvp: Callable[[Tensor], Tensor] | None = None,
) -> NaturalGradient:
    """g = ∇_θ L, s ≈ (F + damping·I)⁻¹ g by ``cg_iters`` conjugate-gradient steps, and sᵀFs.

    The step shared by TNPG and TRPO before they choose a step length.  ``objective`` is the
    scalar L(θ) to *maximise*, built at the current parameters; ``kl_fn`` is as in
    :func:`fisher_vector_product`.  One extra Fisher-vector product gives sᵀFs. ``fvp``, when
    given, is the damped product to use instead of double backprop through ``kl_fn`` (the
    closed form of :mod:`policylab.nn.fisher`).
    """
    ps = _params(params)
    g = flat_grad(objective, ps)  # (P,)
    if fvp is None:
        fvp = fisher_vector_product(kl_fn, ps, damping)
    step_dir = conjugate_gradient(fvp, g, cg_iters, residual_tol)  # (P,)
    return NaturalGradient(g, step_dir, float(step_dir.dot(fvp(step_dir))), float(g.dot(step_dir)))


def natural_step_size(g: Tensor, step_dir: Tensor, max_kl: float) -> float:
    """β = sqrt(2δ / (gᵀ F⁻¹ g)), with F⁻¹g given as ``step_dir`` (from conjugate gradient).

    The full step β·``step_dir`` has quadratic KL ½ β² gᵀF⁻¹g = δ = ``max_kl``.  Returns 0.0
    when gᵀF⁻¹g ≤ 0 (a zero gradient: no step).

    Shapes: g, step_dir ``(P,)``.
    """
    gFg = float(g.dot(step_dir))
    if not gFg > 0.0:
        return 0.0
    return math.sqrt(2.0 * max_kl / gFg)


def backtracking_line_search(
    f: Callable[[Tensor], float | Tensor],
    x: Tensor,
    fullstep: Tensor,
    expected_improve: float | Tensor | None = None,
    max_backtracks: int = 15,
    ratio: float = 0.8,
    accept: Callable[[Tensor], bool] | None = None,
    accept_ratio: float = 0.1,
    f0: float | None = None,
) -> tuple[Tensor, bool, int]:
    """Try x + ratioᵏ·fullstep for k = 0, 1, …, max_backtracks − 1; keep the first that passes.

    ``f`` is a loss to minimise (e.g. the negated TRPO surrogate, setting the parameters to
    its argument first).  A candidate x_k = x + ratioᵏ·fullstep passes when

    - it improves: f(x) − f(x_k) > 0;
    - with ``expected_improve`` (the first-order improvement of the full step, −∇f·fullstep):
      (f(x) − f(x_k)) / (ratioᵏ · expected_improve) > ``accept_ratio``;
    - with ``accept``: ``accept(x_k)`` is true (TRPO: mean KL ≤ δ), evaluated after f(x_k).

    ``f0``, when given, is f(x) already known (no evaluation at x).

    Returns:
        ``(x_new, accepted, n_backtracks)``: the first passing candidate and k, or
        ``(x, False, max_backtracks)`` when none passes.  ``f``'s side effects are not undone:
        call ``set_flat_params(module, x_new)`` afterwards.
    """
    f0 = float(f(x)) if f0 is None else float(f0)
    frac = 1.0
    for k in range(max_backtracks):
        x_new = x + frac * fullstep
        improve = f0 - float(f(x_new))
        ok = improve > 0.0
        if ok and expected_improve is not None:
            expected = frac * float(expected_improve)
            ok = expected > 0.0 and improve / expected > accept_ratio
        if ok and accept is not None:
            ok = bool(accept(x_new))
        if ok:
            return x_new, True, k
        frac *= ratio
    return x, False, max_backtracks
