"""The table model: a store's runs read once (:func:`load_store`), then one :class:`Row` per task
of cells per store (:func:`build_rows`), each cell carrying every number any output shows.

The Markdown, JSON and HTML writers only format what is here; they compute nothing new.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from policylab.bench import differences, paper
from policylab.bench import stats as st
from policylab.bench.store import TUNE_SUFFIX, RunRecord, Store, config_hash
from policylab.errors import PolicylabError

ACTIVE = ("pending", "running")


# ----------------------------------------------------------------------------- loading

@dataclass
class Curve:
    """One run's per-iteration average return. Shapes: x, y (K,), iterations without a finished
    episode dropped."""

    seed: int
    x: np.ndarray
    y: np.ndarray


@dataclass
class TuningChoice:
    """One stored choice of the tuning protocol (``policylab bench --grid``)."""

    sweep: str
    group: str
    algo: str
    options: dict[str, Any]
    """The chosen setting."""
    tasks: list[str]
    """The starred tasks it was tuned on."""
    settings: list[dict[str, Any]]
    mean_minus_std: list[list[float | None]]
    """(tasks, settings): mean − std of the metric over the seeds (None: a run missing)."""
    scores: list[float | None]
    """Per setting: the min-max normalised mean − std averaged over the tasks (best = chosen)."""


@dataclass
class StoreData:
    """What the report needs from one store: its runs grouped by (task, algorithm)."""

    path: str
    label: str
    runs: list[RunRecord]
    curves: dict[int, Curve] = field(default_factory=dict)
    """Run id → curve, for done runs."""
    tuning: list[TuningChoice] = field(default_factory=list)
    """The tuning choices behind the table's sweeps (their runs are not in the table)."""

    def group(self, task: str, algo: str) -> list[RunRecord]:
        return [r for r in self.runs if r.task == task and r.algo == algo]

    @property
    def tasks(self) -> list[str]:
        return sorted({r.task for r in self.runs})

    @property
    def algos(self) -> list[str]:
        return sorted({r.algo for r in self.runs})

    @property
    def seeds_per_cell(self) -> int:
        """The most done runs any (task, algorithm) has."""
        n: dict[tuple[str, str], int] = {}
        for r in self.runs:
            if r.status == "done":
                n[(r.task, r.algo)] = n.get((r.task, r.algo), 0) + 1
        return max(n.values(), default=0)

    def counts(self) -> dict[str, int]:
        out = {s: 0 for s in ("pending", "running", "done", "failed")}
        for r in self.runs:
            out[r.status] = out.get(r.status, 0) + 1
        return out


def load_store(path: str | Path, label: str, *, sweep: str | None = None,
               progress: Any = None) -> StoreData:
    """Read the runs (of ``sweep``, or all) and the curves of the done runs of a store."""
    store = Store.open(path)
    try:
        if sweep is not None and sweep not in store.sweeps():
            names = ", ".join(store.sweeps()) or "none"
            raise PolicylabError(
                f"the store {str(path)!r} has no sweep {sweep!r}; its sweeps are: {names}.")
        runs = store.runs(sweep)
        if sweep is None:  # a tuning sweep's other settings are not the table's cells
            runs = [r for r in runs if not r.sweep.endswith(TUNE_SUFFIX)]
        sweeps = {r.sweep for r in runs}
        tuning = [_choice(c) for c in store.tuning() if c["sweep"] in sweeps]
        data = StoreData(str(path), label, runs, tuning=tuning)
        done = [r for r in runs if r.status == "done"]
        if not done:
            where = f" in sweep {sweep!r}" if sweep else ""
            raise PolicylabError(
                f"the store {str(path)!r} holds no finished runs{where} ({len(runs)} runs, none "
                "done); let `policylab bench` finish some runs first.")
        job = progress.add(f"reading {Path(path).name}", len(done)) if progress else None
        for r in done:
            its = store.iterations(r.id)
            x = np.array([it.timesteps for it in its], dtype=float)
            y = np.array([it.return_mean for it in its], dtype=float)
            ok = np.isfinite(y)
            data.curves[r.id] = Curve(r.seed, x[ok], y[ok])
            if job is not None:
                progress.advance(job)
        return data
    finally:
        store.close()


