"""Baselines shared by the batch policy-search methods (REINFORCE, RWR, REPS).

rllab's linear time-feature baseline (Duan et al. 2016): b(s_t) = φ(o_t, t)ᵀ w with
φ(o, t) = [o, o², t/100, (t/100)², (t/100)³, 1] (o clipped to ±10), ridge-fitted on the returns
of each batch; and :class:`EpisodeClock`, the per-copy step index t those features need.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def time_features(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """rllab's features φ(o, t) = [o, o², t/100, (t/100)², (t/100)³, 1], o clipped to ±10.

    Shapes: obs ``(B, *obs_shape)``, t ``(B,)`` (step index within the episode) → ``(B, 2·d+4)``
    float64, d = prod(obs_shape).
    """
    o = np.clip(np.asarray(obs, dtype=np.float64).reshape(len(obs), -1), -10.0, 10.0)
    tt = np.asarray(t, dtype=np.float64).reshape(-1, 1) / 100.0
    return np.concatenate([o, o ** 2, tt, tt ** 2, tt ** 3, np.ones_like(tt)], axis=1)


COND_LIMIT = 1e12
"""Condition number above which the ridge system counts as ill-conditioned (λ grows ×10)."""


def ridge_fit(X: np.ndarray, y: np.ndarray, reg: float = 1e-5,
              max_tries: int = 5) -> tuple[np.ndarray, float]:
    """w = (XᵀX + λI)⁻¹ Xᵀy, with λ = reg·10^k for the first k < ``max_tries`` whose system is
    well-conditioned (cond < :data:`COND_LIMIT`) and gives a finite w (rllab retries ×10 too);
    the last λ is used regardless, through a least-squares solve.

    Shapes: X ``(B, k)``, y ``(B,)`` → (w ``(k,)``, the λ used).
    """
    X, y = np.asarray(X, dtype=np.float64), np.asarray(y, dtype=np.float64)
    gram, rhs = X.T @ X, X.T @ y
    eye = np.eye(X.shape[1])
    lam = float(reg)
    for k in range(max_tries):
        A = gram + lam * eye
        last = k == max_tries - 1
        if last or np.linalg.cond(A) < COND_LIMIT:
            w = np.linalg.lstsq(A, rhs, rcond=None)[0]
            if np.all(np.isfinite(w)):
                return w, lam
        if not last:
            lam *= 10.0
    return np.zeros(X.shape[1]), lam  # only reached for non-finite data


class LinearFeatureBaseline:
    """b(s_t) = φ(o_t, t)ᵀ w, ridge-regressed on Ĝ each iteration (Duan et al. 2016).

    A tracked object: its coefficients are checkpointed, so a resumed run predicts with the fit
    of the iteration before, as an uninterrupted one does.
    """

    def __init__(self, obs_dim: int, reg: float = 1e-5) -> None:
        self.reg = float(reg)
        self.coeffs = np.zeros(2 * int(obs_dim) + 4)  # (2·d + 4,); zeros predict b = 0

    def predict(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """b for obs ``(B, *obs_shape)`` at episode steps t ``(B,)`` → ``(B,)`` float64."""
        return time_features(obs, t) @ self.coeffs

    def fit(self, obs: np.ndarray, t: np.ndarray, returns: np.ndarray) -> None:
        """Refit w on one batch: obs ``(B, *obs_shape)``, t and returns ``(B,)``."""
        self.coeffs, _ = ridge_fit(time_features(obs, t), returns, self.reg)

    def state_dict(self) -> dict[str, Any]:
        return {"coeffs": self.coeffs.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.coeffs = np.asarray(state["coeffs"], dtype=np.float64).copy()


class EpisodeClock:
    """The step index t within the current episode of each env copy.

    Pass :meth:`on_transition` to ``collect``: it records each copy's t for the step just taken
    and restarts the counter of every copy whose episode ended (terminated or truncated). A
    tracked object, so counters survive a checkpoint along with the env state.
    """

    def __init__(self, num_envs: int) -> None:
        self.t = np.zeros(int(num_envs), dtype=np.int64)  # (N,) steps since the episode began
        self._steps: list[np.ndarray] = []

    def on_transition(self, tr: Any) -> None:
        self._steps.append(self.t.copy())
        done = np.asarray(tr.terminated, dtype=bool) | np.asarray(tr.truncated, dtype=bool)
        self.t = np.where(done, 0, self.t + 1)

    def pop(self) -> np.ndarray:
        """The t of every step since the last call, ``(T, N)`` int64 (t of s_t, not s_{t+1})."""
        out = np.stack(self._steps) if self._steps else np.zeros((0, len(self.t)), np.int64)
        self._steps = []
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"t": self.t.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.t = np.asarray(state["t"], dtype=np.int64).copy()
