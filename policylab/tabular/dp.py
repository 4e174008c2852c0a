r"""Dynamic programming on a :class:`TabularMDP`: Bellman operators, evaluation and planning.

Operators (seed 000 slides 16-27, seed 001 slides 14-16; Puterman 1994 ch. 6):

    Q = B V:     Q(s, a) = r(s, a) + γ Σ_s' P(s'|s, a) V(s')            (bellman_backup)
    T* V:        (T* V)(s) = max_a Q(s, a)                              (bellman_optimality)
    T^π V:       (T^π V)(s) = Σ_a π(a|s) Q(s, a)                        (bellman_expectation)

T* and T^π are γ-contractions in ‖·‖∞:  ‖T* U − T* V‖∞ ≤ γ ‖U − V‖∞, so value iteration
V_{k+1} = T* V_k converges geometrically to the unique fixed point V* for γ < 1.

Exact evaluation solves the linear Bellman equation  (I − γ P_π) V^π = r_π  with a sparse LU
(``scipy.sparse.linalg.spsolve``), where P_π(s, s') = Σ_a π(a|s) P(s'|s, a) and
r_π(s) = Σ_a π(a|s) r(s, a). With γ = 1, V^π = 0 on absorbing states and the system is solved on
the others; it is non-singular exactly when every state reaches an absorbing state under π.

Stopping rule of value iteration (Puterman 1994, Thm 6.3.1; Williams & Baird 1993): if

    ‖V_{k+1} − V_k‖∞ < tol · (1 − γ) / (2γ)

then ‖V_{k+1} − V*‖∞ < tol / 2 and the greedy policy of V_{k+1} is tol-optimal,
‖V^π − V*‖∞ < tol. With γ = 1 there is no contraction; the rule is ‖V_{k+1} − V_k‖∞ < tol and
non-convergence (the residual stops shrinking, or max_iter sweeps) raises :class:`MDPError`.

Every result records ``residuals[k] = ‖T* V_k − V_k‖∞`` (the Bellman optimality residual of the
k-th iterate), so the algorithms' histories are comparable. Nothing here loops over states in
Python: a sweep is one sparse mat-vec on the stacked CSR (A·S, S) plus a max over actions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from policylab.errors import ConfigError, MDPError
from policylab.tabular.mdp import ROW_SUM_ATOL, TabularMDP

__all__ = [
    "PlanResult", "bellman_backup", "bellman_optimality", "bellman_expectation",
    "greedy_policy", "policy_evaluation", "value_iteration", "q_value_iteration",
    "policy_iteration", "modified_policy_iteration",
]

TIE_RTOL = 1e-10
"""Actions whose Q is within TIE_RTOL·max(1, |Q|max) of the best count as tied (greedy steps)."""

REANCHOR_EVERY = 64
"""Value iteration updates Q incrementally (Q += γ P ΔV) and recomputes it in full this often."""


@dataclass
class PlanResult:
    """What a planner returns.

    Shapes: V (S,), Q (S, A), policy (S,) int64, residuals (iterations,).
    """

    V: np.ndarray
    """Value of each state: the last iterate (VI, MPI) or V^π of the final policy (PI)."""
    Q: np.ndarray
    """Q(s, a) = r(s, a) + γ Σ_s' P(s'|s,a) V(s'): one backup of ``V``."""
    policy: np.ndarray
    """Greedy policy argmax_a Q(s, a), ties to the lowest action index."""
    iterations: int
    """Bellman sweeps (VI, QVI), policy evaluations (PI) or improvement steps (MPI)."""
    residuals: np.ndarray
    """History of the Bellman optimality residual ‖T* V_k − V_k‖∞, one entry per iteration."""
    converged: bool
    """Whether the stopping rule was met (False only with ``strict=False``)."""


# ----------------------------------------------------------------------------- kernels
def _load_csr_matvec() -> Any:
    """scipy's private y += A x kernel, or None when this scipy lacks it or it misbehaves."""
    try:
        from scipy.sparse import _sparsetools

        kernel = _sparsetools.csr_matvec
        A = sp.csr_matrix(np.array([[1.0, 2.0], [0.0, 3.0]]))
        x, y = np.array([1.0, 1.0]), np.array([1.0, 0.0])
        kernel(2, 2, A.indptr, A.indices, A.data, x, y)
        return kernel if np.array_equal(y, [4.0, 3.0]) else None
    except Exception:  # pragma: no cover - depends on the installed scipy
        return None


_CSR_MATVEC = _load_csr_matvec()


class _Backup:
    """Q_flat = R_flat + γ P_stacked V with preallocated buffers (action-major, (A·S,)).

    ``full(V)`` writes the whole backup; ``add(dV)`` adds γ P dV in place, which is the same
    backup after V changed by dV but skips rewriting R (one fewer pass over A·S numbers).
    """

    def __init__(self, mdp: TabularMDP) -> None:
        self.P = mdp.P_stacked
        self.R_flat = mdp.R_flat
        self.gamma = mdp.gamma
        self.A, self.S = mdp.num_actions, mdp.num_states
        self.q = np.empty(self.A * self.S)            # (A·S,)
        self.x = np.empty(self.S)                     # (S,) γ·V scratch
        self.kernel = _CSR_MATVEC

    def _accumulate(self, x: np.ndarray) -> None:
        if self.kernel is not None:
            P = self.P
            self.kernel(P.shape[0], P.shape[1], P.indptr, P.indices, P.data, x, self.q)
        else:  # public API: allocates one temporary of A·S numbers
            self.q += self.P @ x

    def full(self, V: np.ndarray) -> np.ndarray:
        np.multiply(V, self.gamma, out=self.x)
        np.copyto(self.q, self.R_flat)
        self._accumulate(self.x)
        return self.q

    def add(self, dV: np.ndarray) -> np.ndarray:
        np.multiply(dV, self.gamma, out=self.x)
        self._accumulate(self.x)
        return self.q


# ----------------------------------------------------------------------------- checks
def _values(mdp: TabularMDP, V: Any, name: str = "V") -> np.ndarray:
    V = np.asarray(V, dtype=np.float64)
    if V.shape != (mdp.num_states,):
        raise MDPError(f"{name} has shape {V.shape} but must be (S,) = ({mdp.num_states},); "
                       "pass one value per state.")
    if not np.all(np.isfinite(V)):
        s = int(np.flatnonzero(~np.isfinite(V))[0])
        raise MDPError(f"{name}[{s}] = {V[s]} is not finite; pass finite values.")
    return V


def _check_tol(tol: float, max_iter: int) -> None:
    if not (tol >= 0 and math.isfinite(tol)):
        raise ConfigError(f"tol={tol} must be a finite number >= 0; pass e.g. tol=1e-8.")
    if int(max_iter) < 1:
        raise ConfigError(f"max_iter={max_iter} must be >= 1; pass e.g. max_iter=100_000.")


def _as_policy(mdp: TabularMDP, policy: Any) -> np.ndarray:
    """Validate ``policy``: (S,) int64 actions, or (S, A) float64 probabilities."""
    S, A = mdp.num_states, mdp.num_actions
    pi = np.asarray(policy)
    if pi.shape == (S,):
        if not np.issubdtype(pi.dtype, np.integer):
            if not (np.all(np.isfinite(pi)) and np.all(pi == np.round(pi))):
                raise MDPError("a deterministic policy must hold integer actions; pass an (S,) "
                               "int array or (S, A) action probabilities.")
        pi = pi.astype(np.int64)
        bad = np.flatnonzero((pi < 0) | (pi >= A))
        if len(bad):
            s = int(bad[0])
            raise MDPError(f"policy[s={s}] = {pi[s]} is not an action; actions are 0..{A - 1}.")
        return pi
    if pi.shape == (S, A):
        pi = pi.astype(np.float64)
        bad = np.argwhere(~np.isfinite(pi) | (pi < 0))
        if len(bad):
            s, a = bad[0]
            raise MDPError(f"policy[s={s}, a={a}] = {pi[s, a]} is not a probability; a "
                           "stochastic policy must be non-negative and sum to 1 per state.")
        sums = pi.sum(axis=1)
        bad = np.flatnonzero(~(np.abs(sums - 1.0) <= ROW_SUM_ATOL * A))
        if len(bad):
            s = int(bad[0])
            raise MDPError(f"policy[s={s}] sums to {sums[s]:.10g} instead of 1; each row of a "
                           "stochastic policy must be a distribution over the A actions.")
        return pi
    raise MDPError(f"policy has shape {pi.shape} but must be (S,) actions or (S, A) "
                   f"probabilities with S={S}, A={A}.")


def policy_matrices(mdp: TabularMDP, policy: Any) -> tuple[sp.csr_matrix, np.ndarray]:
    """(P_π CSR (S, S), r_π (S,)) of a deterministic (S,) or stochastic (S, A) policy."""
    pi = _as_policy(mdp, policy)
    S, A = mdp.num_states, mdp.num_actions
    if pi.ndim == 1:
        # Row s of P_π is row π(s)·S + s of the stacked matrix: one vectorized row gather.
        P_pi = mdp.P_stacked[pi * S + np.arange(S)]
        r_pi = mdp.R[np.arange(S), pi]
    else:
        # P_π = W P_stacked with W (S, A·S), W[s, a·S + s] = π(a|s).
        W = sp.csr_matrix((pi.T.ravel(), (np.tile(np.arange(S), A), np.arange(A * S))),
                          shape=(S, A * S))
        P_pi = (W @ mdp.P_stacked).tocsr()
        r_pi = np.einsum("sa,sa->s", pi, mdp.R)
    return P_pi, r_pi


def _cannot_reach(P: sp.csr_matrix, targets: np.ndarray) -> np.ndarray:
    """(S,) bool: states with no positive-probability path to any ``targets`` state under P."""
    S = P.shape[0]
    coo = P.tocoo()
    keep = coo.data > 0
    # Reverse edges s' → s plus a super-source S → every target; one BFS from S.
    src = np.concatenate([coo.col[keep], np.full(int(targets.sum()), S)])
    dst = np.concatenate([coo.row[keep], np.flatnonzero(targets)])
    G = sp.csr_matrix((np.ones(len(src)), (src, dst)), shape=(S + 1, S + 1))
    reached = csgraph.breadth_first_order(G, S, directed=True, return_predecessors=False)
    mask = np.ones(S + 1, dtype=bool)
    mask[reached] = False
    return mask[:S]


def _improper_error(mdp: TabularMDP, s: int, what: str) -> MDPError:
    if not mdp.absorbing.any():
        return MDPError(f"with gamma=1 {what} needs an absorbing state to end episodes but the "
                        "MDP has none; use gamma < 1.")
    return MDPError(f"with gamma=1 state {s} never reaches an absorbing state under {what}, so "
                    "its value is unbounded or undefined; use gamma < 1 or a policy that "
                    "terminates from every state.")


# ----------------------------------------------------------------------------- operators
def bellman_backup(mdp: TabularMDP, V: Any) -> np.ndarray:
    """Q(s, a) = r(s, a) + γ Σ_s' P(s'|s, a) V(s'), one sparse mat-vec. V (S,) → Q (S, A)."""
    V = _values(mdp, V)
    q = mdp.R_flat + mdp.gamma * (mdp.P_stacked @ V)          # (A·S,)
    return q.reshape(mdp.num_actions, mdp.num_states).T


def bellman_optimality(mdp: TabularMDP, V: Any) -> np.ndarray:
    """(T* V)(s) = max_a [r(s, a) + γ Σ_s' P(s'|s, a) V(s')]. V (S,) → (S,)."""
    return bellman_backup(mdp, V).max(axis=1)


def bellman_expectation(mdp: TabularMDP, V: Any, policy: Any) -> np.ndarray:
    """(T^π V)(s) = Σ_a π(a|s) [r(s, a) + γ Σ_s' P(s'|s, a) V(s')]. V (S,) → (S,)."""
    P_pi, r_pi = policy_matrices(mdp, policy)
    return r_pi + mdp.gamma * (P_pi @ _values(mdp, V))


def greedy_policy(Q: np.ndarray, current: np.ndarray | None = None,
                  rtol: float = TIE_RTOL) -> np.ndarray:
    """argmax_a Q(s, a) with stable tie-breaking. Q (S, A) → (S,) int64.

    Actions within ``rtol·max(1, |Q|max)`` of the best are tied; a tie keeps ``current[s]``
    when given (so policy iteration stops instead of cycling between equal actions), else
    goes to the lowest action index.
    """
    Q = np.asarray(Q, dtype=np.float64)
    qmax = Q.max(axis=1)
    atol = rtol * max(1.0, float(np.abs(qmax).max(initial=0.0)))
    first = np.argmax(Q >= (qmax - atol)[:, None], axis=1)
    if current is None:
        return first.astype(np.int64)
    keep = Q[np.arange(len(Q)), current] >= qmax - atol
    return np.where(keep, current, first).astype(np.int64)


# ----------------------------------------------------------------------------- evaluation
def policy_evaluation(mdp: TabularMDP, policy: Any,
                      method: Literal["exact", "iterative"] = "exact",
                      tol: float = 1e-10, max_iter: int = 100_000) -> np.ndarray:
    """V^π (S,) of a deterministic (S,) int or stochastic (S, A) policy.

    ``"exact"`` solves (I − γ P_π) V = r_π by sparse LU; ``"iterative"`` applies
    V ← r_π + γ P_π V until ‖V − V^π‖∞ < tol (γ < 1: ‖ΔV‖∞ < tol(1−γ)/γ; γ = 1: ‖ΔV‖∞ < tol).

    With γ = 1, V^π = 0 on absorbing states and the rest is solved; MDPError names a state
    from which π never reaches an absorbing state (the system would be singular).
    """
    _check_tol(tol, max_iter)
    if method not in ("exact", "iterative"):
        raise ConfigError(f"method={method!r} is unknown; use 'exact' or 'iterative'.")
    P_pi, r_pi = policy_matrices(mdp, policy)
    S, gamma = mdp.num_states, mdp.gamma
    if gamma == 1.0:
        absorbing = mdp.absorbing
        stuck = _cannot_reach(P_pi, absorbing)
        if stuck.any():
            raise _improper_error(mdp, int(np.flatnonzero(stuck)[0]), "this policy")
        live = ~absorbing
    else:
        live = np.ones(S, dtype=bool)
    V = np.zeros(S)
    if not live.any():
        return V
    if method == "exact":
        if live.all():
            M = sp.identity(S, format="csc") - gamma * P_pi.tocsc()
            V = np.atleast_1d(spla.spsolve(M, r_pi))
        else:
            idx = np.flatnonzero(live)
            sub = P_pi[idx][:, idx]
            M = sp.identity(len(idx), format="csc") - gamma * sub.tocsc()
            V[idx] = np.atleast_1d(spla.spsolve(M, r_pi[idx]))
        if not np.all(np.isfinite(V)):  # pragma: no cover - excluded by the checks above
            raise MDPError("the Bellman equation of this policy is singular; use gamma < 1.")
        return V
    thresh = tol * (1.0 - gamma) / gamma if 0.0 < gamma < 1.0 else tol
    for _ in range(int(max_iter)):
        V_new = r_pi + gamma * (P_pi @ V)
        V_new[~live] = 0.0
        delta = np.abs(V_new - V).max()
        V = V_new
        if delta < thresh or gamma == 0.0:
            return V
    raise MDPError(f"iterative policy evaluation did not reach tol={tol} in max_iter={max_iter} "
                   "sweeps; raise max_iter or use method='exact'.")


# ----------------------------------------------------------------------------- planners
def _threshold(tol: float, gamma: float) -> float:
    """The ‖V_{k+1} − V_k‖∞ threshold that makes the greedy policy tol-optimal."""
    if gamma == 0.0:
        return math.inf  # V_1 = max_a r(s, a) is exact
    if gamma == 1.0:
        return tol
    return tol * (1.0 - gamma) / (2.0 * gamma)


def _stalled(residuals: list[float], patience: int) -> bool:
    """The residual has not shrunk at all in ``patience`` sweeps (it is non-increasing for γ ≤ 1
    by non-expansiveness, so a plateau that long means divergence or a floating-point floor)."""
    k = len(residuals)
    return k > patience and residuals[-1] >= residuals[k - 1 - patience] * (1.0 - 1e-12)


def _not_converged(mdp: TabularMDP, name: str, k: int, res: float, thresh: float,
                   reason: str) -> MDPError:
    if mdp.gamma == 1.0:
        stuck = _cannot_reach(_union_graph(mdp), mdp.absorbing)
        hint = (f"state {int(np.flatnonzero(stuck)[0])} cannot reach any absorbing state, so "
                "its value is unbounded with gamma=1; use gamma < 1 or connect it to a goal"
                if stuck.any() else
                "with gamma=1 some policy may never terminate or reward cycles may be positive; "
                "use gamma < 1 or raise max_iter")
        return MDPError(f"{name} did not converge ({reason} after {k} sweeps, residual "
                        f"{res:.3g} >= {thresh:.3g}); {hint}.")
    return MDPError(f"{name} did not converge ({reason} after {k} sweeps, residual {res:.3g} "
                    f">= {thresh:.3g}); raise max_iter, or raise tol if it is below the "
                    "floating-point resolution of V.")


def _union_graph(mdp: TabularMDP) -> sp.csr_matrix:
    """(S, S) pattern of transitions possible under some action."""
    S, A = mdp.num_states, mdp.num_actions
    P = mdp.P_stacked
    return sum((P[a * S:(a + 1) * S] for a in range(1, A)), P[:S]).tocsr()


def _finish(mdp: TabularMDP, V: np.ndarray, k: int, residuals: list[float],
            converged: bool) -> PlanResult:
    """The result of an iterate V: Q = one backup of V and its greedy policy."""
    Q = np.ascontiguousarray(bellman_backup(mdp, V))
    return PlanResult(V=V, Q=Q, policy=greedy_policy(Q), iterations=k,
                      residuals=np.asarray(residuals, dtype=np.float64), converged=converged)


def _sweeps(mdp: TabularMDP, V: np.ndarray, thresh: float, budget: int, patience: int,
            residuals: list[float]) -> tuple[np.ndarray, int, bool, str]:
    """Up to ``budget`` sweeps V ← T* V; returns (V, sweeps, converged, reason)."""
    S, A = mdp.num_states, mdp.num_actions
    backup = _Backup(mdp)
    V_next, dV = np.empty_like(V), np.empty_like(V)
    q = backup.full(V).reshape(A, S)                 # (A, S) view of the (A·S,) buffer
    k = 0
    while k < budget:
        k += 1
        np.max(q, axis=0, out=V_next)                # V_k = T* V_{k-1}
        np.subtract(V_next, V, out=dV)
        res = max(float(dV.max()), -float(dV.min()))
        residuals.append(res)
        V, V_next = V_next, V
        if res < thresh:
            return V, k, True, "converged"
        if not math.isfinite(res):
            return V, k, False, "values became infinite"
        if _stalled(residuals, patience):
            return V, k, False, "the residual stopped shrinking"
        if k % REANCHOR_EVERY:
            backup.add(dV)
        else:
            backup.full(V)
    return V, k, False, "max_iter reached"


def value_iteration(mdp: TabularMDP, tol: float = 1e-8, max_iter: int = 100_000,
                    V0: Any = None, strict: bool = True) -> PlanResult:
    """Value iteration V_{k+1} = T* V_k from V0 (zeros by default).

    Stops when ‖V_{k+1} − V_k‖∞ < tol(1−γ)/(2γ), which guarantees ‖V − V*‖∞ < tol/2 and a
    tol-optimal greedy policy (Puterman 1994, Thm 6.3.1; Williams & Baird 1993). For γ = 1 the
    rule is ‖V_{k+1} − V_k‖∞ < tol. If the rule is not met in ``max_iter`` sweeps, or the
    residual stops shrinking (for S + 1 sweeps with γ = 1: a divergent problem; for 64 sweeps
    with γ < 1: tol below floating-point resolution), MDPError explains why; ``strict=False``
    returns the last iterate with ``converged=False`` instead.

    A sweep is one sparse mat-vec on the stacked CSR (A·S, S) and a max over actions; Q is
    updated incrementally (Q_{k+1} = Q_k + γ P (V_k − V_{k−1})) and recomputed in full every
    REANCHOR_EVERY sweeps so rounding cannot accumulate.
    """
    _check_tol(tol, max_iter)
    S = mdp.num_states
    thresh = _threshold(tol, mdp.gamma)
    # γ < 1: the residual must shrink by γ every sweep, so 64 flat sweeps mean a rounding floor;
    # γ = 1: a deterministic maze may keep residual 1 for up to S sweeps before it drops to 0.
    patience = S + 1 if mdp.gamma == 1.0 else min(S + 1, 64)
    V = np.zeros(S) if V0 is None else _values(mdp, V0, "V0").copy()
    residuals: list[float] = []
    V, k, converged, reason = _sweeps(mdp, V, thresh, int(max_iter), patience, residuals)
    if not converged and strict:
        raise _not_converged(mdp, "value iteration", k, residuals[-1], thresh, reason)
    return _finish(mdp, V, k, residuals, converged)


def q_value_iteration(mdp: TabularMDP, tol: float = 1e-8, max_iter: int = 100_000,
                      Q0: Any = None, strict: bool = True) -> PlanResult:
    """Q-value iteration Q_{k+1}(s, a) = r(s, a) + γ Σ_s' P(s'|s,a) max_a' Q_k(s', a').

    Stops when ‖Q_{k+1} − Q_k‖∞ < tol(1−γ)/(2γ); since max is non-expansive this bounds
    ‖V_{k+1} − V_k‖∞ with V_k = max_a Q_k, so the value-iteration guarantee applies to
    V = max_a Q_{k+1} (returned with Q = one more backup and its greedy policy).
    Q0 (S, A) defaults to zeros. Non-convergence is handled as in :func:`value_iteration`.
    """
    _check_tol(tol, max_iter)
    S, A = mdp.num_states, mdp.num_actions
    thresh = _threshold(tol, mdp.gamma)
    backup = _Backup(mdp)
    if Q0 is None:
        Q = np.zeros(A * S)
    else:
        Q0 = np.asarray(Q0, dtype=np.float64)
        if Q0.shape != (S, A) or not np.all(np.isfinite(Q0)):
            raise MDPError(f"Q0 must be a finite (S, A) = ({S}, {A}) array, got shape "
                           f"{Q0.shape}; pass one value per state-action pair.")
        Q = np.ascontiguousarray(Q0.T).ravel()
    V = np.empty(S)
    residuals: list[float] = []
    converged, reason = False, "max_iter reached"
    k = 0
    while k < max_iter:
        k += 1
        np.max(Q.reshape(A, S), axis=0, out=V)
        Q_new = backup.full(V)
        res = float(np.abs(Q_new - Q).max())
        residuals.append(res)
        Q = Q_new.copy()
        if res < thresh:
            converged = True
            break
        if not math.isfinite(res):
            reason = "values became infinite"
            break
        if _stalled(residuals, S + 1):
            reason = "the residual stopped shrinking"
            break
    if not converged and strict:
        raise _not_converged(mdp, "Q-value iteration", k, residuals[-1], thresh, reason)
    return _finish(mdp, Q.reshape(A, S).max(axis=0), k, residuals, converged)


def _proper_policy(mdp: TabularMDP) -> np.ndarray:
    """A policy that reaches an absorbing state from every state (for γ = 1).

    d(s) = fewest transitions from s to an absorbing state over all actions (BFS); π(s) picks an
    action with a positive-probability successor one step closer, so under π every state has
    a positive-probability path to absorption: π is proper.
    """
    S, A = mdp.num_states, mdp.num_actions
    absorbing = mdp.absorbing
    stuck = _cannot_reach(_union_graph(mdp), absorbing)
    if stuck.any():
        raise _improper_error(mdp, int(np.flatnonzero(stuck)[0]), "every policy")
    U = _union_graph(mdp).tocoo()
    keep = U.data > 0
    src = np.concatenate([U.col[keep], np.full(int(absorbing.sum()), S)])
    dst = np.concatenate([U.row[keep], np.flatnonzero(absorbing)])
    G = sp.csr_matrix((np.ones(len(src)), (src, dst)), shape=(S + 1, S + 1))
    d = csgraph.shortest_path(G, directed=True, unweighted=True, indices=S)[:S] - 1.0
    P = mdp.P_stacked
    succ = np.where(P.data > 0, d[P.indices], np.inf)
    closest = np.minimum.reduceat(succ, P.indptr[:-1]).reshape(A, S)   # rows are never empty
    return np.argmin(closest, axis=0).astype(np.int64)


def policy_iteration(mdp: TabularMDP, policy0: Any = None, max_iter: int = 10_000) -> PlanResult:
    """Howard's policy iteration: exact evaluation, then greedy improvement, until stable.

        V^{π_k} = (I − γ P_{π_k})^{-1} r_{π_k};  π_{k+1}(s) ∈ argmax_a Q^{π_k}(s, a)

    The improvement keeps π_k(s) unless another action is better by more than the tie tolerance
    (:func:`greedy_policy`), so it terminates with an optimal policy after finitely many
    evaluations. ``policy0`` defaults to the greedy policy of r for γ < 1, and for γ = 1 to a
    proper policy (one that reaches an absorbing state from every state; the SSP setting).
    ``iterations`` counts evaluations.
    """
    _check_tol(0.0, max_iter)
    if policy0 is None:
        pi = (_proper_policy(mdp) if mdp.gamma == 1.0
              else greedy_policy(mdp.R))
    else:
        pi = _as_policy(mdp, policy0)
        if pi.ndim != 1:
            raise MDPError("policy0 must be a deterministic (S,) int policy for policy "
                           "iteration; take argmax over actions first.")
    residuals: list[float] = []
    for k in range(1, int(max_iter) + 1):
        V = policy_evaluation(mdp, pi, method="exact")
        Q = bellman_backup(mdp, V)
        residuals.append(float((Q.max(axis=1) - Q[np.arange(len(pi)), pi]).max()))
        new = greedy_policy(Q, current=pi)
        if np.array_equal(new, pi):
            return PlanResult(V=V, Q=np.ascontiguousarray(Q), policy=pi, iterations=k,
                              residuals=np.asarray(residuals), converged=True)
        pi = new
    raise MDPError(f"policy iteration did not stabilise in max_iter={max_iter} evaluations; "
                   "raise max_iter.")


def modified_policy_iteration(mdp: TabularMDP, m: int = 5, tol: float = 1e-8,
                              max_iter: int = 100_000, strict: bool = True) -> PlanResult:
    """Modified policy iteration (Puterman & Shin 1978; Puterman 1994, §6.5).

    Each iteration: π_{k+1} = greedy(B V_k); u = T* V_k; stop if ‖u − V_k‖∞ < tol(1−γ)/(2γ)
    (same guarantee as value iteration, for the returned V = u and its greedy policy);
    else V_{k+1} = (T^{π_{k+1}})^m u, i.e. m extra sweeps of partial evaluation. m = 0 is value
    iteration and m → ∞ is policy iteration. V_0 = min_{s,a} r(s,a)/(1−γ) (so T* V_0 ≥ V_0 and
    the iterates increase monotonically) for γ < 1, zeros for γ = 1.
    ``iterations`` counts improvement steps.
    """
    _check_tol(tol, max_iter)
    if int(m) < 0:
        raise ConfigError(f"m={m} must be >= 0 partial-evaluation sweeps; pass e.g. m=5.")
    S, A, gamma = mdp.num_states, mdp.num_actions, mdp.gamma
    thresh = _threshold(tol, gamma)
    V = np.full(S, mdp.R.min() / (1.0 - gamma)) if gamma < 1.0 else np.zeros(S)
    backup = _Backup(mdp)
    rows = np.arange(S)
    pi: np.ndarray | None = None
    residuals: list[float] = []
    converged, reason = False, "max_iter reached"
    k = 0
    while k < max_iter:
        k += 1
        q = backup.full(V).reshape(A, S)
        pi = greedy_policy(q.T, current=pi)
        u = q.max(axis=0)                                       # T* V_k
        res = float(np.abs(u - V).max())
        residuals.append(res)
        V = u
        if res < thresh:
            converged = True
            break
        if not math.isfinite(res):
            reason = "values became infinite"
            break
        if _stalled(residuals, S + 1):
            reason = "the residual stopped shrinking"
            break
        if m:
            P_pi = mdp.P_stacked[pi * S + rows]
            r_pi = mdp.R[rows, pi]
            for _ in range(int(m)):
                V = r_pi + gamma * (P_pi @ V)
    if not converged and strict:
        raise _not_converged(mdp, "modified policy iteration", k, residuals[-1], thresh, reason)
    return _finish(mdp, V, k, residuals, converged)
