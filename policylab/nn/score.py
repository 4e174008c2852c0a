"""The gradient of a weighted log-likelihood of an MLP policy in closed form, the speed path
beside autograd for REINFORCE, RWR and REPS.

All three minimise a loss linear in log π over a full batch of B samples,

    L(θ) = −Σ_i c_i log π_θ(a_i|s_i) − β · (1/B) Σ_i H[π_θ(·|s_i)]

(REINFORCE: c_i = Â_i / B; RWR and REPS: c_i = u_i / Σ_k u_k). For a policy whose distribution
parameters are an MLP's output y = f_θ(s) the gradient is ∂L/∂θ = J_θᵀ ∂L/∂y, with

- a diagonal Gaussian with a state-independent log σ (y the mean), z = (a − y)/σ:
  ∂L/∂y_i = −c_i z_i / σ,   ∂L/∂log σ = −Σ_i c_i (z_i² − 1) − β;
- a Categorical (y the logits, p = softmax y, e_a the one-hot action):
  ∂L/∂y_i = −c_i (e_{a_i} − p_i) + (β/B) p_i ⊙ (log p_i + H_i).

J_θᵀ u is the MLP's backward pass written out (δ_{l−1} = (δ_l W_l) ⊙ φ'(z_{l−1})), run by
:mod:`policylab.nn.fastmlp`'s one NumPy MLP (``numpy_layers_forward`` and
``numpy_layers_backward``): its BLAS runs these tall, thin products
(50,000 × 100 · 100 × 50) about twice as fast on one core as torch's, and nothing is recorded
for autograd. The numbers equal autograd's up to float rounding (the products sum in another
order; tests/unit/test_score_closed_form.py checks 1e-6 in float32 and 1e-12 in float64).
:func:`supports` says where it applies; anything else (recurrent policies, other activations,
a tanh-bounded mean) keeps autograd.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from policylab.errors import ConfigError
from policylab.nn import fastmlp

GRAD_MODES = ("auto", "autograd", "closed_form")
"""The ``gradient`` option of REINFORCE, RWR and REPS."""

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class ScoreResult(NamedTuple):
    """What one closed-form pass returns (Python floats)."""

    loss: float  # L, the weighted negative log-likelihood minus the entropy bonus
    nll: float  # −Σ c_i log π(a_i|s_i)
    entropy: float  # (1/B) Σ_i H_i


def _net(policy: Any) -> nn.Sequential | None:
    from policylab.nn.actor_critic import ActorCritic

    if not isinstance(policy, ActorCritic) or type(policy).dist is not ActorCritic.dist:
        return None  # a subclass that reshapes the distribution (e.g. a tanh-bounded mean)
    net = policy._actor_net
    if not fastmlp.supports(net):
        return None
    if not policy.discrete:
        log_std = getattr(policy.pi, "log_std", None)
        if not (isinstance(log_std, nn.Parameter) and log_std.ndim == 1):
            return None
    p0 = next(net.parameters())
    if p0.device.type != "cpu" or p0.dtype not in (torch.float32, torch.float64):
        return None
    return net


def supports(policy: Any) -> bool:
    """True for an :class:`~policylab.nn.actor_critic.ActorCritic` whose actor is a plain MLP
    (Linear layers with tanh or ReLU) with a Categorical or state-independent Gaussian head,
    on the CPU in float32 or float64."""
    return _net(policy) is not None


def choose(mode: str, policy: Any) -> bool:
    """Whether a config's ``gradient`` option takes the closed form: never for 'autograd',
    where it applies for 'auto', and for 'closed_form' always (or one sentence saying why it
    cannot)."""
    if mode == "autograd":
        return False
    ok = supports(policy)
    if not ok and mode == "closed_form":
        raise ConfigError(
            "gradient='closed_form' needs a feed-forward MLP policy (Linear layers with tanh or "
            "ReLU) with a Categorical or state-independent Gaussian head on the CPU; use "
            "gradient='auto' or 'autograd' for this policy.")
    return ok


def _layers(net: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """``[(Wᵀ (in, out), b (out,), activation code), …]``, :mod:`~policylab.nn.fastmlp`'s NumPy
    layers as views sharing the parameters' memory (in-place optimizer updates show through),
    in the parameters' own dtype (float32 or float64)."""
    return fastmlp.numpy_layers(net)


