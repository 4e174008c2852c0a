r"""Finite Markov decision processes (S, A, P, R, γ, ρ0) stored for fast Bellman backups.

A finite MDP (Puterman 1994, ch. 2; seed 001 slide 10) is

    states s ∈ {0..S-1}, actions a ∈ {0..A-1},
    P(s' | s, a)  transition probabilities      P (A, S, S), each row a distribution,
    r(s, a)       expected immediate reward      R (S, A),  r(s, a) = Σ_s' P(s'|s,a) R(s,a,s'),
    γ ∈ [0, 1]    discount factor,
    ρ0(s)         initial-state distribution     initial (S,), uniform by default.

Storage. The A transition matrices are kept as **one stacked CSR matrix** of shape (A·S, S)
whose row ``a·S + s`` is P(· | s, a). A Bellman backup for every (s, a) pair is then a single
sparse mat-vec ``(P_stacked @ V).reshape(A, S)`` (action-major, so the max over actions is a
reduction over the leading axis of contiguous rows). The per-action view ``mdp.transition(a)``
is a row slice of the same data.

Absorbing states. A state is *absorbing* when every action keeps it there with probability 1
and reward 0; reaching one ends an episode (``terminated`` in the Gymnasium sense) and its value
is 0 for every policy. With γ = 1 the values are finite only for policies that reach an
absorbing state (stochastic shortest path problems, Bertsekas & Tsitsiklis 1991).
"""

from __future__ import annotations

import copy
from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np
import scipy.sparse as sp

from policylab.errors import EnvError, MDPError

ROW_SUM_ATOL = 1e-8
"""A row of P (and ρ0, and a stochastic policy) may miss 1 by ROW_SUM_ATOL per stored entry."""

DENSE_LIMIT = 50_000_000
"""Largest A·S·S for which ``mdp.P`` builds the dense (A, S, S) array."""

__all__ = ["TabularMDP", "TabularEnv", "forest", "small"]


# ----------------------------------------------------------------------------- validation
def _check_gamma(gamma: Any) -> float:
    try:
        g = float(gamma)
    except (TypeError, ValueError):
        raise MDPError(
            f"gamma={gamma!r} is not a number; pass a discount factor in [0, 1]."
        ) from None
    if not (0.0 <= g <= 1.0):  # also rejects nan
        raise MDPError(
            f"gamma={g} is outside [0, 1]; pass a discount factor 0 <= gamma <= 1 "
            "(gamma < 1 for continuing tasks)."
        )
    return g


