r"""Exact policy quantities of a finite MDP: ρ^π, Q^π, A^π, η(π) and the softmax policy gradient.

Notation of seed 001 (slides 10-13, 23-25) and Sutton et al. (1999), "Policy gradient methods
for reinforcement learning with function approximation":

    discounted state distribution  ρ^π(s) = Σ_t γ^t Pr(s_t = s | s_0 ~ ρ0, π)
                                   ⇔  ρ^π = ρ0 + γ P_π^T ρ^π,  solved as (I − γ P_π^T) ρ^π = ρ0
                                   (unnormalised: Σ_s ρ^π(s) = 1 / (1 − γ))
    action value                    Q^π(s, a) = r(s, a) + γ Σ_s' P(s'|s, a) V^π(s')
    advantage                       A^π(s, a) = Q^π(s, a) − V^π(s),   Σ_a π(a|s) A^π(s, a) = 0
    objective                       η(π) = Σ_s ρ0(s) V^π(s) = Σ_{s,a} ρ^π(s) π(a|s) r(s, a)
    policy gradient theorem         ∇_θ η = Σ_s ρ^π(s) Σ_a ∇_θ π(a|s) Q^π(s, a)

For the tabular softmax policy π_θ(a|s) = exp θ_{s,a} / Σ_b exp θ_{s,b} (one logit per
state-action pair), ∂π(a|s)/∂θ_{s,b} = π(a|s)(1[a = b] − π(b|s)), so

    ∂η / ∂θ_{s,a} = ρ^π(s) π(a|s) A^π(s, a)                       (exact_policy_gradient)

This is the gradient of the *discounted* objective from ρ0, i.e. what REINFORCE estimates with
γ^t-weighted terms Σ_t γ^t ∇ log π(a_t|s_t) G_t (Williams 1992); the common estimator without the
γ^t factor follows a different (biased) direction (Thomas 2014).

With γ = 1 (episodic problems) ρ^π(s) is the expected number of visits to s before absorption;
absorbing states are given ρ^π = 0 (their reward is 0, so η and the gradient are unchanged).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from policylab.errors import MDPError
from policylab.tabular.dp import (
    _as_policy,
    _cannot_reach,
    _improper_error,
    bellman_backup,
    policy_evaluation,
    policy_matrices,
)
from policylab.tabular.mdp import TabularMDP

__all__ = [
    "discounted_state_distribution", "v_pi", "q_pi", "advantage", "objective",
    "softmax_policy", "exact_policy_gradient", "policy_probabilities",
]


def policy_probabilities(mdp: TabularMDP, policy: Any) -> np.ndarray:
    """π(a|s) as an (S, A) array, from an (S,) int policy (one-hot) or (S, A) probabilities."""
    pi = _as_policy(mdp, policy)
    if pi.ndim == 2:
        return pi
    out = np.zeros((mdp.num_states, mdp.num_actions))
    out[np.arange(mdp.num_states), pi] = 1.0
    return out


def discounted_state_distribution(mdp: TabularMDP, policy: Any,
                                  initial: Any = None) -> np.ndarray:
    """ρ^π (S,) = Σ_t γ^t Pr(s_t = s | ρ0, π), from (I − γ P_π^T) ρ = ρ0 (sums to 1/(1−γ)).

    ``initial`` overrides the MDP's ρ0. With γ = 1: expected visits before absorption
    (absorbing states get 0); MDPError if π never reaches an absorbing state from some state.
    """
    P_pi, _ = policy_matrices(mdp, policy)
    S = mdp.num_states
    rho0 = mdp.initial if initial is None else mdp.replace(initial=initial).initial
    if mdp.gamma < 1.0:
        M = sp.identity(S, format="csc") - mdp.gamma * P_pi.T.tocsc()
        return np.atleast_1d(spla.spsolve(M, rho0))
    absorbing = mdp.absorbing
    stuck = _cannot_reach(P_pi, absorbing)
    if stuck.any():
        raise _improper_error(mdp, int(np.flatnonzero(stuck)[0]), "this policy")
    idx = np.flatnonzero(~absorbing)
    rho = np.zeros(S)
    if len(idx):
        sub = P_pi[idx][:, idx]
        M = sp.identity(len(idx), format="csc") - sub.T.tocsc()
        rho[idx] = np.atleast_1d(spla.spsolve(M, rho0[idx]))
    return rho


def v_pi(mdp: TabularMDP, policy: Any) -> np.ndarray:
    """V^π (S,) by exact linear solve (alias of ``policy_evaluation(mdp, policy)``)."""
    return policy_evaluation(mdp, policy, method="exact")


def q_pi(mdp: TabularMDP, policy: Any) -> np.ndarray:
    """Q^π (S, A) = r + γ P V^π."""
    return np.ascontiguousarray(bellman_backup(mdp, v_pi(mdp, policy)))


def advantage(mdp: TabularMDP, policy: Any) -> np.ndarray:
    """A^π (S, A) = Q^π(s, a) − V^π(s)."""
    V = v_pi(mdp, policy)
    return np.ascontiguousarray(bellman_backup(mdp, V)) - V[:, None]


def objective(mdp: TabularMDP, policy: Any) -> float:
    """η(π) = Σ_s ρ0(s) V^π(s), the expected discounted return from the initial distribution."""
    return float(mdp.initial @ v_pi(mdp, policy))


def softmax_policy(theta: Any) -> np.ndarray:
    """π_θ(a|s) = exp θ_{s,a} / Σ_b exp θ_{s,b}. theta (S, A) → (S, A), rows sum to 1."""
    theta = np.asarray(theta, dtype=np.float64)
    if theta.ndim != 2 or not np.all(np.isfinite(theta)):
        raise MDPError(f"theta must be a finite (S, A) array of logits, got shape {theta.shape}; "
                       "pass one logit per state-action pair.")
    z = np.exp(theta - theta.max(axis=1, keepdims=True))  # shift for overflow safety
    return z / z.sum(axis=1, keepdims=True)


def exact_policy_gradient(mdp: TabularMDP, theta: Any) -> np.ndarray:
    """∇_θ η(π_θ) (S, A) for the tabular softmax policy: ∂η/∂θ_{s,a} = ρ^π(s) π(a|s) A^π(s, a).

    Exact up to the sparse linear solves for V^π and ρ^π (no sampling); check it with central
    finite differences of :func:`objective` ∘ :func:`softmax_policy`.
    """
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape != (mdp.num_states, mdp.num_actions):
        raise MDPError(f"theta has shape {theta.shape} but must be (S, A) = "
                       f"({mdp.num_states}, {mdp.num_actions}); pass one logit per pair.")
    pi = softmax_policy(theta)
    rho = discounted_state_distribution(mdp, pi)
    return rho[:, None] * pi * advantage(mdp, pi)
