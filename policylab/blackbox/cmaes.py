"""CMA-ES (Hansen & Ostermeier 2001; Hansen 2016) through the ``cma`` package, ask/tell.

The covariance matrix adaptation evolution strategy samples θ_i = m + σ·y_i, y_i ~ N(0, C),
recombines the μ best into the new mean, and adapts C (rank-one update through the evolution
path p_c, rank-μ update from the selected steps) and σ (cumulative step-size adaptation through
p_σ). This module does not reimplement any of it: :class:`CMAES` drives Hansen's reference
implementation, ``cma.CMAEvolutionStrategy``, behind policylab's ask/tell contract (fitness
maximised; ``cma`` minimises, so it is told −fitness), with two additions:

- **Seeding**: ``cma`` draws its normal samples through its ``randn`` option, which is pointed at
  the caller's ``np.random.Generator`` (``rng.standard_normal``); NumPy's global RNG is never
  seeded or used.
- **Checkpoints without pickle**: :meth:`CMAES.state_dict` copies every array and scalar
  attribute of the strategy and of the objects that carry its adaptive state (the sampler with
  C, B, D; the step-size adaptation with p_σ; the diagonal decoding; the recombination weights,
  whose negative part ``cma`` finalises on the first ``tell``). :meth:`CMAES.load_state_dict`
  builds a fresh strategy with the same options and writes them back, so a restored strategy
  continues exactly as the uninterrupted one (same samples from the same generator state, same
  updates; tested). Histories kept only for ``cma``'s termination criteria and logging are not
  restored: this wrapper never asks ``cma`` to stop (the run's step budget does).
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import cma

__all__ = ["CMAES"]


def _cma() -> Any:
    """The ``cma`` package, imported on first use: it pulls in SciPy's stats and matplotlib
    (~1.8 s), which every other algorithm and the CLI would otherwise pay at start-up."""
    import cma

    return cma

# (path of the object under the strategy, attribute prefix in the state dict)
_STATE_OBJECTS = (("", ""), ("sm", "sm."), ("adapt_sigma", "adapt_sigma."),
                  ("sigma_vec", "sigma_vec."), ("sp.weights", "sp.weights."))


def _resolve(obj: Any, path: str) -> Any:
    for part in filter(None, path.split(".")):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


class CMAES:
    """CMA-ES, ask/tell: ``ask() -> (popsize, dim)``, ``tell(θs, fitness)``; fitness maximised.

    Args:
        mean: initial mean m ``(dim,)`` (dim ≥ 2, as ``cma`` requires).
        sigma0: initial step size σ_0.
        popsize: λ, samples per iteration (None: ``cma``'s default 4 + ⌊3 ln dim⌋).
        diagonal: learn only a diagonal C (sep-CMA-ES, linear cost in dim) instead of a full one.
        rng: the generator samples are drawn from (the caller checkpoints it).
        options: further ``cma`` options (e.g. ``{"CMA_active": False}``).

    ``mean``, ``sigma`` and ``C`` expose the current distribution θ ~ N(m, σ² C).
    """

    def __init__(self, mean: np.ndarray, sigma0: float = 1.0, popsize: int | None = None,
                 diagonal: bool = False, rng: np.random.Generator | None = None,
                 options: dict[str, Any] | None = None) -> None:
        self.x0 = np.array(mean, dtype=np.float64)
        if self.x0.ndim != 1 or len(self.x0) < 2:
            raise ValueError(f"CMA-ES needs a parameter vector of dim >= 2, got shape "
                             f"{self.x0.shape}; use a larger policy or CEM")
        self.sigma0 = float(sigma0)
        self.rng = rng if rng is not None else np.random.default_rng()
        self.options: dict[str, Any] = {"verbose": -9, "verb_disp": 0, "verb_log": 0}
        if popsize is not None:
            self.options["popsize"] = int(popsize)
        if diagonal:
            self.options["CMA_diagonal"] = True
        self.options.update(options or {})
        self.es = self._new_strategy()

    def _new_strategy(self) -> cma.CMAEvolutionStrategy:
        cma = _cma()
        rng = self.rng
        opts = dict(self.options)
        # samples come from our generator; seed=nan keeps cma off NumPy's global RNG
        opts.update(randn=lambda *shape: rng.standard_normal(shape), seed=np.nan)
        return cma.CMAEvolutionStrategy(self.x0, self.sigma0, opts)

    # ------------------------------------------------------------------ ask / tell
    @property
    def popsize(self) -> int:
        return int(self.es.popsize)

    @property
    def dim(self) -> int:
        return len(self.x0)

    @property
    def mean(self) -> np.ndarray:
        """m, the distribution mean ``(dim,)`` (a copy)."""
        return np.array(self.es.mean, dtype=np.float64)

    @property
    def sigma(self) -> float:
        """σ, the overall step size."""
        return float(self.es.sigma)

    @property
    def C(self) -> np.ndarray:
        """The covariance matrix ``(dim, dim)`` (θ ~ N(m, σ² C); a diagonal one when sep-CMA)."""
        sm = self.es.sm
        # sep-CMA (CMA_diagonal) samples from a constant N(0, I) and keeps its learnt scales in
        # sigma_vec: θ = m + σ · scaling ⊙ z, so C = diag(scaling) C_sm diag(scaling)
        C = np.asarray(sm.C if hasattr(sm, "C") else sm.variances, dtype=np.float64)
        C = np.diag(C) if C.ndim == 1 else C.copy()
        scaling = getattr(getattr(self.es, "sigma_vec", None), "scaling", None)
        if scaling is not None:
            d = np.broadcast_to(np.asarray(scaling, dtype=np.float64), (self.dim,))
            C *= np.outer(d, d)
        return C

    def ask(self) -> np.ndarray:
        """λ candidates ``(popsize, dim)``."""
        return np.asarray(self.es.ask(), dtype=np.float64)

    def tell(self, candidates: np.ndarray, fitness: np.ndarray) -> None:
        """Update from the candidates ``(n, dim)`` just asked and their fitness ``(n,)`` (higher is
        better); n is λ, or more when an iteration asked several populations."""
        f = -np.asarray(fitness, dtype=np.float64)  # cma minimises
        with warnings.catch_warnings():
            # more than λ candidates is rllab's batch mode, on purpose: cma weighs the μ best
            # positively and the worst negatively, the middle not at all
            warnings.filterwarnings("ignore", message="The number of solutions passed to `tell`")
            self.es.tell([np.asarray(c, dtype=np.float64) for c in candidates], f.tolist())

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Every array / scalar attribute of the strategy's adaptive parts (see module doc)."""
        attrs: dict[str, Any] = {}
        fortran: list[str] = []
        for path, prefix in _STATE_OBJECTS:
            obj = _resolve(self.es, path)
            if obj is None:
                continue
            for k, v in vars(obj).items():
                if isinstance(v, np.ndarray) and v.dtype != object:
                    attrs[prefix + k] = v.copy(order="K")
                    if v.ndim > 1 and v.flags.f_contiguous and not v.flags.c_contiguous:
                        fortran.append(prefix + k)
                elif isinstance(v, (bool, int, float, np.bool_, np.integer, np.floating)):
                    attrs[prefix + k] = v.item() if isinstance(v, np.generic) else v
        weights = np.asarray(list(self.es.sp.weights), dtype=np.float64)
        # memory layout matters for exactness: B from eigh is column-major, and a BLAS
        # product over a row-major copy sums in another order (differences of 1 ulp)
        cma = _cma()
        return {"cma_version": cma.__version__, "attrs": attrs, "weights": weights,
                "fortran_order": fortran}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        cma = _cma()
        if state.get("cma_version") != cma.__version__:
            warnings.warn(f"this CMA-ES state was saved with cma {state.get('cma_version')} "
                          f"but cma {cma.__version__} is installed; the restored strategy may "
                          "not continue exactly", stacklevel=2)
        from cma.utilities.utils import ElapsedWCTime

        es = self._new_strategy()
        es.sp.weights[:] = [float(w) for w in np.asarray(state["weights"])]
        fortran = set(state.get("fortran_order", []))
        for key, value in state["attrs"].items():
            path, _, name = key.rpartition(".")
            obj = _resolve(es, path)
            if obj is None:
                continue
            if isinstance(value, np.ndarray):
                value = np.array(value, order="F" if key in fortran else "C")
            setattr(obj, name, value)
        es.timer = ElapsedWCTime()  # cma makes it on the first ask (countiter == 0) only
        self.es = es
