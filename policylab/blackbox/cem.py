"""The cross-entropy method over a diagonal Gaussian (Rubinstein 1999; Szita & Lőrincz 2006).

Each iteration samples θ_i ~ N(μ, diag(s²)), i = 1 … n, keeps the ``n_elite = ⌈ρ·n⌉`` best and
refits the Gaussian to them by maximum likelihood:

    μ ← mean(θ_elite),   σ ← std(θ_elite)

The sampling std adds decaying extra noise so the distribution does not collapse early (Szita &
Lőrincz 2006, as in rllab's CEM, Duan et al. 2016):

    s_t² = σ_t² + σ_extra² · max(1 − t / t_decay, 0)
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["CEM", "cem_fit", "elite_indices", "sample_std"]


def sample_std(std: np.ndarray, extra_std: float, iteration: int,
               extra_decay_time: float) -> np.ndarray:
    """s_t = sqrt(σ² + σ_extra² · max(1 − t / t_decay, 0)).  Shapes: std (dim,) → (dim,)."""
    extra_var_mult = max(1.0 - iteration / extra_decay_time, 0.0) if extra_decay_time > 0 else 0.0
    return np.sqrt(std ** 2 + extra_std ** 2 * extra_var_mult)


def elite_indices(fitness: np.ndarray, n_elite: int) -> np.ndarray:
    """Indices of the ``n_elite`` highest fitnesses, best first (ties: lower index first).

    Shapes: fitness (n,) → (n_elite,).
    """
    return np.argsort(-np.asarray(fitness, dtype=float), kind="stable")[:n_elite]


def cem_fit(elite: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Maximum-likelihood diagonal Gaussian of the elite: (mean, std).

    Shapes: elite (m, dim) → two (dim,) arrays.
    """
    return elite.mean(axis=0), elite.std(axis=0)


class CEM:
    """Cross-entropy method, ask/tell: ``ask() -> (popsize, dim)``, ``tell(θs, fitness)``.

    Fitness is maximised. ``mean`` is the current distribution mean (the policy to deploy).

    Args:
        mean: initial μ ``(dim,)``.
        init_std: initial σ (a scalar for every coordinate).
        popsize: n, samples per iteration.
        elite_frac: ρ; ``n_elite = max(1, round(ρ·n))``.
        extra_std: σ_extra of the decaying extra noise.
        extra_decay_time: t_decay, iterations over which the extra variance decays to 0.
        rng: the generator samples are drawn from (the caller checkpoints it).
    """

    def __init__(self, mean: np.ndarray, init_std: float = 1.0, popsize: int = 100,
                 elite_frac: float = 0.05, extra_std: float = 1.0,
                 extra_decay_time: float = 100.0, rng: np.random.Generator | None = None) -> None:
        self.mean = np.array(mean, dtype=np.float64)  # (dim,) μ
        self.std = np.full_like(self.mean, float(init_std))  # (dim,) σ
        self.popsize = int(popsize)
        self.n_elite = max(1, int(round(elite_frac * self.popsize)))
        self.extra_std = float(extra_std)
        self.extra_decay_time = float(extra_decay_time)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.iteration = 0
        self.elite_fitness = np.full(self.n_elite, np.nan)  # (n_elite,) of the last tell

    @property
    def dim(self) -> int:
        return len(self.mean)

    def ask(self) -> np.ndarray:
        """θ_i = μ + s_t ⊙ z_i, z_i ~ N(0, I): ``(popsize, dim)``."""
        s = sample_std(self.std, self.extra_std, self.iteration, self.extra_decay_time)
        # μ + z ⊙ s computed in place on the draws: the same products and sums (IEEE + and ×
        # commute), without two more (popsize, dim) temporaries
        theta = self.rng.standard_normal((self.popsize, self.dim))
        theta *= s
        theta += self.mean
        return theta

    def tell(self, candidates: np.ndarray, fitness: np.ndarray) -> None:
        """Refit (μ, σ) to the elite of ``candidates`` ``(n, dim)`` by ``fitness`` ``(n,)``."""
        candidates = np.asarray(candidates, dtype=np.float64)
        idx = elite_indices(fitness, self.n_elite)
        self.mean, self.std = cem_fit(candidates[idx])
        self.elite_fitness = np.asarray(fitness, dtype=float)[idx]
        self.iteration += 1

    @property
    def sampling_std(self) -> np.ndarray:
        """s_t, the std the next ``ask`` samples with ``(dim,)``."""
        return sample_std(self.std, self.extra_std, self.iteration, self.extra_decay_time)

    def state_dict(self) -> dict[str, Any]:
        """μ, σ and the iteration counter (the generator is the caller's to save)."""
        return {"mean": self.mean.copy(), "std": self.std.copy(), "iteration": self.iteration,
                "elite_fitness": self.elite_fitness.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.mean = np.array(state["mean"], dtype=np.float64)
        self.std = np.array(state["std"], dtype=np.float64)
        self.iteration = int(state["iteration"])
        self.elite_fitness = np.array(state["elite_fitness"], dtype=float)
