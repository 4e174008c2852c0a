"""Differences from Duan et al. (2016) that we can name, so the report can say why a cell
disagrees with the paper instead of only that it does.

Two kinds:

- **task** differences, listed as data in ``differences.yaml`` beside this file: a task (or
  several) and the columns it affects, one sentence saying what differs, and the measurement
  that supports it. They describe how our task differs from the one the paper ran (or appears to
  have run), established by experiments whose commands the entry names. The same file holds
  **sign** entries: printed values whose minus sign the transcription lost, where the reward's
  definition says which sign it must have.
- **protocol** differences, found from the runs themselves: a learning algorithm's cell run at a
  protocol other than ``paper`` (fewer samples per run) cannot be compared with the paper's
  number, whatever the task. Random's cells do not depend on the budget.

:func:`explain` returns the difference that applies to a (task, algorithm) cell of runs, or None.
The report marks a cell outside the paper's mean ± 2 std that has one as *explained* and lists
the sentences under the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import yaml

from policylab.errors import PolicylabError

BUDGET_FREE = frozenset({"random"})
"""Columns whose number does not depend on the samples per run."""


@dataclass(frozen=True)
class Difference:
    """One named difference between a cell of ours and the paper's."""

    kind: str
    """``task`` or ``protocol``."""
    note: str
    """One sentence: what differs."""
    evidence: str = ""
    """What was measured to support it (commands, numbers)."""


@dataclass(frozen=True)
class _Entry:
    tasks: frozenset[str]
    algos: frozenset[str] | None
    """None: every column."""
    diff: Difference
    fixed_by: tuple[tuple[str, Any], ...] = ()
    """Task options that remove the difference: a cell whose runs all ran with them (the
    ``paper`` protocol's task variants, ``ID?key=value``) is not covered by the entry."""


def _parse(doc: Any) -> tuple[_Entry, ...]:
    if not isinstance(doc, dict) or not isinstance(doc.get("differences"), list):
        raise PolicylabError("differences.yaml must hold a list under 'differences'.")
    out = []
    for i, e in enumerate(doc["differences"]):
        if not isinstance(e, dict) or not e.get("tasks") or not e.get("note"):
            raise PolicylabError(f"differences.yaml entry {i} needs 'tasks' and 'note'.")
        algos = e.get("algos", "*")
        out.append(_Entry(frozenset(e["tasks"]), None if algos == "*" else frozenset(algos),
                          Difference(str(e.get("kind", "task")), " ".join(str(e["note"]).split()),
                                     " ".join(str(e.get("evidence", "")).split())),
                          tuple(sorted((e.get("fixed_by") or {}).items()))))
    return tuple(out)


@cache
def task_differences() -> tuple[_Entry, ...]:
    """The entries of ``differences.yaml`` (read once)."""
    text = resources.files("policylab.bench").joinpath("differences.yaml").read_text("utf-8")
    return _parse(yaml.safe_load(text))


def protocol_difference(algo: str, configs: list[dict[str, Any]]) -> Difference | None:
    """The protocol difference of a cell whose runs have these configs, or None when they ran
    the paper's protocol (or the column does not depend on the budget)."""
    if algo in BUDGET_FREE or not configs:
        return None
    protocols = sorted({str(c.get("protocol", "paper")) for c in configs})
    if protocols == ["paper"]:
        return None
    steps = sorted({int(c["options"]["total_timesteps"]) for c in configs
                    if isinstance(c.get("options"), dict) and "total_timesteps" in c["options"]})
    budget = f" ({', '.join(f'{s:,}' for s in steps)} env steps per run)" if steps else ""
    return Difference("protocol", f"run at the {', '.join(protocols)} protocol{budget}, not the "
                      "paper's: the paper's metric averages over all of training, so a smaller "
                      "budget lowers it")


def explain(task: str, algo: str, configs: list[dict[str, Any]],
            entries: tuple[_Entry, ...] | None = None) -> Difference | None:
    """The named difference for the cell (task, algo) whose runs have ``configs``: a task
    difference from ``differences.yaml`` first, else the protocol's, else None."""
    from policylab.envs.options import split_options

    for e in task_differences() if entries is None else entries:
        if task in e.tasks and (e.algos is None or algo in e.algos):
            if e.fixed_by and configs and all(
                    split_options(str(c.get("env", task)))[1].get(k) == v
                    for c in configs for k, v in e.fixed_by):
                continue  # these runs ran the variant that removes the difference
            return e.diff
    return protocol_difference(algo, configs)
