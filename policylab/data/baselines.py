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


class RolloutLinearBaseline:
    """The linear baseline wired to a :class:`~policylab.data.RolloutBuffer`, for every batch
    method that offers ``baseline='linear'`` (REINFORCE, TNPG, TRPO, RWR, PPO, A2C).

    Per iteration, rllab's order: pass :attr:`on_transition` to ``collect``; :meth:`fill` writes
    b(s_t) into ``buf.value`` and b(s_{t+1}) into ``buf.next_value`` with the *previous* fit
    (0 after a time-limit cut with ``bootstrap_truncated=False``, as rllab's sampler does);
    the caller computes its returns / advantages from them; :meth:`fit` refits w on this batch's
    discounted returns Ĝ for the next one. Track :meth:`tracked` so a resume is exact.
    """

    def __init__(self, obs_shape: tuple[int, ...], num_envs: int, reg: float = 1e-5,
                 bootstrap_truncated: bool = True) -> None:
        self.bootstrap_truncated = bool(bootstrap_truncated)
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.baseline = LinearFeatureBaseline(int(np.prod(self.obs_shape)), reg)
        self.clock = EpisodeClock(num_envs)
        self.on_transition = self.clock.on_transition
        self._t: np.ndarray | None = None  # (T·N,) step index of each s_t of the last fill

    def tracked(self) -> dict[str, Any]:
        """The objects to pass to ``run.track`` (names shared by every algorithm)."""
        return {"linear_baseline": self.baseline, "episode_clock": self.clock}

    def fill(self, buf: Any) -> None:
        """``buf.value`` ← b(s_t), ``buf.next_value`` ← b(s_{t+1}) (s_{t+1} = the real final
        observation, at step t + 1 of its episode).  Shapes: ``(T, N)``."""
        import torch

        T, N = buf.value.shape
        self._t = self.clock.pop().reshape(T * N)
        obs = buf.obs.reshape(T * N, *self.obs_shape).cpu().numpy()
        nxt = buf.final_obs.reshape(T * N, *self.obs_shape).cpu().numpy()
        buf.value.copy_(torch.from_numpy(self.baseline.predict(obs, self._t).reshape(T, N)))
        buf.next_value.copy_(torch.from_numpy(
            self.baseline.predict(nxt, self._t + 1).reshape(T, N)))
        if not self.bootstrap_truncated:
            # rllab's sampler: a path cut at the horizon ends like any other, value 0 after it
            # (so the advantages and the fit's return targets Ĝ are sums to the cut)
            buf.next_value.masked_fill_(buf.truncated.bool(), 0.0)

    def fit(self, buf: Any, returns: Any) -> None:
        """Refit w on this batch: ``returns`` Ĝ ``(T, N)`` of the states in ``buf.obs``."""
        if self._t is None:
            raise RuntimeError("RolloutLinearBaseline.fit before fill; call fill(buf) first")
        n = len(self._t)
        obs = buf.obs.reshape(n, *self.obs_shape).cpu().numpy()
        g = returns.reshape(n)
        self.baseline.fit(obs, self._t, g.cpu().numpy() if hasattr(g, "cpu") else np.asarray(g))


def collect_gae(venv: Any, buf: Any, obs: np.ndarray, policy: Any, gamma: float,
                gae_lambda: float, lin: RolloutLinearBaseline | None = None) -> np.ndarray:
    """One rollout of ``policy`` into ``buf`` with GAE(λ) advantages (``buf.adv``,
    ``buf.v_target``) whose V is the critic ``policy.value``, or — with ``lin`` — the linear
    baseline's previous fit, refitted afterwards on this batch's discounted returns Ĝ (rllab's
    order). Returns the observation to act on next. Used by TRPO, TNPG, PPO and A2C.
    """
    from policylab.data.returns import discounted_returns
    from policylab.data.rollout import collect

    if lin is None:
        obs = collect(venv, buf, obs, policy.act_logp, policy.value)
        buf.compute_gae(gamma, gae_lambda)
        return obs
    obs = collect(venv, buf, obs, policy.act_logp, on_transition=lin.on_transition)
    lin.fill(buf)  # buf.value = b(s_t), buf.next_value = b(s_{t+1})
    buf.compute_gae(gamma, gae_lambda)
    lin.fit(buf, discounted_returns(buf.rew, buf.terminated, buf.truncated, gamma,
                                    buf.next_value))
    return obs
