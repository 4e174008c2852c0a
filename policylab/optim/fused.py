"""One gradient step — forward, backward, global-norm clipping, Adam — as a single call.

Small policy networks on a CPU spend most of a gradient step in per-operation overhead, not in
arithmetic: an eager step of a 64-64 actor-critic on a batch of 256 runs ~2 ms, of which the
matrix products are a fraction. :func:`make_train_step` returns ``step(*tensors) -> aux`` that
does the whole update; with ``compile=True`` it is one ``torch.compile``-d functional graph
(``torch.func.grad`` of the loss, the clipping and the Adam update fused by Inductor), about 2–3×
faster on such networks.

Both paths update the module's parameters and the ``torch.optim.Adam`` state tensors
(``exp_avg``, ``exp_avg_sq``, ``step``) in place, with Adam's exact formula, so checkpoints,
resume and the eager path stay interchangeable:

    m ← β₁ m + (1 − β₁) g,   v ← β₂ v + (1 − β₂) g²,
    θ ← θ − lr/(1 − β₁ᵗ) · m / (√v / √(1 − β₂ᵗ) + ε),   g = ∇loss · min(1, c / ‖∇loss‖₂).

``loss_fn(module, *tensors) -> (loss, aux)`` must be a pure function of its inputs; ``aux`` is a
tensor of statistics returned detached.
"""

from __future__ import annotations

import warnings
import weakref
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn

LossFn = Callable[..., tuple[Tensor, Tensor]]


def _adam_group(opt: torch.optim.Optimizer) -> dict[str, Any]:
    if not isinstance(opt, torch.optim.Adam) or len(opt.param_groups) != 1:
        raise TypeError("make_train_step needs a torch.optim.Adam with one parameter group")
    g = opt.param_groups[0]
    if g["weight_decay"] or g["amsgrad"] or g["maximize"]:
        raise TypeError("make_train_step supports plain Adam (no weight decay, amsgrad, maximize)")
    return g


_STATE_CACHE: weakref.WeakKeyDictionary[torch.optim.Optimizer, tuple] = (
    weakref.WeakKeyDictionary())


def adam_state_lists(opt: torch.optim.Adam, params: list[Tensor]
                     ) -> tuple[list[Tensor], list[Tensor], list[Tensor]]:
    """Adam's (exp_avg, exp_avg_sq, step) lists for ``params``, created as ``torch.optim.Adam``
    creates them where missing. Cached per optimizer (building them is most of the overhead of
    a small network's step); rebuilt when the parameter set or the state tensors change
    (``load_state_dict`` replaces them)."""
    hit = _STATE_CACHE.get(opt)
    if (hit is not None and len(hit[0]) == len(params)
            and all(a is b for a, b in zip(hit[0], params))):
        st = opt.state.get(params[0])
        if st is not None and st.get("exp_avg") is hit[1][0]:
            return hit[1], hit[2], hit[3]
    for p in params:
        st = opt.state[p]
        if not st:
            st["step"] = torch.zeros((), dtype=torch.float32)
            st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    states = [opt.state[p] for p in params]
    lists = ([st["exp_avg"] for st in states], [st["exp_avg_sq"] for st in states],
             [st["step"] for st in states])
    _STATE_CACHE[opt] = (list(params), *lists)
    return lists


def make_train_step(module: nn.Module, loss_fn: LossFn, opt: torch.optim.Optimizer,
                    max_grad_norm: float | None, *, compile: bool = False,
                    functional: bool | None = None) -> Callable[..., Tensor]:
    """``step(*tensors) -> aux``: one clipped Adam step on ``loss_fn(module, *tensors)``.

    ``compile=True`` compiles the functional step (falling back to eager, with a warning, where
    ``torch.compile`` cannot run); ``functional=True`` without compile runs the same functional
    step uncompiled (used to test it against ``torch.optim.Adam``).
    """
    functional = compile if functional is None else functional
    group = _adam_group(opt)
    params = [p for p in module.parameters() if p.requires_grad]

    if not functional:
        def eager_step(*tensors: Tensor) -> Tensor:
            loss, aux = loss_fn(module, *tensors)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if max_grad_norm is not None:
                nn.utils.clip_grad_norm_(params, max_grad_norm, foreach=True)
            opt.step()
            return aux.detach()

        return eager_step

    names = [n for n, p in module.named_parameters() if p.requires_grad]
    beta1, beta2 = group["betas"]
    eps = group["eps"]

    def loss_of(flat: tuple[Tensor, ...], *tensors: Tensor) -> tuple[Tensor, Tensor]:
        with nn.utils.stateless._reparametrize_module(module, dict(zip(names, flat))):
            return loss_fn(module, *tensors)

    grad_fn = torch.func.grad(loss_of, has_aux=True)

    def functional_step(theta: list[Tensor], m: list[Tensor], v: list[Tensor], t: Tensor,
                        lr: Tensor, *tensors: Tensor) -> Tensor:
        grads, aux = grad_fn(tuple(theta), *tensors)
        if max_grad_norm is not None:
            norm = torch.linalg.vector_norm(torch.stack(
                [torch.linalg.vector_norm(g) for g in grads]))
            coef = torch.clamp(max_grad_norm / (norm + 1e-6), max=1.0)
            grads = [g * coef for g in grads]
        t.add_(1.0)
        bc1 = 1.0 - beta1 ** t
        bc2_sqrt = torch.sqrt(1.0 - beta2 ** t)
        for p, g, mi, vi in zip(theta, grads, m, v):
            mi.mul_(beta1).add_(g, alpha=1.0 - beta1)
            vi.mul_(beta2).addcmul_(g, g, value=1.0 - beta2)
            p.sub_(lr / bc1 * mi / (vi.sqrt() / bc2_sqrt + eps))
        return aux

    # cpp_wrapper: Inductor calls its kernels from generated C++ instead of Python, ~15% less
    # per-step overhead on these small graphs (measured on PPO's 64-64 actor-critic)
    compiled = (torch.compile(functional_step, dynamic=False, options={"cpp_wrapper": True})
                if compile else functional_step)
    state: dict[str, Any] = {"fallback": None}

    def lists() -> tuple[list[Tensor], list[Tensor], list[Tensor], list[Tensor]]:
        """θ, m, v and the step counters (building them costs ~50 µs a step on small nets:
        θ is cached until a parameter moves, the Adam lists by :func:`adam_state_lists`)."""
        theta = state.get("theta")
        if theta is None or theta[0].data_ptr() != params[0].data_ptr():
            theta = state["theta"] = [p.detach() for p in params]
        return (theta, *adam_state_lists(opt, params))

    def step(*tensors: Tensor) -> Tensor:
        if state["fallback"] is not None:
            return state["fallback"](*tensors)
        theta, m, v, steps = lists()
        # Adam keeps one step counter per parameter; they move together, so advance the first
        # inside the graph and copy it to the others.
        t = steps[0]
        lr = torch.tensor(float(opt.param_groups[0]["lr"]))
        try:
            with torch.no_grad():
                aux = compiled(theta, m, v, t, lr, *tensors)
        except Exception as e:  # no C++ compiler, unsupported platform, ...: stay correct
            warnings.warn(f"torch.compile failed ({type(e).__name__}: {e}); using the eager "
                          "train step", stacklevel=2)
            state["fallback"] = make_train_step(module, loss_fn, opt, max_grad_norm)
            return state["fallback"](*tensors)
        if len(steps) > 1:
            torch._foreach_copy_(steps[1:], [t] * (len(steps) - 1))
        return aux

    return step