def _choice(c: dict[str, Any]) -> TuningChoice:
    from policylab.bench.runner import choose_setting

    d = c["detail"]
    mms = [[None if v is None else float(v) for v in row] for row in d.get("mean_minus_std", [])]
    a = np.array([[-np.inf if v is None else v for v in row] for row in mms], dtype=float)
    scores = [float(x) if np.isfinite(x) else None for x in choose_setting(a)[1]] if a.size \
        else []
    return TuningChoice(c["sweep"], c["group"], c["algo"], dict(c["options"]),
                        list(d.get("tasks", [])), list(d.get("settings", [])), mms, scores)


# ----------------------------------------------------------------------------- the table

@dataclass
class Cell:
    """One (task, algorithm) of one store."""

    status: str
    """``ok`` (at least one done run), ``failed``, ``running``, ``pending`` or ``not run``."""
    values: list[float]
    seeds: list[int]
    stats: st.CellStats | None
    failed: list[tuple[int, str]]
    active: int
    configs: int
    seeds_expected: int = paper.N_SEEDS
    """The most seeds any cell of the store has: fewer are marked ``[n=k]``."""
    bold: bool = False
    p_vs_best: float | None = None
    inside_paper: bool | None = None
    p_vs_paper: float | None = None
    explained: differences.Difference | None = None
    """For a cell outside the paper's band: the named difference that accounts for it."""

    @property
    def error(self) -> str:
        return self.failed[0][1] if self.failed else ""


@dataclass
class Agreement:
    """How one store's row agrees with the paper's row (algorithms both have)."""

    algos: list[str]
    tau: float
    tau_p: float
    bold_ours: list[str]
    bold_paper: list[str]

    @property
    def bold_agree(self) -> bool | None:
        return None if len(self.algos) < 2 else set(self.bold_ours) == set(self.bold_paper)


@dataclass
class Row:
    task: str
    label: str
    category: str
    paper: paper.PaperRow | None
    paper_bold: frozenset[str]
    cells: list[dict[str, Cell]]
    """One mapping algo → cell per store."""
    agreement: list[Agreement]
    p_between: dict[str, float] = field(default_factory=dict)
    """Compare mode: algo → Welch p-value between the two stores."""


def make_cell(runs: list[RunRecord]) -> Cell:
    """The cell of one (task, algorithm)'s runs, before the row's tests fill in bold etc."""
    done = [r for r in runs if r.status == "done" and r.metric is not None
            and math.isfinite(r.metric)]
    failed = [(r.seed, (r.error or "no error text").strip()) for r in runs
              if r.status == "failed"]
    failed += [(r.seed, "finished without a completed episode, so it has no metric")
               for r in runs if r.status == "done" and r not in done]
    active = sum(r.status in ACTIVE for r in runs)
    configs = len({config_hash(r.config) for r in runs})
    values = [float(r.metric) for r in done]  # type: ignore[arg-type]
    if done:
        status = "ok"
    elif failed:
        status = "failed"
    elif any(r.status == "running" for r in runs):
        status = "running"
    elif active:
        status = "pending"
    else:
        status = "not run"
    stats = st.cell_stats(values) if values else None
    return Cell(status, values, [r.seed for r in done], stats, failed, active, configs)


def _paper_stats(prow: paper.PaperRow, algos: Sequence[str] | None = None
                 ) -> dict[str, st.CellStats]:
    return {a: st.CellStats(c.mean, c.std, c.n) for a, c in prow.cells.items()
            if c is not None and (algos is None or a in algos)}