def _row_sum_error(sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Indices of rows whose sum misses 1 by more than ROW_SUM_ATOL per stored entry."""
    tol = ROW_SUM_ATOL * np.maximum(counts, 1)
    return np.flatnonzero(~(np.abs(sums - 1.0) <= tol))


def _vstack_csr(mats: list[sp.csr_matrix], S: int) -> sp.csr_matrix:
    """Stack A CSR (S, S) matrices into one CSR (A·S, S) by concatenating their arrays."""
    nnz = np.cumsum([0] + [m.nnz for m in mats])
    idx = np.int32 if max(int(nnz[-1]), S) < np.iinfo(np.int32).max else np.int64
    indptr = np.concatenate([np.zeros(1, idx)] + [
        (m.indptr[1:] + nnz[a]).astype(idx, copy=False) for a, m in enumerate(mats)])
    indices = np.concatenate([m.indices.astype(idx, copy=False) for m in mats])
    data = np.concatenate([m.data for m in mats]).astype(np.float64, copy=False)
    return sp.csr_matrix((data, indices, indptr), shape=(len(mats) * S, S))


def _stack_transitions(P: Any) -> tuple[sp.csr_matrix, int, int]:
    """Validate P and return (stacked CSR (A·S, S) float64, A, S)."""
    if isinstance(P, (list, tuple)):
        if len(P) == 0:
            raise MDPError("P is an empty list; pass one (S, S) transition matrix per action.")
        mats = []
        for a, Pa in enumerate(P):
            m = sp.csr_matrix(Pa if sp.issparse(Pa) else np.asarray(Pa, dtype=np.float64),
                              dtype=np.float64)
            S0 = mats[0].shape[0] if mats else m.shape[0]
            if m.shape != (S0, S0):
                raise MDPError(
                    f"P[a={a}] has shape {m.shape} but must be ({S0}, {S0}); give every action "
                    "a square transition matrix over the same S states."
                )
            mats.append(m)
        A, S = len(mats), mats[0].shape[0]
        if S == 0:
            raise MDPError("P is empty; an MDP needs at least one action and one state.")
        stacked = _vstack_csr(mats, S)
        bad = np.flatnonzero(~np.isfinite(stacked.data))
        if len(bad):
            row = int(np.searchsorted(stacked.indptr, bad[0], side="right") - 1)
            raise MDPError(
                f"P[a={row // S}, s={row % S}, s'={stacked.indices[bad[0]]}] = "
                f"{stacked.data[bad[0]]} is not finite; transition probabilities must be "
                "numbers in [0, 1]."
            )
    elif sp.issparse(P):
        raise MDPError(
            f"P is a single sparse matrix of shape {P.shape}; pass a list of A sparse (S, S) "
            "matrices, one per action."
        )
    else:
        P = np.asarray(P, dtype=np.float64)
        if P.ndim != 3 or P.shape[1] != P.shape[2]:
            raise MDPError(
                f"P has shape {P.shape} but must be (A, S, S); pass one (S, S) transition "
                "matrix per action."
            )
        A, S = P.shape[0], P.shape[1]
        if A == 0 or S == 0:
            raise MDPError("P is empty; an MDP needs at least one action and one state.")
        bad = np.argwhere(~np.isfinite(P))
        if len(bad):
            a, s, t = bad[0]
            raise MDPError(
                f"P[a={a}, s={s}, s'={t}] = {P[a, s, t]} is not finite; transition "
                "probabilities must be numbers in [0, 1]."
            )
        stacked = sp.csr_matrix(P.reshape(A * S, S))
    stacked.sort_indices()  # canonical column order keeps the mat-vec cache-friendly
    neg = np.flatnonzero(stacked.data < 0)
    if len(neg):
        j = neg[0]
        row = int(np.searchsorted(stacked.indptr, j, side="right") - 1)
        raise MDPError(
            f"P[a={row // S}, s={row % S}, s'={stacked.indices[j]}] = {stacked.data[j]} is "
            "negative; transition probabilities must be >= 0."
        )
    sums = stacked @ np.ones(S)                     # row sums (one mat-vec, no temporaries)
    bad_rows = _row_sum_error(sums, np.diff(stacked.indptr))
    if len(bad_rows):
        row = int(bad_rows[0])
        raise MDPError(
            f"P[a={row // S}, s={row % S}] sums to {sums[row]:.10g} instead of 1; make every "
            "row of P a probability distribution over next states."
        )
    return stacked, A, S


def _expected_reward(R: Any, stacked: sp.csr_matrix, A: int, S: int) -> np.ndarray:
    """Validate R and reduce it to the expected reward r(s, a), shape (S, A)."""
    if isinstance(R, (list, tuple)) and any(sp.issparse(r) for r in R):
        # A per-action list of sparse (S, S) reward matrices (pymdptoolbox's convention).
        if len(R) != A:
            raise MDPError(f"R lists {len(R)} reward matrices but the MDP has A={A} actions; "
                           "give one (S, S) reward matrix per action.")
        cols = []
        for a, Ra in enumerate(R):
            if Ra.shape != (S, S):
                raise MDPError(
                    f"R[a={a}] has shape {Ra.shape} but must be ({S}, {S}); give one (S, S) "
                    "reward matrix R(s, s') per action."
                )
            Ra = sp.csr_matrix(Ra, dtype=np.float64)
            if not np.all(np.isfinite(Ra.data)):
                raise MDPError(f"R[a={a}] has non-finite entries; rewards must be finite numbers.")
            Pa = stacked[a * S:(a + 1) * S]
            cols.append(np.asarray(Pa.multiply(Ra).sum(axis=1)).ravel())
        return np.stack(cols, axis=1)
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (S, A):
        bad = np.argwhere(~np.isfinite(R))
        if len(bad):
            s, a = bad[0]
            raise MDPError(f"R[s={s}, a={a}] = {R[s, a]} is not finite; rewards must be "
                           "finite numbers.")
        return R.copy()
    if R.shape == (A, S, S):
        bad = np.argwhere(~np.isfinite(R))
        if len(bad):
            a, s, t = bad[0]
            raise MDPError(f"R[a={a}, s={s}, s'={t}] = {R[a, s, t]} is not finite; rewards must "
                           "be finite numbers.")
        # r(s, a) = Σ_s' P(s'|s,a) R(s, a, s'), gathered at the stored entries of P only.
        rows = np.repeat(np.arange(A * S), np.diff(stacked.indptr))
        vals = stacked.data * R.reshape(A * S, S)[rows, stacked.indices]
        return np.bincount(rows, weights=vals, minlength=A * S).reshape(A, S).T.copy()
    raise MDPError(
        f"R has shape {R.shape} but must be (S, A) = ({S}, {A}) or (A, S, S) = ({A}, {S}, {S}); "
        "transpose or reshape it."
    )


def _check_distribution(p: Any, S: int, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.shape != (S,):
        raise MDPError(f"{name} has shape {p.shape} but must be (S,) = ({S},); pass one "
                       "probability per state.")
    bad = np.flatnonzero(~np.isfinite(p) | (p < 0))
    if len(bad):
        raise MDPError(f"{name}[{bad[0]}] = {p[bad[0]]} is not a probability; the initial "
                       "distribution ρ0 must be non-negative and sum to 1.")
    total = p.sum()
    if not abs(total - 1.0) <= ROW_SUM_ATOL * max(1, np.count_nonzero(p)):
        raise MDPError(f"{name} sums to {total:.10g} instead of 1; normalize ρ0 so it is a "
                       "probability distribution over the states.")
    return p


def _readonly(x: np.ndarray) -> np.ndarray:
    x.setflags(write=False)
    return x


# ----------------------------------------------------------------------------- the MDP
class TabularMDP:
    """A finite MDP with validated, read-only arrays.

    Args:
        P: transition probabilities, a dense array of shape (A, S, S) with
            ``P[a, s, s'] = P(s' | s, a)``, or a list of A scipy.sparse (S, S) matrices.
        R: rewards, either the expected reward r(s, a) of shape (S, A) or R(s, a, s') of
            shape (A, S, S) (or a list of A (S, S) matrices), reduced to
            ``r(s, a) = Σ_s' P(s'|s,a) R(s, a, s')``.
        gamma: discount factor in [0, 1]; γ = 1 only for episodic problems whose policies
            reach an absorbing state.
        initial: ρ0 (S,), the initial-state distribution; uniform when None.

    Raises:
        MDPError: a shape disagrees, a probability is negative or not finite, a row of P (or
            ρ0) does not sum to 1 (within 1e-8 per stored entry), a reward is not finite, or
            γ ∉ [0, 1]. The message names the offending action/state.

    Attributes:
        gamma (float), R (S, A), R_flat (A·S,) = R transposed and flattened (action-major, to
        match the rows of P_stacked), initial (S,), P_stacked (CSR (A·S, S)), num_states,
        num_actions, absorbing (S,) bool. Arrays are read-only; do not modify P_stacked.
    """

    def __init__(self, P: Any, R: Any, gamma: float, initial: Any = None) -> None:
        self.gamma = _check_gamma(gamma)
        stacked, A, S = _stack_transitions(P)
        self._P = stacked                                                # (A·S, S)
        self._A, self._S = A, S
        self.R = _readonly(_expected_reward(R, stacked, A, S))           # (S, A)
        self.R_flat = _readonly(np.ascontiguousarray(self.R.T).ravel())  # (A·S,) action-major
        init = np.full(S, 1.0 / S) if initial is None else _check_distribution(initial, S,
                                                                               "initial")
        self.initial = _readonly(init)                                   # (S,)

    # -- sizes and views -------------------------------------------------------------
    @property
    def num_states(self) -> int:
        return self._S

    @property
    def num_actions(self) -> int:
        return self._A

    @property
    def P_stacked(self) -> sp.csr_matrix:
        """CSR matrix (A·S, S): row ``a·S + s`` is P(· | s, a). Do not modify it."""
        return self._P

    def transition(self, a: int) -> sp.csr_matrix:
        """P(· | ·, a) as a CSR (S, S) matrix (a row slice of the stacked matrix)."""
        if not 0 <= int(a) < self._A:
            raise MDPError(f"action {a} does not exist; actions are 0..{self._A - 1}.")
        a = int(a)
        return self._P[a * self._S:(a + 1) * self._S]

    @property
    def P(self) -> np.ndarray:
        """The dense transition array (A, S, S); refused when it would be huge."""
        A, S = self._A, self._S
        if A * S * S > DENSE_LIMIT:
            raise MDPError(
                f"the dense P would have {A * S * S:,} entries; use mdp.transition(a) or "
                "mdp.P_stacked (sparse) for an MDP this large."
            )
        return self._P.toarray().reshape(A, S, S)

    @cached_property
    def absorbing(self) -> np.ndarray:
        """(S,) bool: every action self-loops with probability 1 and reward 0."""
        A, S = self._A, self._S
        P = self._P
        rows = np.repeat(np.arange(A * S), np.diff(P.indptr))
        diag = P.indices == rows % S
        self_p = np.bincount(rows[diag], weights=P.data[diag], minlength=A * S).reshape(A, S)
        stays = np.all(np.abs(self_p - 1.0) <= ROW_SUM_ATOL, axis=0)
        return _readonly(stays & np.all(self.R == 0.0, axis=1))

    def replace(self, *, gamma: float | None = None, initial: Any = None) -> TabularMDP:
        """A copy with another γ and/or ρ0 that shares P and R (no re-validation of P)."""
        out = copy.copy(self)        # cached properties depend on P and R only: still valid
        if gamma is not None:
            out.gamma = _check_gamma(gamma)
        if initial is not None:
            out.initial = _readonly(_check_distribution(initial, self._S, "initial"))
        return out

    def __repr__(self) -> str:
        return (f"TabularMDP(S={self._S}, A={self._A}, gamma={self.gamma}, "
                f"nnz={self._P.nnz}, absorbing={int(self.absorbing.sum())})")

    # -- simulation ------------------------------------------------------------------
    def to_env(self, horizon: int | None = None, one_hot: bool = False) -> TabularEnv:
        """A Gymnasium env that samples this MDP; see :class:`TabularEnv`."""
        return TabularEnv(self, horizon=horizon, one_hot=one_hot)

    @cached_property
    def _row_cdf(self) -> np.ndarray:
        """Per-row cumulative probabilities aligned with ``P_stacked.data`` (for sampling)."""
        P = self._P
        cum = np.cumsum(P.data)
        starts = P.indptr[:-1]
        offset = np.where(starts > 0, cum[np.maximum(starts - 1, 0)], 0.0)
        return _readonly(cum - np.repeat(offset, np.diff(P.indptr)))

    def sample_next(self, s: int, a: int, u: float) -> int:
        """s' ~ P(· | s, a) by inverse CDF with a uniform number ``u`` ∈ [0, 1)."""
        row = a * self._S + s
        lo, hi = self._P.indptr[row], self._P.indptr[row + 1]
        if hi - lo == 1:
            return int(self._P.indices[lo])
        cdf = self._row_cdf[lo:hi]
        j = min(int(np.searchsorted(cdf, u * cdf[-1], side="right")), hi - lo - 1)
        return int(self._P.indices[lo + j])

    # -- constructors ----------------------------------------------------------------
    @classmethod
    def from_gymnasium(cls, env: gym.Env | str, gamma: float = 0.99) -> TabularMDP:
        """The exact MDP of a Gymnasium toy-text env from its transition dict ``env.unwrapped.P``.

        ``P[s][a]`` is a list of ``(prob, next_state, reward, terminated)``. Transitions flagged
        ``terminated`` lead to one extra absorbing state with index S (so the MDP has S + 1
        states when any exist): that is exactly "no bootstrap after termination", and the
        values of the env's own states 0..S-1 are unchanged. ρ0 is the env's
        ``initial_state_distrib`` when it has one, else uniform over 0..S-1.
        """
        if isinstance(env, str):
            env = _make_env(env)
        base = env.unwrapped
        table = getattr(base, "P", None)
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(table, dict) or not isinstance(obs_space, gym.spaces.Discrete) or \
                not isinstance(act_space, gym.spaces.Discrete):
            raise EnvError(
                f"{_env_name(env)} has no toy-text transition table env.unwrapped.P with "
                "Discrete spaces; use FrozenLake-v1, Taxi-v4, CliffWalking-v1 or build a "
                "TabularMDP(P, R, gamma) yourself."
            )
        S, A = int(obs_space.n), int(act_space.n)
        rows, cols, probs = [], [], []
        R = np.zeros((S, A))
        any_terminal = False
        for s in range(S):  # reading a Python dict: one pass over its entries
            for a in range(A):
                for prob, s2, reward, done in table[s][a]:
                    any_terminal |= bool(done)
                    rows.append(a * (S + 1) + s)
                    cols.append(S if done else int(s2))
                    probs.append(float(prob))
                    R[s, a] += float(prob) * float(reward)
        n = S + 1 if any_terminal else S
        if any_terminal:  # the terminal state self-loops with reward 0 under every action
            rows += [a * n + S for a in range(A)]
            cols += [S] * A
            probs += [1.0] * A
            R = np.vstack([R, np.zeros((1, A))])
        stacked = sp.csr_matrix((probs, (rows, cols)), shape=(A * n, n))
        stacked.sum_duplicates()
        P = [stacked[a * n:(a + 1) * n] for a in range(A)]
        init = getattr(base, "initial_state_distrib", None)
        if init is not None:
            init = np.concatenate([np.asarray(init, dtype=float), np.zeros(n - S)])
        else:
            init = np.concatenate([np.full(S, 1.0 / S), np.zeros(n - S)])
        return cls(P, R, gamma, initial=init)


def _env_name(env: gym.Env) -> str:
    spec = getattr(env, "spec", None)
    return repr(spec.id) if spec is not None else type(env.unwrapped).__name__


def _make_env(env_id: str) -> gym.Env:
    try:
        return gym.make(env_id)
    except gym.error.Error as e:
        raise EnvError(
            f"cannot make Gymnasium env {env_id!r} ({e}); pass a registered id such as "
            "FrozenLake-v1, Taxi-v4 or CliffWalking-v1."
        ) from None


class TabularEnv(gym.Env):
    """A Gymnasium env that simulates a :class:`TabularMDP`.

    ``reset(seed)`` draws s0 ~ ρ0; ``step(a)`` draws s' ~ P(·|s, a) and returns the expected
    reward r(s, a). ``terminated`` is True when s' is absorbing; ``truncated`` when ``horizon``
    steps have passed without termination. Observations are ``Discrete(S)`` state indices, or
    one-hot ``Box(0, 1, (S,), float32)`` vectors with ``one_hot=True``.
    """

    metadata = {"render_modes": []}

    def __init__(self, mdp: TabularMDP, horizon: int | None = None, one_hot: bool = False):
        if horizon is not None and int(horizon) < 1:
            raise MDPError(f"horizon={horizon} must be a positive number of steps or None.")
        self.mdp = mdp
        self.horizon = None if horizon is None else int(horizon)
        self.one_hot = bool(one_hot)
        S = mdp.num_states
        self.observation_space = (gym.spaces.Box(0.0, 1.0, (S,), np.float32) if one_hot
                                  else gym.spaces.Discrete(S))
        self.action_space = gym.spaces.Discrete(mdp.num_actions)
        self._init_cdf = np.cumsum(mdp.initial)
        self.state: int | None = None
        self._t = 0

    def _obs(self, s: int) -> Any:
        if not self.one_hot:
            return s
        x = np.zeros(self.mdp.num_states, dtype=np.float32)
        x[s] = 1.0
        return x

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        u = self.np_random.random() * self._init_cdf[-1]
        s = int(np.searchsorted(self._init_cdf, u, side="right"))
        self.state = min(s, self.mdp.num_states - 1)
        self._t = 0
        return self._obs(self.state), {}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.state is None:
            raise EnvError("step() was called before reset(); call env.reset(seed=...) first.")
        a = int(action)
        if not 0 <= a < self.mdp.num_actions:
            raise EnvError(f"action {action!r} is not in Discrete({self.mdp.num_actions}); "
                           f"pass an integer in 0..{self.mdp.num_actions - 1}.")
        s = self.state
        reward = float(self.mdp.R[s, a])
        s2 = self.mdp.sample_next(s, a, self.np_random.random())
        self.state = s2
        self._t += 1
        terminated = bool(self.mdp.absorbing[s2])
        truncated = not terminated and self.horizon is not None and self._t >= self.horizon
        return self._obs(s2), reward, terminated, truncated, {}


# ----------------------------------------------------------------------------- examples
def forest(S: int = 3, r1: float = 4.0, r2: float = 2.0, p: float = 0.1, gamma: float = 0.9,
           sparse: bool = False) -> TabularMDP:
    """The forest-management MDP of pymdptoolbox's ``example.forest``, written from its definition.

    States 0..S-1 are forest ages (S-1 oldest); action 0 = wait, 1 = cut. Each year a fire
    (probability p) resets the forest to age 0.

        P[0]: s → 0 with prob p, s → min(s+1, S-1) with prob 1-p        (wait)
        P[1]: s → 0 with prob 1                                          (cut)
        R[:, 0] = (0, …, 0, r1),  R[:, 1] = (0, 1, …, 1, r2)

    With the defaults and γ = 0.9: V* = (26.244, 29.484, 33.484), π* = (0, 0, 0).
    """
    if int(S) < 2:
        raise MDPError(f"forest needs S >= 2 states, got S={S}; pass a larger S.")
    if not 0.0 <= p <= 1.0:
        raise MDPError(f"forest fire probability p={p} is outside [0, 1]; pass 0 <= p <= 1.")
    S = int(S)
    s = np.arange(S)
    grow = np.minimum(s + 1, S - 1)
    wait = sp.csr_matrix((np.r_[np.full(S, p), np.full(S, 1.0 - p)],
                          (np.r_[s, s], np.r_[np.zeros(S, int), grow])), shape=(S, S))
    cut = sp.csr_matrix((np.ones(S), (s, np.zeros(S, int))), shape=(S, S))
    R = np.zeros((S, 2))
    R[S - 1, 0] = r1
    R[1:, 1] = 1.0
    R[S - 1, 1] = r2
    P: Any = [wait, cut] if sparse else np.stack([wait.toarray(), cut.toarray()])
    return TabularMDP(P, R, gamma)


def small(gamma: float = 0.9) -> TabularMDP:
    """pymdptoolbox's two-state, two-action ``example.small``.

        P[0] = [[0.5, 0.5], [0.8, 0.2]],  P[1] = [[0, 1], [0.1, 0.9]],  R = [[5, 10], [-1, 2]]

    With γ = 0.9: V* = (42.4418604651163, 36.0465116279070), π* = (1, 0).
    """
    P = np.array([[[0.5, 0.5], [0.8, 0.2]], [[0.0, 1.0], [0.1, 0.9]]])
    R = np.array([[5.0, 10.0], [-1.0, 2.0]])
    return TabularMDP(P, R, gamma)

