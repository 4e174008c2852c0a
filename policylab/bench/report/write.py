"""The driver: read the stores, build the table and the aggregates, write every file through a
temporary file and a rename (a killed report leaves no half-written file)."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from policylab.bench import paper
from policylab.bench import stats as st
from policylab.bench.report.figures import aggregate_png, curve_png, profiles_png
from policylab.bench.report.markdown import table_markdown
from policylab.bench.report.model import build_rows, load_store
from policylab.bench.report.page import page_html
from policylab.bench.report.scores import aggregates
from policylab.bench.report.summary import summary
from policylab.errors import PolicylabError
from policylab.io import atomic_write_bytes, atomic_write_text


class _Progress:
    """A rich progress bar on stderr, or nothing."""

    def __init__(self, enabled: bool) -> None:
        self._p = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self._p = Progress(TextColumn("{task.description}"), BarColumn(),
                               MofNCompleteColumn(), console=Console(stderr=True),
                               transient=True)

    def add(self, description: str, total: int) -> Any:
        return self._p.add_task(description, total=total) if self._p else None

    def advance(self, job: Any) -> None:
        if self._p is not None and job is not None:
            self._p.advance(job)

    @contextmanager
    def running(self) -> Iterator[_Progress]:
        if self._p is None:
            yield self
            return
        with self._p:
            yield self


def _curve_path(task: str) -> str:
    parts = [re.sub(r"[^A-Za-z0-9._-]", "_", p) for p in task.split("/")]
    parts = [p if p not in ("", ".", "..") else "_" for p in parts]
    return "curves/" + "/".join(parts) + ".png"


def _labels(paths: Sequence[str]) -> list[str]:
    names = [Path(p).stem for p in paths]
    if len(set(names)) < len(names):
        return [f"{'AB'[i]} ({n})" for i, n in enumerate(names)]
    return names


def write_report(stores: Sequence[str | Path], out: str | Path, *, sweep: str | None = None,
                 seed: int = 0, n_resamples: int = 2000, confidence: float = 0.95,
                 smooth: int = 10, skip_empty_rows: bool = False,
                 progress: bool = False) -> list[Path]:
    """Write the report of one store (or two, side by side) into ``out``; returns the files."""
    if not 1 <= len(stores) <= 2:
        raise PolicylabError(f"pass one store, or two with --compare; got {len(stores)}.")
    if n_resamples < 100:
        raise PolicylabError(f"--resamples {n_resamples} is too few for an interval; use at "
                             "least 100 (default 2000).")
    if not 0.5 <= confidence < 1:
        raise PolicylabError(f"--confidence {confidence} is outside [0.5, 1); use e.g. 0.95.")
    if smooth < 1:
        raise PolicylabError(f"--smooth {smooth} must be at least 1 (iterations).")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise PolicylabError(f"--out {str(out)!r} is a file; pass a directory for the report.")
    labels = _labels([str(s) for s in stores])
    bar = _Progress(progress)
    with bar.running():
        data = [load_store(p, lab, sweep=sweep, progress=bar) for p, lab in zip(stores, labels)]
        rows, algos = build_rows(data, skip_empty=skip_empty_rows)
        rng = np.random.default_rng(seed)
        job = bar.add("intervals", 1)
        agg = aggregates(data, algos, rng, n_resamples=n_resamples, confidence=confidence)
        bar.advance(job)
        settings = {"alpha": st.ALPHA, "ddof": st.DDOF, "band_k": 2.0,
                    "printed_precision": paper.PRINTED_PRECISION, "seed": seed,
                    "n_resamples": n_resamples, "confidence": confidence,
                    "smooth_iterations": smooth, "sweep": sweep,
                    "bootstrap": "stratified, percentile (scipy.stats.bootstrap)"}
        written: list[Path] = []
        curve_files: dict[str, str] = {}
        job = bar.add("learning curves", len(rows))
        for row in rows:
            png = curve_png(row, data, algos, smooth)
            if png is not None:
                rel = _curve_path(row.task)
                atomic_write_bytes(out / rel, png)
                curve_files[row.task] = rel
                written.append(out / rel)
            bar.advance(job)
        atomic_write_bytes(out / "aggregate.png", aggregate_png(agg, data, algos, confidence))
        atomic_write_bytes(out / "profiles.png", profiles_png(agg, data, algos))
        atomic_write_text(out / "table1.md", table_markdown(rows, algos, data))
        atomic_write_text(out / "index.html",
                          page_html(rows, algos, data, agg, curve_files, settings))
        written += [out / n for n in ("aggregate.png", "profiles.png", "table1.md",
                                      "index.html", "summary.json")]
        files = sorted(str(p.relative_to(out)) for p in written)
        doc = summary(rows, algos, data, agg, settings, files)
        atomic_write_text(out / "summary.json",
                          json.dumps(doc, indent=1, ensure_ascii=False, allow_nan=False) + "\n")
    return written
