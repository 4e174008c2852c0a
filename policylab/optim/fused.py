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
from typing import Any, NamedTuple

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


def _adam_states(opt: torch.optim.Adam, params: list[Tensor]) -> list[dict[str, Tensor]]:
    """``opt.state[p]`` for each parameter, created as ``torch.optim.Adam`` creates it where
    missing (step 0, zero moments)."""
    for p in params:
        st = opt.state[p]
        if not st:
            st["step"] = torch.zeros((), dtype=torch.float32)
            st["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            st["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
    return [opt.state[p] for p in params]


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
    states = _adam_states(opt, params)
    lists = ([st["exp_avg"] for st in states], [st["exp_avg_sq"] for st in states],
             [st["step"] for st in states])
    _STATE_CACHE[opt] = (list(params), *lists)
    return lists


class FlatState(NamedTuple):
    """θ, Adam's m and v as three flat vectors whose 64-byte-aligned segments *are* the
    parameters and the optimizer's ``exp_avg`` / ``exp_avg_sq`` tensors (zero padding between
    segments), and Adam's step counters."""

    theta: Tensor
    m: Tensor
    v: Tensor
    steps: list[Tensor]


_FLAT_CACHE: weakref.WeakKeyDictionary[torch.optim.Optimizer, tuple] = (
    weakref.WeakKeyDictionary())


ALIGN_BYTES = 64
"""Every segment of a flat vector starts on a 64-byte boundary, as a freshly allocated tensor
does: BLAS kernels may round differently for data at other offsets (MKL's small-matrix paths
did), and a reloaded agent's parameters are fresh tensors, so trained and reloaded agents must
see their parameters aligned alike to act alike."""


def aligned_offsets(numels: list[int], element_size: int) -> tuple[list[int], int]:
    """Start of each segment (in elements) with every start a multiple of ``ALIGN_BYTES``, and
    the total length including the zero padding between segments."""
    step = max(1, ALIGN_BYTES // element_size)
    offsets, off = [], 0
    for n in numels:
        offsets.append(off)
        off += -(-n // step) * step
    return offsets, off


def _is_flat(buf: Tensor | None, tensors: list[Tensor]) -> bool:
    """True where every tensor is the next aligned segment of ``buf``, in order."""
    if buf is None:
        return False
    offsets, _ = aligned_offsets([x.numel() for x in tensors], buf.element_size())
    base, size = buf.data_ptr(), buf.element_size()
    return all(x.data_ptr() == base + o * size and x.is_contiguous()
               for x, o in zip(tensors, offsets))


def _flatten_into(tensors: list[Tensor]) -> Tensor:
    """A new 64-byte-aligned flat vector holding ``tensors``' values at :func:`aligned_offsets`
    (zeros between them); leaves ``tensors`` untouched."""
    first = tensors[0]
    offsets, total = aligned_offsets([x.numel() for x in tensors], first.element_size())
    pad = ALIGN_BYTES // first.element_size()
    raw = torch.zeros(total + pad, dtype=first.dtype, device=first.device)
    shift = (-raw.data_ptr() % ALIGN_BYTES) // first.element_size()
    buf = raw[shift:shift + total]
    with torch.no_grad():
        for x, o in zip(tensors, offsets):
            buf[o:o + x.numel()].copy_(x.detach().reshape(-1))
    return buf


def flat_adam_state(opt: torch.optim.Adam, params: list[Tensor]) -> FlatState:
    """``params`` and their Adam moments moved into three flat vectors (done once; cached).

    Afterwards each parameter's ``.data`` and each ``exp_avg`` / ``exp_avg_sq`` is a view of
    its flat vector, so one fused kernel updates them all and a compiled step takes 3 tensor
    arguments instead of 3 per parameter (Dynamo checks a guard per argument on every call;
    on PPO's 64-64 actor-critic that was ~15% of a compiled step). Everything that holds the
    parameters or the optimizer sees the same values as before. Whatever re-points a tensor
    elsewhere (``opt.load_state_dict``, ``module.to()``) is noticed on the next call and moved
    back into a fresh flat vector; in-place updates (``load_state_dict`` of the module,
    ``opt.step()``) keep the layout.
    """
    hit = _FLAT_CACHE.get(opt)
    states = [opt.state.get(p) for p in params]
    if (hit is not None and len(hit[0]) == len(params)
            and all(a is b for a, b in zip(hit[0], params))):
        flat: FlatState = hit[1]
        if (_is_flat(flat.theta, params)
                and all(st is not None and "exp_avg" in st for st in states)):
            m_list = [st["exp_avg"] for st in states]
            v_list = [st["exp_avg_sq"] for st in states]
            if _is_flat(flat.m, m_list) and _is_flat(flat.v, v_list):
                return flat
    states = _adam_states(opt, params)
    theta = _flatten_into(params)
    m = _flatten_into([st["exp_avg"] for st in states])
    v = _flatten_into([st["exp_avg_sq"] for st in states])
    offsets, _ = aligned_offsets([p.numel() for p in params], theta.element_size())
    with torch.no_grad():
        for p, st, off in zip(params, states, offsets):
            n = p.numel()
            p.data = theta[off:off + n].view_as(p)
            st["exp_avg"] = m[off:off + n].view_as(p)
            st["exp_avg_sq"] = v[off:off + n].view_as(p)
    flat = FlatState(theta, m, v, [st["step"] for st in states])
    _FLAT_CACHE[opt] = (list(params), flat)
    return flat


def make_train_step(module: nn.Module, loss_fn: LossFn, opt: torch.optim.Optimizer,
                    max_grad_norm: float | None, *, compile: bool = False,
                    functional: bool | None = None,
                    steps_per_call: int = 1) -> Callable[..., Tensor]:
    """``step(*tensors) -> aux``: one clipped Adam step on ``loss_fn(module, *tensors)``.

    ``compile=True`` compiles the functional step (falling back to eager, with a warning, where
    ``torch.compile`` cannot run); ``functional=True`` without compile runs the same functional
    step uncompiled (used to test it against ``torch.optim.Adam``). The functional step keeps
    the parameters and Adam's moments in flat vectors (:func:`flat_adam_state`).

    ``steps_per_call = K > 1`` makes each call K consecutive steps: the last tensor argument
    is stacked ``(K, …)``, step ``j`` gets its row ``j`` (e.g. its minibatch's indices), and
    ``aux`` comes back stacked ``(K, …)``. Compiled, the K steps are one graph, so the call's
    fixed cost (guards, wrappers; ~0.1 ms) is paid once instead of K times, at the price of a
    K times larger graph to compile.
    """
    functional = compile if functional is None else functional
    group = _adam_group(opt)
    params = [p for p in module.parameters() if p.requires_grad]
    K = int(steps_per_call)
    if K < 1:
        raise ValueError(f"steps_per_call must be >= 1, got {steps_per_call}")

    if not functional:
        def eager_step(*tensors: Tensor) -> Tensor:
            loss, aux = loss_fn(module, *tensors)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if max_grad_norm is not None:
                nn.utils.clip_grad_norm_(params, max_grad_norm, foreach=True)
            opt.step()
            return aux.detach()

        if K == 1:
            return eager_step

        def eager_steps(*tensors: Tensor) -> Tensor:
            *shared, per_step = tensors
            return torch.stack([eager_step(*shared, row) for row in per_step])

        return eager_steps

    names = [n for n, p in module.named_parameters() if p.requires_grad]
    shapes = [p.shape for p in params]
    sizes = [p.numel() for p in params]
    offsets = (aligned_offsets(sizes, params[0].element_size())[0] if params else [])
    beta1, beta2 = group["betas"]
    eps = group["eps"]

    def loss_of(theta: Tensor, *tensors: Tensor) -> tuple[Tensor, Tensor]:
        # the flat vector's aligned segments (zero padding between them gets zero gradient,
        # so Adam leaves it at zero and the clipping norm is the parameters' own)
        views = [theta[o:o + n].view(s) for o, n, s in zip(offsets, sizes, shapes)]
        with nn.utils.stateless._reparametrize_module(module, dict(zip(names, views))):
            return loss_fn(module, *tensors)

    grad_fn = torch.func.grad(loss_of, has_aux=True)

    def adam_update(theta: Tensor, m: Tensor, v: Tensor, t: Tensor, lr: Tensor,
                    g: Tensor) -> None:
        if max_grad_norm is not None:
            g = g * torch.clamp(max_grad_norm / (torch.linalg.vector_norm(g) + 1e-6), max=1.0)
        t.add_(1.0)
        bc1 = 1.0 - beta1 ** t
        bc2_sqrt = torch.sqrt(1.0 - beta2 ** t)
        m.mul_(beta1).add_(g, alpha=1.0 - beta1)
        v.mul_(beta2).addcmul_(g, g, value=1.0 - beta2)
        theta.sub_(lr / bc1 * m / (v.sqrt() / bc2_sqrt + eps))

    def functional_step(theta: Tensor, m: Tensor, v: Tensor, t: Tensor, lr: Tensor,
                        *tensors: Tensor) -> Tensor:
        if K == 1:
            g, aux = grad_fn(theta, *tensors)
            adam_update(theta, m, v, t, lr, g)
            return aux
        *shared, per_step = tensors
        auxs = []
        for j in range(K):  # unrolled by Dynamo into one graph
            g, aux = grad_fn(theta, *shared, per_step[j])
            adam_update(theta, m, v, t, lr, g)
            auxs.append(aux)
        return torch.stack(auxs)

    # cpp_wrapper: Inductor calls its kernels from generated C++ instead of Python, ~15% less
    # per-step overhead on these small graphs (measured on PPO's 64-64 actor-critic)
    compiled = (torch.compile(functional_step, dynamic=False, options={"cpp_wrapper": True})
                if compile else functional_step)
    state: dict[str, Any] = {"fallback": None}

    def step(*tensors: Tensor) -> Tensor:
        if state["fallback"] is not None:
            return state["fallback"](*tensors)
        flat = flat_adam_state(opt, params)
        # Adam keeps one step counter per parameter; they move together, so advance the first
        # inside the graph and copy it to the others.
        t = flat.steps[0]
        lr = torch.tensor(float(opt.param_groups[0]["lr"]))
        try:
            with torch.no_grad():
                aux = compiled(flat.theta, flat.m, flat.v, t, lr, *tensors)
        except Exception as e:  # no C++ compiler, unsupported platform, ...: stay correct
            warnings.warn(f"torch.compile failed ({type(e).__name__}: {e}); using the eager "
                          "train step", stacklevel=2)
            state["fallback"] = make_train_step(module, loss_fn, opt, max_grad_norm,
                                                steps_per_call=K)
            return state["fallback"](*tensors)
        if len(flat.steps) > 1:
            torch._foreach_copy_(flat.steps[1:], [t] * (len(flat.steps) - 1))
        return aux

    return step
