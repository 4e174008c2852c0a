"""``index.html``: the table, the agreement, the aggregates and the pictures, rendered from the
Jinja2 template ``templates/index.html.j2`` with autoescaping on.

This module turns the table model into plain view records (strings, numbers, flags) in the
order the page shows them; the template only lays them out. The page is self-contained: the CSS
is inlined from ``templates/report.css`` and the pictures are the PNGs written beside it.
"""

from __future__ import annotations

import urllib.parse
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import jinja2

from policylab.bench import paper
from policylab.bench import stats as st
from policylab.bench.report.model import Cell, Row, StoreData, overall_agreement
from policylab.bench.report.text import Notes, cell_notes, ms, num, short, tuning_table


@dataclass(frozen=True)
class OursView:
    """One store's part of a table cell."""

    kind: str
    """``ok`` (a number), ``fail`` (every seed failed) or ``miss`` (running, pending, not run)."""
    tag: str
    """``A: `` / ``B: `` when comparing two stores."""
    text: str
    title: str = ""
    bold: bool = False
    note: str = ""
    """``n=2, 1 failed``: what the number rests on, when it is less than the store's best."""
    outside: bool = False
    """Outside the paper's mean ± 2 std (†)."""
    mark: int = 0
    """The named difference that accounts for it (†k), 0: none."""
    mark_note: str = ""
    diff_p: float | None = None
    """Compare mode, B's part: Welch p between the stores where it is below α (‡)."""


def _ours(c: Cell, tag: str, diff_p: float | None, notes: Notes) -> OursView:
    if c.stats is None:
        if c.status == "failed":
            return OursView("fail", tag, short(c.error, 80), title=c.error)
        return OursView("miss", tag, c.status)
    extra = cell_notes(c)
    title = (f"seeds {c.seeds}; p vs best {num(c.p_vs_best, 3)}; "
             f"Welch p vs paper {num(c.p_vs_paper, 3)}")
    if c.failed:
        title += "; failed: " + "; ".join(f"seed {s}: {short(e, 120)}" for s, e in c.failed)
    outside = c.inside_paper is False
    explained = c.explained if outside else None
    return OursView("ok", tag, ms(c.stats.mean, c.stats.std), title=title, bold=c.bold,
                    note=", ".join(extra), outside=outside,
                    mark=notes.ref(explained) if explained is not None else 0,
                    mark_note=explained.note if explained is not None else "", diff_p=diff_p)


def _table(rows: Sequence[Row], algos: Sequence[str], notes: Notes, compare: bool
           ) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    category = None
    for row in rows:
        cells = []
        for a in algos:
            diff_p = row.p_between.get(a) if compare else None
            if diff_p is not None and not diff_p < st.ALPHA:
                diff_p = None
            ours = [_ours(cs[a], f"{'AB'[si]}: " if compare else "",
                          diff_p if si == 1 else None, notes)
                    for si, cs in enumerate(row.cells)]
            pc = row.paper.cells.get(a) if row.paper else None
            if pc is not None:
                theirs: dict[str, Any] | None = {"bold": a in row.paper_bold,
                                                 "text": ms(pc.mean, pc.std)}
            elif row.paper and a in row.paper.missing:
                theirs = {"bold": False, "text": row.paper.missing[a]}
            else:
                theirs = None
            cells.append({"ours": ours, "paper": theirs})
        out.append({"category": row.category if row.category != category else None,
                    "task": row.task, "label": row.label,
                    "doubt": bool(row.paper and row.paper.sign_doubtful), "cells": cells})
        category = row.category
    return out


def _agreement(rows: Sequence[Row], stores: Sequence[StoreData]) -> list[dict[str, Any]]:
    """Per row and store: Kendall's τ between our ranking and the paper's, and the bold sets."""
    out = []
    for row in rows:
        for si, ag in enumerate(row.agreement):
            if len(ag.algos) < 2:
                continue
            out.append({
                "label": row.label, "store": stores[si].label if len(stores) > 1 else "",
                "algos": len(ag.algos), "tau": ag.tau, "p": ag.tau_p, "agree": ag.bold_agree,
                "ours": ", ".join(paper.ALGO_LABELS.get(a, a) for a in ag.bold_ours),
                "theirs": ", ".join(paper.ALGO_LABELS.get(a, a) for a in ag.bold_paper)})
    return out


