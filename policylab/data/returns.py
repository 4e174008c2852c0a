"""Generalised advantage estimation and discounted returns over a ``(T, N)`` rollout.

Time runs along axis 0 (``T`` steps), environments along axis 1 (``N`` copies).  Two flags
per step are kept apart, as everywhere in policylab:

- ``terminated_t`` — s_{t+1} is a true end: no bootstrap, V(s_{t+1}) = 0;
- ``truncated_t`` — a time limit: the episode is cut, but s_{t+1} (the real final observation)
  still has value, so we bootstrap from ``next_value_t = V(final_obs_t)``.

Either flag ends the episode, so the advantage recursion stops there (done = terminated ∨
truncated).  The step after the last one (t = T) is outside the rollout: A_T = 0 and the last
step bootstraps through its ``next_value``.

Every function accepts torch tensors (returns tensors) or numpy arrays (returns arrays).
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch
from torch import Tensor

Array = TypeVar("Array", Tensor, np.ndarray)


def _float_dtype(*xs: Tensor) -> torch.dtype:
    dtype = xs[0].dtype
    for x in xs[1:]:
        dtype = torch.promote_types(dtype, x.dtype)
    return dtype if dtype.is_floating_point else torch.get_default_dtype()


def _gae_torch(
    rew: Tensor,
    value: Tensor,
    next_value: Tensor,
    terminated: Tensor,
    truncated: Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[Tensor, Tensor]:
    dtype = _float_dtype(rew, value, next_value)
    rew, value, next_value = rew.to(dtype), value.to(dtype), next_value.to(dtype)
    terminated = terminated.to(dtype)
    done = torch.maximum(terminated, truncated.to(dtype))
    # δ_t = r_t + γ (1 − terminated_t) V(s'_{t+1}) − V(s_t)        — vectorised over (T, N)
    delta = rew + gamma * (1.0 - terminated) * next_value - value
    # A_t = δ_t + γλ (1 − done_t) A_{t+1},  A_T = 0                — backward over T only
    coef = (gamma * gae_lambda) * (1.0 - done)
    adv = torch.empty_like(delta)
    if delta.device.type == "cpu" and not delta.requires_grad:
        # the same recursion on NumPy views: ~1 µs per operation instead of ~4 for torch's
        d, c, a = delta.numpy(), coef.numpy(), adv.numpy()
        last_np = np.zeros(d.shape[1:], dtype=d.dtype)  # A_T = 0
        for t in range(d.shape[0] - 1, -1, -1):
            last_np *= c[t]
            last_np += d[t]
            a[t] = last_np
        return adv, adv + value
    last = delta.new_zeros(delta.shape[1:])  # A_T = 0
    for t in range(delta.shape[0] - 1, -1, -1):
        last = delta[t] + coef[t] * last
        adv[t] = last
    return adv, adv + value


def gae(
    rew: Array,
    value: Array,
    next_value: Array,
    terminated: Array,
    truncated: Array,
    gamma: float,
    gae_lambda: float,
) -> tuple[Array, Array]:
    """Generalised advantage estimation (Schulman et al. 2016, eq. 16) with truncation.

    δ_t = r_t + γ (1 − terminated_t) V(s'_{t+1}) − V(s_t),   V(s'_{t+1}) = ``next_value[t]``
    A_t = δ_t + γλ (1 − done_t) A_{t+1},   done_t = terminated_t ∨ truncated_t,   A_T = 0
    v_target_t = A_t + V(s_t)

    λ = 0 gives the one-step TD error, λ = 1 the Monte-Carlo return minus V(s_t) (bootstrapped
    at truncations and at the rollout end).

    Args:
        rew: r_t.
        value: V(s_t), the values of the observations that were acted on.
        next_value: V(final_obs_t), the value of the true next observation (before any
            autoreset); where ``terminated`` it is ignored.
        terminated, truncated: 0/1 floats or bools.
        gamma: discount γ.
        gae_lambda: λ ∈ [0, 1].

    Shapes: every input ``(T, N)``; returns ``adv, v_target`` of shape ``(T, N)``, torch tensors
    for tensor inputs and numpy arrays for numpy inputs.
    """
    if isinstance(rew, np.ndarray):
        adv, v_target = _gae_torch(
            *(torch.from_numpy(np.asarray(x)) for x in (rew, value, next_value)),
            torch.from_numpy(np.asarray(terminated)),
            torch.from_numpy(np.asarray(truncated)),
            gamma,
            gae_lambda,
        )
        return adv.numpy(), v_target.numpy()
    return _gae_torch(rew, value, next_value, terminated, truncated, gamma, gae_lambda)


def discounted_returns(
    rew: Array,
    terminated: Array,
    truncated: Array,
    gamma: float,
    next_value: Array | None = None,
) -> Array:
    """Reward-to-go within each episode: G_t = r_t + γ (1 − done_t) G_{t+1}, G_T = 0.

    With ``next_value`` (V(final_obs_t), ``(T, N)``), episodes cut by a time limit or by the end
    of the rollout are bootstrapped instead: at a step with truncated_t or t = T − 1, and not
    terminated_t, G_t = r_t + γ V(final_obs_t) (values at all other steps are ignored).
    Equivalently, :func:`gae` with λ = 1, zero V(s_t) and ``next_value`` kept only at those
    steps.

    Shapes: every input ``(T, N)``; returns G ``(T, N)`` (tensor or array like ``rew``).
    """
    if isinstance(rew, np.ndarray):
        nv = None if next_value is None else torch.from_numpy(np.asarray(next_value))
        out = discounted_returns(
            torch.from_numpy(rew),
            torch.from_numpy(np.asarray(terminated)),
            torch.from_numpy(np.asarray(truncated)),
            gamma,
            nv,
        )
        return out.numpy()
    zeros = torch.zeros_like(rew, dtype=_float_dtype(rew))
    if next_value is None:
        boot = zeros
    else:
        # bootstrap only where the episode was cut: a truncation or the rollout end
        cut = truncated.to(torch.bool).clone()
        if cut.shape[0]:
            cut[-1] = True
        boot = torch.where(cut, next_value.to(zeros.dtype), zeros)
    adv, _ = _gae_torch(rew, zeros, boot, terminated, truncated, gamma, 1.0)
    return adv


def normalize(adv: Array, eps: float = 1e-8) -> Array:
    """(A − mean A) / (std A + eps) over all elements (population std, so one element is safe).

    Shapes: any; returns the same shape and type.
    """
    if isinstance(adv, np.ndarray):
        return (adv - adv.mean()) / (adv.std() + eps)
    return (adv - adv.mean()) / (adv.std(correction=0) + eps)


def explained_variance(value: Tensor, v_target: Tensor) -> float:
    """1 − Var[V^targ − V] / Var[V^targ]: 1 for a perfect critic, ≤ 0 for one no better than a
    constant; NaN when the targets are constant.  Shapes: any, flattened."""
    y, v = v_target.flatten(), value.flatten()
    var_y = torch.var(y)
    return float(1.0 - torch.var(y - v) / var_y) if var_y > 0 else float("nan")
