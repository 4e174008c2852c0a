"""Policy gradients with parameter-based exploration: PGPE and natural PGPE, ask/tell.

**PGPE** (Sehnke et al. 2010). The policy is deterministic; exploration lives in a Gaussian
over its parameters θ ~ N(μ, diag(σ²)), and J(μ, σ) = E_θ[R(θ)] is ascended with the
likelihood-ratio gradient. *Symmetric sampling* draws ε ~ N(0, diag(σ²)) and evaluates the pair
θ± = μ ± ε, which cancels the baseline from the μ-gradient:

    ∇_μ J ≈ mean_n  ε_n (r⁺_n − r⁻_n) / (2σ²)
    ∇_σ J ≈ mean_n  ((r⁺_n + r⁻_n)/2 − b) (ε_n² − σ²) / σ³            (unbiased for any b)

Sehnke et al. step along σ² ⊙ ∇ (their eq. for symmetric sampling):

    Δμ = α_μ · mean_n ε_n (r⁺_n − r⁻_n)/2,    Δσ = α_σ · mean_n ((r⁺_n + r⁻_n)/2 − b)(ε_n² − σ²)/σ

with b a moving average of the mean reward.

**Natural PGPE** (Miyamae et al. 2010). A full Gaussian θ ~ N(μ, CᵀC), C upper triangular
(θ = μ + Cᵀz, z ~ N(0, I)), ascended along the natural gradient F⁻¹∇ — the Fisher matrix of the
search distribution in the (μ, C) coordinates has the closed-form inverse product

    F⁻¹∇_μ log p(θ) = θ − μ,    F⁻¹∇_C log p(θ) = (triu(Y) − ½ diag(Y)) C,   Y = zzᵀ − I

(checked against the explicit Fisher matrix in the tests), so with symmetric pairs

    Δμ = α_μ · mean_n Cᵀz_n (r⁺_n − r⁻_n)/2
    ΔC = α_C · mean_n ((r⁺_n + r⁻_n)/2 − b)(triu(Y_n) − ½ diag(Y_n)) C

**Fitness shaping** (``fitness_shaping``): ``"ranks"`` (centred ranks in [−½, ½] over the whole
population, b = 0: invariant to any monotone change of the return, the usual choice in modern
ES), ``"normalized"`` (Sehnke et al.'s reward normalisation: the μ-term uses
(r⁺ − r⁻)/(2m − r⁺ − r⁻) and the σ-term (r̄ − b)/(m − b), m the best return seen so far) or
``"none"`` (raw returns with the moving-average baseline).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

__all__ = ["NPGPE", "PGPE", "centered_ranks", "npgpe_natural_gradient", "pgpe_gradient",
           "shape_pairs"]

FITNESS_SHAPINGS = ("ranks", "normalized", "none")


def centered_ranks(fitness: np.ndarray) -> np.ndarray:
    """Ranks mapped linearly to [−½, ½] (lowest −½, highest ½; ties broken by position).

    Shapes: (n,) → (n,) float64; a single value maps to 0.
    """
    f = np.asarray(fitness, dtype=np.float64)
    n = len(f)
    ranks = np.empty(n)
    ranks[np.argsort(f, kind="stable")] = np.arange(n)
    return ranks / (n - 1) - 0.5 if n > 1 else np.zeros(n)


def pgpe_gradient(eps: np.ndarray, r_plus: np.ndarray, r_minus: np.ndarray, sigma: np.ndarray,
                  baseline: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The symmetric-sampling estimate of (∇_μ J, ∇_σ J) for θ ~ N(μ, diag(σ²)).

        ∇_μ J ≈ mean_n ε_n (r⁺_n − r⁻_n) / (2σ²)
        ∇_σ J ≈ mean_n ((r⁺_n + r⁻_n)/2 − b) (ε_n² − σ²) / σ³

    Unbiased for any constant baseline b. Shapes: eps (n, dim), r_plus, r_minus (n,),
    sigma (dim,) → two (dim,) arrays.
    """
    dr = (r_plus - r_minus) / 2.0  # (n,)
    rbar = (r_plus + r_minus) / 2.0 - baseline  # (n,)
    var = sigma ** 2
    g_mu = (dr[:, None] * eps).mean(axis=0) / var
    g_sigma = (rbar[:, None] * (eps ** 2 - var)).mean(axis=0) / (var * sigma)
    return g_mu, g_sigma


