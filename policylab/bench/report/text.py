"""How numbers and notes are written, the same in the Markdown table and on the page."""

from __future__ import annotations

import math
from collections.abc import Sequence

from policylab.bench import differences, paper
from policylab.bench.report.model import Cell, Row, TuningChoice


def num(v: float | None, digits: int = 1) -> str:
    """``v`` to ``digits`` decimals with a real minus sign; ``–`` for None or NaN."""
    if v is None or not math.isfinite(v):
        return "–"
    text = f"{v:.{digits}f}"
    if float(text) == 0:
        text = text.lstrip("-")  # no "−0.0"
    return text.replace("-", "−")  # a real minus sign


def ms(mean: float, std: float) -> str:
    """``mean ± std`` to one decimal."""
    return f"{num(mean)} ± {num(std)}"


def cell_notes(c: Cell) -> list[str]:
    """What a cell's number does not say by itself: fewer seeds than its row's other cells,
    failed runs, several configs pooled (the Markdown's and the page's brackets)."""
    out = []
    if c.stats is not None and c.stats.n < c.seeds_expected:
        out.append(f"n={c.stats.n}")
    if c.failed:
        out.append(f"{len(c.failed)} failed")
    if c.configs > 1:
        out.append(f"{c.configs} configs")
    return out


def short(text: str, limit: int = 60) -> str:
    """The last line of an error text (where Python puts the exception), cut to ``limit``."""
    line = text.strip().splitlines()[-1] if text.strip() else "no error text"
    return line if len(line) <= limit else line[: limit - 1] + "…"


class Notes:
    """Numbers the named differences in the order the table first uses them (rows, then
    algorithm columns, then stores), so that †k means the same in every output."""

    def __init__(self) -> None:
        self.order: list[differences.Difference] = []

    @classmethod
    def of(cls, rows: Sequence[Row], algos: Sequence[str]) -> Notes:
        """The numbering of every explained cell of ``rows``, in table order."""
        notes = cls()
        for row in rows:
            for a in algos:
                for cells in row.cells:
                    c = cells[a]
                    if c.stats is not None and c.inside_paper is False \
                            and c.explained is not None:
                        notes.ref(c.explained)
        return notes

    def ref(self, d: differences.Difference) -> int:
        if d not in self.order:
            self.order.append(d)
        return self.order.index(d) + 1

    def counts(self, rows: Sequence[Row]) -> tuple[int, int]:
        """(cells outside the paper's band, of them explained), over every store."""
        cells = [cs[a] for r in rows for cs in r.cells for a in cs]
        outside = [c for c in cells if c.inside_paper is False]
        return len(outside), sum(c.explained is not None for c in outside)


def setting_text(options: dict) -> str:
    """``learning_rate = 0.01, max_kl = 0.05`` (sorted by name)."""
    return ", ".join(f"{k} = {v}" for k, v in sorted(options.items())) or "the defaults"


def tuning_table(c: TuningChoice) -> tuple[str, list[str], list[list[str]]]:
    """A tuning choice as (caption, column heads, rows of cells): per setting the mean − std of
    each tuning task and the score, the chosen setting first in its caption."""
    algo = paper.ALGO_LABELS.get(c.algo, c.algo)
    labels = [r.label if (r := paper.row(t)) else t for t in c.tasks]
    caption = (f"{algo}, {c.group} tasks (sweep {c.sweep}): {setting_text(c.options)}, chosen "
               f"on {' and '.join(labels)}")
    rows = []
    for k, setting in enumerate(c.settings):
        vals = [num(c.mean_minus_std[t][k]) if t < len(c.mean_minus_std) else "–"
                for t in range(len(c.tasks))]
        score = num(c.scores[k], 2) if k < len(c.scores) else "–"
        rows.append([setting_text(setting), *vals, score])
    return caption, ["setting", *labels, "score"], rows