def forward(policy: Any, obs: Tensor) -> tuple[np.ndarray, list[np.ndarray]]:
    """The actor network's output y ``(B, out)`` and the tape ``[x, h_1, …, y]`` that
    :func:`~policylab.nn.fastmlp.numpy_layers_backward` reads."""
    net = _net(policy)
    assert net is not None, "score.forward needs a policy that score.supports()"
    layers = _layers(net)
    x = policy._flat(obs).detach().numpy().astype(layers[0][0].dtype, copy=False)
    tape = [x]
    y = fastmlp.numpy_layers_forward(layers, x, outputs=tape)
    return y, tape


def weighted_logp_backward(policy: Any, obs: Tensor, act: Tensor, coef: Tensor,
                           ent_coef: float = 0.0) -> ScoreResult:
    """Write ∂L/∂θ (module docstring) into ``.grad`` of every actor parameter (overwriting) and
    return L and its parts. The policy must :func:`supports`.

    Shapes: obs ``(B, *obs_shape)``; act ``(B,)`` (Discrete) or ``(B, d)``; coef ``(B,)``.
    """
    net = _net(policy)
    assert net is not None, "weighted_logp_backward needs a policy that score.supports()"
    layers = _layers(net)
    dtype = layers[0][0].dtype
    y, tape = forward(policy, obs)
    B = y.shape[0]
    c = coef.detach().numpy().astype(dtype, copy=False)
    ent_coef = float(ent_coef)
    if policy.discrete:
        z = y - y.max(axis=1, keepdims=True)
        lse = np.log(np.exp(z).sum(axis=1, keepdims=True))
        logp_all = z - lse  # (B, n) log p
        p = np.exp(logp_all)
        a = act.detach().numpy().astype(np.int64).reshape(B)
        logp = logp_all[np.arange(B), a]
        H = -(p * logp_all).sum(axis=1)  # (B,)
        grad_y = p * c[:, None]  # −c (e_a − p)
        grad_y[np.arange(B), a] -= c
        if ent_coef:
            grad_y += (ent_coef / B) * p * (logp_all + H[:, None])
        entropy = float(H.mean())
        log_std_grad = None
    else:
        log_std = policy.pi.log_std.detach().numpy()
        inv_std = np.exp(-log_std)
        zz = (act.detach().numpy().astype(dtype, copy=False) - y) * inv_std  # (B, d)
        sq = np.square(zz)
        logp = (-0.5 * sq - log_std).sum(axis=1) - _HALF_LOG_2PI * y.shape[1]
        grad_y = zz * (-c[:, None] * inv_std)
        log_std_grad = -(c @ (sq - 1.0)) - ent_coef
        entropy = float(log_std.sum() + (0.5 + _HALF_LOG_2PI) * y.shape[1])
    nll = -float(c @ logp)
    grads = [(np.empty((w_t.shape[1], w_t.shape[0]), dtype), np.empty(w_t.shape[1], dtype))
             for w_t, _, _ in layers]  # (∂W (out, in), ∂b) per layer, written by the backward
    fastmlp.numpy_layers_backward(layers, grads, tape, grad_y.astype(dtype, copy=False))
    for (lin, _), (gW, gb) in zip(fastmlp._layers(net) or [], grads):
        lin.weight.grad = torch.from_numpy(gW)
        lin.bias.grad = torch.from_numpy(gb)
    if log_std_grad is not None:
        policy.pi.log_std.grad = torch.from_numpy(
            np.ascontiguousarray(log_std_grad, dtype=dtype))
    return ScoreResult(nll - ent_coef * entropy, nll, entropy)


def numpy_dist(policy: Any, obs: Tensor) -> Any:
    """``policy.dist(obs)`` (detached) from the NumPy forward, for the statistics the speed
    paths log (KL, entropy) without a torch pass. The policy must :func:`supports`."""
    from policylab.nn.heads import Categorical, DiagGaussian

    y, _ = forward(policy, obs)
    if policy.discrete:
        return Categorical(torch.from_numpy(y))
    return DiagGaussian(torch.from_numpy(y), policy.pi.log_std.detach().clone())
