"""Aggregates across tasks: scores normalized per task by the paper's Random and best, then IQM,
mean and median with stratified-bootstrap intervals, performance profiles and the probability
of improvement (Agarwal et al. 2021), all from :mod:`policylab.bench.stats`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from policylab.bench import paper
from policylab.bench import stats as st
from policylab.bench.report.model import StoreData, make_cell


def normalized_scores(data: StoreData, algo: str) -> tuple[np.ndarray, list[str]]:
    """``(R, T)`` scores of ``algo`` normalized by the paper's Random and best per task, over
    the paper's tasks that have a spread and at least one done run; NaN pads missing runs."""
    cols: list[np.ndarray] = []
    tasks: list[str] = []
    for prow in paper.TABLE1:
        norm = paper.normalization(prow.task)
        if norm is None:
            continue
        vals = make_cell(data.group(prow.task, algo)).values
        if vals:
            cols.append((np.asarray(vals) - norm[0]) / (norm[1] - norm[0]))
            tasks.append(prow.task)
    if not cols:
        return np.empty((0, 0)), []
    n = max(len(c) for c in cols)
    out = np.full((n, len(cols)), np.nan)
    for t, c in enumerate(cols):
        out[: len(c), t] = c
    return out, tasks


def _align(x: np.ndarray, tx: list[str], y: np.ndarray, ty: list[str]
           ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    common = [t for t in tx if t in ty]
    return (x[:, [tx.index(t) for t in common]], y[:, [ty.index(t) for t in common]], common)


def profile_taus(scores: Sequence[np.ndarray]) -> np.ndarray:
    """Thresholds τ for the performance profiles: 0 … 1.5 (1 = the paper's best), widened to
    the data's range."""
    finite = [s[np.isfinite(s)] for s in scores if s.size]
    vals = np.concatenate(finite) if finite else np.array([0.0])
    lo = min(0.0, float(np.floor(vals.min() * 4) / 4)) if vals.size else 0.0
    hi = max(1.5, float(np.ceil(vals.max() * 4) / 4)) if vals.size else 1.5
    return np.linspace(max(lo, -2.0), min(hi, 5.0), 61)


def aggregates(stores: Sequence[StoreData], algos: Sequence[str], rng: np.random.Generator, *,
               n_resamples: int, confidence: float) -> dict[str, Any]:
    """IQM / mean / median with intervals, probability of improvement and profiles, per store
    (plus B-over-A per algorithm when comparing two).

    The draws from ``rng`` come in a fixed order (store, algorithm, statistic), so the same
    store, seed and options give the same numbers."""
    per_store: list[dict[str, Any]] = []
    scores: list[dict[str, tuple[np.ndarray, list[str]]]] = []
    for s in stores:
        sc = {a: normalized_scores(s, a) for a in algos}
        scores.append({a: v for a, v in sc.items() if v[1]})
    taus = profile_taus([m for sc in scores for m, _ in sc.values()])
    for sc in scores:
        agg: dict[str, Any] = {}
        prof: dict[str, Any] = {}
        for a, (m, tasks) in sc.items():
            res = st.aggregate(m, rng, n_resamples=n_resamples, confidence=confidence)
            agg[a] = {"tasks": tasks, "runs": int(np.isfinite(m).sum()),
                      **{k: vars(v) for k, v in res.items()}}
            lo, hi = st.performance_profile_ci(m, taus, rng, n_resamples=n_resamples // 2,
                                               confidence=confidence)
            prof[a] = {"value": st.performance_profile(m, taus), "lo": lo, "hi": hi}
        poi = []
        names = list(sc)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                x, y, common = _align(*sc[a], *sc[b])
                if not common:
                    continue
                iv = st.probability_of_improvement_ci(x, y, rng, n_resamples=n_resamples // 2,
                                                      confidence=confidence)
                poi.append({"x": a, "y": b, "tasks": len(common), **vars(iv)})
        per_store.append({"aggregate": agg, "profiles": prof, "poi": poi})
    out: dict[str, Any] = {"taus": taus, "stores": per_store}
    if len(stores) == 2:
        b_over_a = {}
        for a in algos:
            if a in scores[0] and a in scores[1]:
                y, x, common = _align(*scores[0][a], *scores[1][a])
                iv = st.probability_of_improvement_ci(x, y, rng, n_resamples=n_resamples // 2,
                                                      confidence=confidence)
                b_over_a[a] = {"tasks": len(common), **vars(iv)}
        out["b_over_a"] = b_over_a
    return out
