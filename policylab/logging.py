"""Run logs: a CSV row per iteration (always), TensorBoard (when installed), a rich progress bar.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from policylab.checkpoint import atomic_write_text

CSV_NAME = "progress.csv"


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def read_csv(path: str | Path) -> list[dict[str, float]]:
    """Rows of a ``progress.csv`` as floats (blank cells become NaN)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.append({k: float(v) if v not in ("", None) else math.nan for k, v in r.items()})
    return rows


class RunLogger:
    """Writes one row per training iteration.

    ``run_dir=None`` keeps rows in memory only (``.rows``). On resume, rows past the checkpoint's
    iteration (logged after the last checkpoint of a killed run) are dropped, so the CSV of a
    resumed run equals that of an uninterrupted one.
    """

    def __init__(self, run_dir: str | Path | None, *, total_timesteps: int, progress: bool,
                 description: str = "training", resume_iteration: int | None = None,
                 tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.rows: list[dict[str, Any]] = []
        self._header: list[str] = []
        self._tb = None
        if self.run_dir is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            path = self.run_dir / CSV_NAME
            if resume_iteration is not None and path.is_file():
                with open(path, newline="") as f:
                    reader = csv.DictReader(f)
                    self._header = list(reader.fieldnames or [])
                    self.rows = [r for r in reader
                                 if r.get("iteration")
                                 and float(r["iteration"]) <= resume_iteration]
                self._rewrite()
            elif path.is_file():
                path.unlink()
            if tensorboard:
                try:
                    from torch.utils.tensorboard import SummaryWriter

                    self._tb = SummaryWriter(str(self.run_dir / "tb"))
                except Exception:  # tensorboard not installed: CSV is always there
                    self._tb = None
        self._progress = None
        if progress:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("return {task.fields[ret]}"), TextColumn("{task.fields[fps]} fps"),
                TimeElapsedColumn(), TimeRemainingColumn(), transient=False,
                console=Console(stderr=True),
            )
            self._progress.start()
            self._task = self._progress.add_task(description, total=total_timesteps, ret="-",
                                                 fps="-")

    def _rewrite(self) -> None:
        assert self.run_dir is not None
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self._header, extrasaction="ignore")
        w.writeheader()
        for r in self.rows:
            w.writerow({k: _fmt(r.get(k, "")) for k in self._header})
        atomic_write_text(self.run_dir / CSV_NAME, buf.getvalue())

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one iteration's metrics."""
        row = dict(row)
        self.rows.append(row)
        if self.run_dir is not None:
            new = [k for k in row if k not in self._header]
            if new or len(self.rows) == 1:
                self._header += new
                self._rewrite()
            else:
                with open(self.run_dir / CSV_NAME, "a", newline="") as f:
                    csv.DictWriter(f, fieldnames=self._header, extrasaction="ignore").writerow(
                        {k: _fmt(row.get(k, "")) for k in self._header})
        if self._tb is not None:
            step = int(row.get("timesteps", len(self.rows)))
            for k, v in row.items():
                if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)):
                    self._tb.add_scalar(k, v, step)
        if self._progress is not None:
            ret = row.get("episode_return_mean", math.nan)
            self._progress.update(
                self._task, completed=min(int(row.get("timesteps", 0)),
                                          self._progress.tasks[0].total or 0),
                ret="-" if not isinstance(ret, float) or math.isnan(ret) else f"{ret:.1f}",
                fps=f"{row.get('fps', 0):.0f}")

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None