def _aggregate_tables(agg: dict[str, Any], stores: Sequence[StoreData], algos: Sequence[str]
                      ) -> list[dict[str, Any]]:
    tables = []
    for si, s in enumerate(agg["stores"]):
        rows = [{"label": paper.ALGO_LABELS.get(a, a),
                 "stats": [s["aggregate"][a][k] for k in ("iqm", "mean", "median")],
                 "tasks": len(s["aggregate"][a]["tasks"]), "runs": s["aggregate"][a]["runs"]}
                for a in algos if a in s["aggregate"]]
        tables.append({"title": stores[si].label if len(stores) > 1 else "", "rows": rows})
    return tables


def _shade(value: float) -> str:
    """Green above ½ (the row wins), red below, stronger the further from ½."""
    if value >= 0.5:
        return f"rgba(39,174,96,{max(value - 0.5, 0) * 1.4:.2f})"
    return f"rgba(192,57,43,{(0.5 - value) * 1.4:.2f})"


def _poi_tables(agg: dict[str, Any], stores: Sequence[StoreData], algos: Sequence[str]
                ) -> list[dict[str, Any]]:
    """Per store: P(row > column) between every two algorithms that share a task."""
    tables = []
    for si, s in enumerate(agg["stores"]):
        names = [a for a in algos if a in s["aggregate"]]
        if len(names) < 2:
            continue
        val: dict[tuple[str, str], dict[str, Any]] = {}
        for p in s["poi"]:
            val[(p["x"], p["y"])] = p
            val[(p["y"], p["x"])] = {"value": 1 - p["value"], "lo": 1 - p["hi"],
                                     "hi": 1 - p["lo"], "tasks": p["tasks"]}
        rows = []
        for a in names:
            cells: list[dict[str, Any] | None] = []
            for b in names:
                p = val.get((a, b))
                cells.append(None if a == b or p is None else {**p, "shade": _shade(p["value"])})
            rows.append({"label": paper.ALGO_LABELS.get(a, a), "cells": cells})
        tables.append({"title": stores[si].label if len(stores) > 1 else "",
                       "names": [paper.ALGO_LABELS.get(b, b) for b in names], "rows": rows})
    return tables


@cache
def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("policylab.bench.report", "templates"),
        autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True,
        lstrip_blocks=True, keep_trailing_newline=True)
    env.filters["num"] = num
    env.filters["fmt"] = format
    env.filters["urlquote"] = urllib.parse.quote
    return env


def page_html(rows: Sequence[Row], algos: Sequence[str], stores: Sequence[StoreData],
              agg: dict[str, Any], curve_files: dict[str, str], settings: dict[str, Any]) -> str:
    """``index.html``: the table, the agreement, the aggregates and the pictures."""
    compare = len(stores) == 2
    notes = Notes.of(rows, algos)
    outside, explained = notes.counts(rows)
    metas = []
    for s in stores:
        c = s.counts()
        commits = sorted({r.git_commit[:10] for r in s.runs if r.git_commit})
        metas.append({"label": s.label, "path": s.path, "done": c["done"], "failed": c["failed"],
                      "active": c["pending"] + c["running"], "seeds_per_cell": s.seeds_per_cell,
                      "commits": ", ".join(commits) or "not recorded"})
    overall = []
    for si, s in enumerate(stores):
        o = overall_agreement(rows, si)
        if o["rows"]:
            overall.append({**o, "who": f"{s.label}: over" if compare else "Over"})
    b_over_a = [{"label": paper.ALGO_LABELS.get(a, a), **v}
                for a, v in agg.get("b_over_a", {}).items()]
    return _environment().get_template("index.html.j2").render(
        compare=compare, stores=metas, algo_labels=[paper.ALGO_LABELS.get(a, a) for a in algos],
        table=_table(rows, algos, notes, compare), outside=outside, explained=explained,
        notes=[{"kind": d.kind, "note": d.note.rstrip("."), "evidence": d.evidence}
               for d in notes.order],
        overall=overall, agreement=_agreement(rows, stores),
        aggregate_tables=_aggregate_tables(agg, stores, algos),
        confidence=settings["confidence"], poi_tables=_poi_tables(agg, stores, algos),
        b_over_a=b_over_a, curves=list(curve_files.items()), settings=settings,
        tuning=[dict(zip(("caption", "head", "rows"), tuning_table(c)))
                for s in stores for c in s.tuning])