def npgpe_natural_gradient(z: np.ndarray, C: np.ndarray, r_plus: np.ndarray,
                           r_minus: np.ndarray, baseline: float = 0.0
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Natural-gradient estimate (F⁻¹∇_μ J, F⁻¹∇_C J) for θ = μ ± Cᵀz (Miyamae et al. 2010).

        F⁻¹∇_μ J ≈ mean_n Cᵀz_n (r⁺_n − r⁻_n)/2
        F⁻¹∇_C J ≈ mean_n ((r⁺_n + r⁻_n)/2 − b) (triu(Y_n) − ½ diag(Y_n)) C,   Y_n = z_n z_nᵀ − I

    Shapes: z (n, dim), C (dim, dim) upper triangular, r_plus, r_minus (n,) → ((dim,),
    (dim, dim) upper triangular).
    """
    n, d = z.shape
    dr = (r_plus - r_minus) / 2.0  # (n,)
    rbar = (r_plus + r_minus) / 2.0 - baseline  # (n,)
    g_mu = (dr @ (z @ C)) / n  # Σ_n dr_n (Cᵀz_n)ᵀ = drᵀ Z C
    Y = (z.T * rbar) @ z / n - rbar.mean() * np.eye(d)  # mean_n rbar_n (z_n z_nᵀ − I)
    g_C = (np.triu(Y) - 0.5 * np.diag(np.diag(Y))) @ C
    return g_mu, g_C


def shape_pairs(fitness: np.ndarray, shaping: str, baseline: float, best: float
                ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """The returns as the update uses them: ``(r_plus, r_minus, b, mu_scale, sigma_scale)``.

    ``fitness`` ``(2n,)`` holds the n plus-members, then the n minus-members. The μ-term of pair
    n is multiplied by ``mu_scale[n]`` and its σ-term by ``sigma_scale[n]`` (ones unless
    ``"normalized"``):

    - ``"ranks"``: centred ranks over all 2n, b = 0;
    - ``"none"``: raw returns, b = ``baseline``;
    - ``"normalized"`` (Sehnke et al. 2010): raw returns, b = ``baseline``,
      mu_scale = 1/(m − (r⁺ + r⁻)/2) (i.e. (r⁺ − r⁻)/2 over (2m − r⁺ − r⁻)/2) and
      sigma_scale = 1/(m − b), m = ``best`` (the best return seen so far).

    Shapes: r_plus, r_minus, mu_scale, sigma_scale (n,).
    """
    f = np.asarray(fitness, dtype=np.float64)
    n = len(f) // 2
    ones = np.ones(n)
    if shaping == "ranks":
        r = centered_ranks(f)
        return r[:n], r[n:], 0.0, ones, ones
    r_plus, r_minus = f[:n], f[n:]
    if shaping == "none":
        return r_plus, r_minus, baseline, ones, ones
    mid = (r_plus + r_minus) / 2.0
    mu_scale = 1.0 / np.maximum(best - mid, 1e-8)
    sigma_scale = np.full(n, 1.0 / max(best - baseline, 1e-8))
    return r_plus, r_minus, baseline, mu_scale, sigma_scale


class _PairedES:
    """What PGPE and NPGPE share: symmetric pairs, fitness shaping, the baseline."""

    def __init__(self, mean: np.ndarray, n_pairs: int, fitness_shaping: str,
                 baseline_decay: float, rng: np.random.Generator | None) -> None:
        if fitness_shaping not in FITNESS_SHAPINGS:
            raise ValueError(f"fitness_shaping={fitness_shaping!r}; use one of "
                             f"{', '.join(FITNESS_SHAPINGS)}")
        self.mean = np.array(mean, dtype=np.float64)  # (dim,) μ
        self.n_pairs = int(n_pairs)
        self.fitness_shaping = fitness_shaping
        self.baseline_decay = float(baseline_decay)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.baseline = float("nan")  # b: moving average of the mean return (nan: unset)
        self.best = -float("inf")  # m: best return seen (fitness_shaping="normalized")
        self.iteration = 0

    @property
    def dim(self) -> int:
        return len(self.mean)

    @property
    def popsize(self) -> int:
        return 2 * self.n_pairs

    def _shaped(self, fitness: np.ndarray) -> tuple[np.ndarray, ...]:
        f = np.asarray(fitness, dtype=np.float64)
        if len(f) != self.popsize:
            raise ValueError(f"tell got {len(f)} fitness values; {self.popsize} (the "
                             "symmetric pairs of the last ask) are needed")
        if np.isnan(self.baseline):
            self.baseline = float(f.mean())  # start b at the first population's mean
        self.best = max(self.best, float(f.max()))
        out = shape_pairs(f, self.fitness_shaping, self.baseline, self.best)
        # b ← λ b + (1 − λ) mean r, after its use in this update
        self.baseline = self.baseline_decay * self.baseline + (
            1.0 - self.baseline_decay) * float(f.mean())
        self.iteration += 1
        return out

    def _common_state(self) -> dict[str, Any]:
        return {"mean": self.mean.copy(), "baseline": self.baseline, "best": self.best,
                "iteration": self.iteration}

    def _load_common(self, state: dict[str, Any]) -> None:
        self.mean = np.array(state["mean"], dtype=np.float64)
        self.baseline = float(state["baseline"])
        self.best = float(state["best"])
        self.iteration = int(state["iteration"])


class PGPE(_PairedES):
    """PGPE with symmetric sampling (Sehnke et al. 2010), ask/tell; fitness maximised.

    Args:
        mean: initial μ ``(dim,)``.
        sigma_init: initial σ (every coordinate).
        n_pairs: symmetric pairs per iteration (``popsize = 2·n_pairs``).
        learning_rate: α_μ.
        sigma_learning_rate: α_σ.
        fitness_shaping: ``"ranks"``, ``"normalized"`` or ``"none"`` (module docstring).
        baseline_decay: λ of the baseline's moving average b ← λ b + (1 − λ) r̄.
        sigma_max_change: bound on the relative change of each σ_i per iteration (σ stays
            positive however large a step the estimate asks for).
        rng: the generator samples are drawn from (the caller checkpoints it).
    """

    def __init__(self, mean: np.ndarray, sigma_init: float = 1.0, n_pairs: int = 25,
                 learning_rate: float = 2.0, sigma_learning_rate: float = 0.2,
                 fitness_shaping: str = "ranks", baseline_decay: float = 0.9,
                 sigma_max_change: float = 0.2, rng: np.random.Generator | None = None) -> None:
        super().__init__(mean, n_pairs, fitness_shaping, baseline_decay, rng)
        self.sigma = np.full_like(self.mean, float(sigma_init))  # (dim,) σ
        self.learning_rate = float(learning_rate)
        self.sigma_learning_rate = float(sigma_learning_rate)
        self.sigma_max_change = float(sigma_max_change)

    def ask(self) -> np.ndarray:
        """``[μ + ε_1 … μ + ε_n, μ − ε_1 … μ − ε_n]``, ε ~ N(0, diag(σ²)): ``(2n, dim)``."""
        eps = self.rng.standard_normal((self.n_pairs, self.dim)) * self.sigma
        return np.concatenate([self.mean + eps, self.mean - eps])

    def tell(self, candidates: np.ndarray, fitness: np.ndarray) -> None:
        """Update μ and σ from the pairs of the last ``ask`` and their fitness ``(2n,)``."""
        eps = np.asarray(candidates, dtype=np.float64)[: self.n_pairs] - self.mean  # (n, dim)
        r_plus, r_minus, b, mu_scale, sigma_scale = self._shaped(fitness)
        var = self.sigma ** 2
        # Sehnke et al.'s step: α ⊙ σ² ⊙ ∇J; the per-pair scales are 1 unless normalized
        g_mu, _ = pgpe_gradient(eps, mu_scale * r_plus, mu_scale * r_minus, self.sigma, 0.0)
        _, g_sigma = pgpe_gradient(eps, sigma_scale * (r_plus - b),
                                   sigma_scale * (r_minus - b), self.sigma, 0.0)
        self.mean = self.mean + self.learning_rate * var * g_mu
        step = self.sigma_learning_rate * var * g_sigma
        bound = self.sigma_max_change * self.sigma
        self.sigma = self.sigma + np.clip(step, -bound, bound)

    def state_dict(self) -> dict[str, Any]:
        return {**self._common_state(), "sigma": self.sigma.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._load_common(state)
        self.sigma = np.array(state["sigma"], dtype=np.float64)


class NPGPE(_PairedES):
    """Natural PGPE with a full covariance CᵀC (Miyamae et al. 2010), symmetric pairs, ask/tell.

    Args:
        mean: initial μ ``(dim,)``.
        sigma_init: initial C = σ_init·I.
        n_pairs: symmetric pairs per iteration (``popsize = 2·n_pairs``).
        learning_rate: α_μ.
        sigma_learning_rate: α_C.
        fitness_shaping, baseline_decay, rng: as in :class:`PGPE`.

    ``sigma`` is the per-coordinate std sqrt(diag(CᵀC)) ``(dim,)``.
    """

    def __init__(self, mean: np.ndarray, sigma_init: float = 1.0, n_pairs: int = 25,
                 learning_rate: float = 2.0, sigma_learning_rate: float = 0.2,
                 fitness_shaping: str = "ranks", baseline_decay: float = 0.9,
                 rng: np.random.Generator | None = None) -> None:
        super().__init__(mean, n_pairs, fitness_shaping, baseline_decay, rng)
        self.C = float(sigma_init) * np.eye(self.dim)  # (dim, dim) upper triangular
        self.learning_rate = float(learning_rate)
        self.sigma_learning_rate = float(sigma_learning_rate)

    @property
    def sigma(self) -> np.ndarray:
        """sqrt(diag(CᵀC)) ``(dim,)``."""
        return np.sqrt((self.C ** 2).sum(axis=0))

    def ask(self) -> np.ndarray:
        """``[μ + Cᵀz_1 … , μ − Cᵀz_1 …]``, z ~ N(0, I): ``(2n, dim)``."""
        eps = self.rng.standard_normal((self.n_pairs, self.dim)) @ self.C  # rows (Cᵀz)ᵀ
        return np.concatenate([self.mean + eps, self.mean - eps])

    def tell(self, candidates: np.ndarray, fitness: np.ndarray) -> None:
        """Natural-gradient update of μ and C from the last pairs and their fitness ``(2n,)``."""
        eps = np.asarray(candidates, dtype=np.float64)[: self.n_pairs] - self.mean  # (n, dim)
        z = solve_triangular(self.C, eps.T, trans="T").T  # Cᵀz = ε  →  (n, dim)
        r_plus, r_minus, b, mu_scale, sigma_scale = self._shaped(fitness)
        g_mu, _ = npgpe_natural_gradient(z, self.C, mu_scale * r_plus, mu_scale * r_minus)
        _, g_C = npgpe_natural_gradient(z, self.C, sigma_scale * (r_plus - b),
                                        sigma_scale * (r_minus - b))
        self.mean = self.mean + self.learning_rate * g_mu
        self.C = self.C + self.sigma_learning_rate * g_C

    def state_dict(self) -> dict[str, Any]:
        return {**self._common_state(), "C": self.C.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._load_common(state)
        self.C = np.array(state["C"], dtype=np.float64)
