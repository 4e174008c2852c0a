"""``summary.json``: every number the report shows, NaN written as ``null``."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from policylab.bench import paper
from policylab.bench.report.model import Cell, Row, StoreData, overall_agreement

FORMAT = "policylab-report"
VERSION = 1


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, frozenset, set)):
        items = sorted(obj) if isinstance(obj, (set, frozenset)) else obj
        return [_jsonable(v) for v in items]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def _cell_json(c: Cell) -> dict[str, Any]:
    return {
        "status": c.status, "values": c.values, "seeds": c.seeds,
        "mean": c.stats.mean if c.stats else None, "std": c.stats.std if c.stats else None,
        "n": c.stats.n if c.stats else 0, "bold": c.bold, "p_vs_best": c.p_vs_best,
        "inside_paper_2std": c.inside_paper, "p_vs_paper": c.p_vs_paper,
        "failed": [{"seed": s, "error": e} for s, e in c.failed], "pending_or_running": c.active,
        "configs": c.configs,
        "explained": vars(c.explained) if c.explained else None,
    }


def summary(rows: Sequence[Row], algos: Sequence[str], stores: Sequence[StoreData],
            agg: dict[str, Any], settings: dict[str, Any], files: list[str]) -> dict[str, Any]:
    """Every number the report shows."""
    out_rows = []
    for row in rows:
        cells = {}
        for a in algos:
            pc = row.paper.cells.get(a) if row.paper else None
            cells[a] = {
                "paper": vars(pc) if pc else None,
                "paper_missing": row.paper.missing.get(a) if row.paper else None,
                "paper_bold": a in row.paper_bold,
                "stores": [_cell_json(cs[a]) for cs in row.cells],
                "p_between_stores": row.p_between.get(a),
            }
        out_rows.append({
            "task": row.task, "label": row.label, "category": row.category,
            "sign_doubtful": bool(row.paper and row.paper.sign_doubtful), "cells": cells,
            "agreement": [{"algos": ag.algos, "kendall_tau": ag.tau, "kendall_p": ag.tau_p,
                           "bold_ours": ag.bold_ours, "bold_paper": ag.bold_paper,
                           "bold_agree": ag.bold_agree} for ag in row.agreement],
        })
    store_info = []
    for si, s in enumerate(stores):
        store_info.append({
            "path": s.path, "label": s.label, "counts": s.counts(),
            "seeds_per_cell": s.seeds_per_cell, "agreement": overall_agreement(rows, si),
            "sweeps": sorted({r.sweep for r in s.runs}),
            "tuning": [vars(c) for c in s.tuning],
            "git_commits": sorted({r.git_commit for r in s.runs if r.git_commit}),
            "hosts": sorted({r.host for r in s.runs if r.host}),
            "versions": sorted({json.dumps(r.versions, sort_keys=True) for r in s.runs
                                if r.versions}),
        })
    return _jsonable({
        "format": FORMAT, "version": VERSION, "paper": paper.SOURCE, "settings": settings,
        "algorithms": list(algos), "stores": store_info, "rows": out_rows,
        "aggregates": agg, "files": files,
    })