def build_rows(stores: Sequence[StoreData], *, skip_empty: bool = False,
               alpha: float = st.ALPHA) -> tuple[list[Row], list[str]]:
    """The table: rows (paper's order, then tasks the paper lacks) and the algorithm columns
    (the paper's order, then others)."""
    from policylab.envs.options import split_options

    ran_tasks = {t for s in stores for t in s.tasks}
    ran_algos = {a for s in stores for a in s.algos}
    algos = list(paper.ALGOS) + sorted(ran_algos - set(paper.ALGOS))
    # a variant ``ID?key=value`` of a paper task follows its row and is compared with it
    variants: dict[str, list[str]] = {}
    for t in sorted(ran_tasks):
        base = split_options(t)[0]
        if base != t and paper.row(base) is not None:
            variants.setdefault(base, []).append(t)
    placed = {v for vs in variants.values() for v in vs}
    tasks = [t for r in paper.TABLE1 for t in (r.task, *variants.get(r.task, []))]
    tasks += sorted(ran_tasks - set(tasks) - placed)
    rows: list[Row] = []
    for task in tasks:
        if skip_empty and task not in ran_tasks:
            continue
        base = split_options(task)[0]
        variant = base != task
        prow = paper.row(base)
        paper_bold = st.bold_from_stats(_paper_stats(prow), alpha).bold if prow else frozenset()
        cells_per_store: list[dict[str, Cell]] = []
        agreements: list[Agreement] = []
        for s in stores:
            cells = {a: make_cell(s.group(task, a)) for a in algos}
            for c in cells.values():
                c.seeds_expected = s.seeds_per_cell
            samples = {a: c.values for a, c in cells.items() if c.values}
            bold = st.bold_from_samples(samples, alpha)
            for a, c in cells.items():
                if c.stats is None:
                    continue
                c.bold = a in bold.bold
                c.p_vs_best = bold.p_vs_best.get(a)
                pc = prow.cells.get(a) if prow else None
                if pc is not None:
                    c.inside_paper = st.inside_band(c.stats.mean, pc.mean, pc.std, 2.0,
                                                    paper.PRINTED_PRECISION)
                    c.p_vs_paper = st.welch_p_from_stats(c.stats.mean, c.stats.std, c.stats.n,
                                                         pc.mean, pc.std, pc.n)
                    if c.inside_paper is False:
                        configs = [r.config for r in s.group(task, a) if r.status == "done"]
                        c.explained = differences.explain(base, a, configs)
            cells_per_store.append(cells)
            if prow is not None and not variant:  # a variant row is no ranking of the paper's
                common = [a for a in algos if a in samples and prow.cells.get(a) is not None]
                ours = st.bold_from_samples({a: samples[a] for a in common}, alpha)
                theirs = st.bold_from_stats(_paper_stats(prow, common), alpha)
                ours_means = [st.cell_stats(samples[a]).mean for a in common]
                paper_means = [_paper_stats(prow)[a].mean for a in common]
                tau, tau_p = st.kendall_tau(ours_means, paper_means)
                agreements.append(Agreement(common, tau, tau_p,
                                            [a for a in common if a in ours.bold],
                                            [a for a in common if a in theirs.bold]))
        label = prow.label if prow else task
        if variant and prow is not None:
            label += f" [{task.partition('?')[2]}]"
        row = Row(task, label, prow.category if prow else "other", prow,
                  paper_bold, cells_per_store, agreements)
        if len(stores) == 2:
            for a in algos:
                va, vb = cells_per_store[0][a].values, cells_per_store[1][a].values
                if va and vb:
                    row.p_between[a] = st.welch_p(va, vb)
        rows.append(row)
    return rows, algos


def overall_agreement(rows: Sequence[Row], store: int = 0) -> dict[str, Any]:
    """Over the rows where ``store`` has runs of two or more algorithms the paper reports (what
    a ranking needs): how many rows, on how many the bold sets agree, and the median Kendall τ
    (rows where it is defined)."""
    ags = [r.agreement[store] for r in rows if len(r.agreement) > store
           and len(r.agreement[store].algos) >= 2]
    taus = [ag.tau for ag in ags if math.isfinite(ag.tau)]
    return {"rows": len(ags), "bold_agree": sum(bool(ag.bold_agree) for ag in ags),
            "median_tau": float(np.median(taus)) if taus else float("nan")}
