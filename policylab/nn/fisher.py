"""Fisher-vector products of an MLP policy in closed form, the speed path beside
:func:`policylab.optim.trust_region.fisher_vector_product` (double backprop through the KL).

At θ_old the Hessian of the mean KL(π_old ‖ π_θ) is the Fisher matrix, and for a policy whose
distribution parameters are an MLP's output y = f_θ(s) it has the Gauss-Newton form

    F = E_s[ J_sᵀ M_s J_s ]  (+ the σ block of a Gaussian),

with J_s = ∂y/∂θ and M_s the Hessian of the KL in y at y_old:

- Categorical (y the logits, p = softmax y): M = diag(p) − p pᵀ;
- diagonal Gaussian with a state-independent log σ (y the mean): M = diag(1/σ²), and the
  log σ block is 2·I with no cross terms (∂²KL/∂μ∂log σ = 0 at θ_old).

So F v = E_s[J_sᵀ (M_s (J_s v))]: one forward-mode pass through the network (J v,
:func:`policylab.nn.fastmlp.mlp_jvp`) and one backward pass (Jᵀ u,
:func:`~policylab.nn.fastmlp.mlp_backward`), both on activations taped once per update, where
double backprop traverses the KL's gradient graph again for every product. The products are
exact (equal to the autograd ones up to rounding; tested in float64). Policies of any other
form (recurrent, a state-dependent σ, other activations) return None here and keep autograd.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from policylab.errors import ConfigError
from policylab.nn import fastmlp

FVP_MODES = ("auto", "autograd", "closed_form")
"""The ``fvp`` option of TRPO, TNPG and Q-Prop."""


def closed_form_fvp(policy: object, obs: Tensor, params: Sequence[Tensor],
                    damping: float) -> Callable[[Tensor], Tensor] | None:
    """v ↦ (F + damping·I) v for ``policy`` (an :class:`~policylab.nn.actor_critic.ActorCritic`
    with a plain-MLP actor) at its current parameters on ``obs`` ``(B, *obs_shape)``, with v
    laid out as ``params`` (its ``actor_parameters()``); None where the closed form does not
    apply. Valid while the parameters keep their current values.

    Shapes: v ``(P,)`` → ``(P,)``.
    """
    from policylab.nn.actor_critic import ActorCritic

    if not isinstance(policy, ActorCritic) or type(policy).dist is not ActorCritic.dist:
        return None  # a subclass that reshapes the distribution (e.g. a tanh-bounded mean)
    net = getattr(policy, "_actor_net", None)
    head = getattr(policy, "pi", None)
    if net is None or head is None or not isinstance(obs, Tensor) or not fastmlp.supports(net):
        return None
    discrete = bool(getattr(policy, "discrete", False))
    log_std = None if discrete else getattr(head, "log_std", None)
    if not discrete and not (isinstance(log_std, torch.nn.Parameter) and log_std.ndim == 1):
        return None
    net_params = list(net.parameters())
    expected = net_params + ([] if log_std is None else [log_std])
    if sorted(map(id, params)) != sorted(map(id, expected)):
        return None  # another parameter set (a shared critic torso, extra modules)
    # where each of ``params`` sits: in the network's flat vector, or the log σ block (-1)
    net_offset, off = {}, 0
    for p in net_params:
        net_offset[id(p)] = off
        off += p.numel()
    n_net = off
    layout = [(net_offset.get(id(p), -1), p.numel()) for p in params]
    with torch.no_grad():
        x = policy._flat(obs)  # type: ignore[attr-defined]
        y, tape = fastmlp.mlp_forward(net, x)
        n = x.shape[0]
        if discrete:
            prob = torch.softmax(y, dim=-1)
        else:
            inv_var = torch.exp(-2.0 * log_std.detach())  # type: ignore[union-attr]

    def fvp(v: Tensor) -> Tensor:
        with torch.no_grad():
            v = v.detach()
            parts = v.split([size for _, size in layout])
            v_net = torch.empty(n_net, dtype=v.dtype, device=v.device)
            for (start, size), part in zip(layout, parts):
                if start >= 0:
                    v_net[start:start + size] = part
            jv = fastmlp.mlp_jvp(tape, v_net)  # (B, out)
            if discrete:
                mjv = prob * (jv - (prob * jv).sum(-1, keepdim=True))
            else:
                mjv = jv * inv_var
            f_net = fastmlp.mlp_backward(tape, mjv / n, set_grad=False)
            out = [f_net[start:start + size] if start >= 0 else 2.0 * part
                   for (start, size), part in zip(layout, parts)]
            return torch.cat(out) + damping * v

    return fvp


def choose_fvp(mode: str, policy: object, obs: Tensor, params: Sequence[Tensor],
               damping: float) -> Callable[[Tensor], Tensor] | None:
    """The product for a config's ``fvp`` option: None (autograd) for 'autograd', the closed
    form where it applies for 'auto', and for 'closed_form' the closed form or one sentence
    saying why it does not apply."""
    if mode == "autograd":
        return None
    fvp = closed_form_fvp(policy, obs, params, damping)
    if fvp is None and mode == "closed_form":
        raise ConfigError(
            "fvp='closed_form' needs a feed-forward MLP policy (Linear layers with tanh or ReLU) "
            "with a Categorical or state-independent Gaussian head; use fvp='auto' or "
            "'autograd' for this policy.")
    return fvp
