"""``table1.md``: our cell, the paper's in parentheses, the row's agreement at the right, the
named differences under the table."""

from __future__ import annotations

from collections.abc import Sequence

from policylab.bench import paper
from policylab.bench import stats as st
from policylab.bench.report.model import Cell, Row, StoreData
from policylab.bench.report.text import Notes, cell_notes, ms, num, short, tuning_table


def md_escape(text: str) -> str:
    """Text that Markdown shows as written inside a table cell."""
    return (text.replace("|", "\\|").replace("*", "\\*").replace("_", "\\_")
            .replace("<", "&lt;"))


def _ours(c: Cell, notes: Notes) -> str:
    if c.stats is None:
        if c.status == "failed":
            return f"failed: {md_escape(short(c.error))}"
        return c.status  # running, pending or not run
    text = ms(c.stats.mean, c.stats.std)
    if c.bold:
        text = f"**{text}**"
    extra = cell_notes(c)
    if extra:
        text += " [" + ", ".join(extra) + "]"
    if c.inside_paper is False:
        text += " †" if c.explained is None else f" †{notes.ref(c.explained)}"
    return text


def _paper(row: Row, algo: str) -> str:
    pc = row.paper.cells.get(algo) if row.paper else None
    if pc is None:
        if row.paper and algo in row.paper.missing:
            return row.paper.missing[algo]
        return ""
    text = ms(pc.mean, pc.std)
    return f"**{text}**" if algo in row.paper_bold else text


def _notes(notes: Notes, rows: Sequence[Row]) -> list[str]:
    outside, explained = notes.counts(rows)
    lines = [f"{outside} cell{'s' if outside != 1 else ''} lie outside the paper's mean ± 2 "
             f"std; {explained} of them have a named difference"
             + (":" if notes.order else ".")]
    if notes.order:
        lines.append("")
    for k, d in enumerate(notes.order, 1):
        evidence = f" Evidence: {d.evidence}" if d.evidence else ""
        lines.append(f"{k}. ({d.kind}) {md_escape(d.note.rstrip('.'))}."
                     f"{md_escape(evidence)}")
    return lines


def table_markdown(rows: Sequence[Row], algos: Sequence[str], stores: Sequence[StoreData]
                   ) -> str:
    """``table1.md``: our cell, the paper's in parentheses, per-row agreement at the right, the
    named differences under the table."""
    compare = len(stores) == 2
    notes = Notes.of(rows, algos)
    head = ["task"] + [paper.ALGO_LABELS.get(a, a) for a in algos]
    head += [f"τ {s.label}" for s in stores] if compare else ["Kendall τ", "bold sets agree"]
    lines = ["# Table 1, side by side with Duan et al. (2016)", ""]
    if compare:
        lines += [f"Stores: A = `{stores[0].path}`, B = `{stores[1].path}`. Each cell: A / B "
                  "(paper); ‡ where A and B differ by Welch's test, p < 0.05.", ""]
    else:
        lines += [f"Store: `{stores[0].path}`, up to {stores[0].seeds_per_cell} seeds per "
                  "cell (the paper: 5). Each cell: ours (paper).", ""]
    lines += ["Mean ± std over seeds (ddof 1) of the mean over training iterations of each "
              "iteration's average return. **Bold**: the row's best and every algorithm not "
              "significantly different from it (Welch's t-test, p < 0.05), applied to our runs "
              "and, from its mean, std and n = 5, to the paper's. † ours lies outside the "
              "paper's mean ± 2 std; †k: and the named difference k below accounts for it. "
              "[n=k] fewer seeds than the store's other cells. "
              "(?) some of the paper's signs in this row are lost.", ""]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for row in rows:
        label = md_escape(row.label) + (" (?)" if row.paper and row.paper.sign_doubtful else "")
        out = [label]
        for a in algos:
            ours = " / ".join(_ours(cells[a], notes) for cells in row.cells)
            if compare and a in row.p_between and row.p_between[a] < st.ALPHA:
                ours += " ‡"
            p = _paper(row, a)
            out.append(f"{ours} ({p})" if p else ours)
        if compare:
            out += [num(ag.tau, 2) for ag in row.agreement] or ["", ""]
        elif row.agreement:
            ag = row.agreement[0]
            out += [num(ag.tau, 2),
                    {True: "yes", False: "no", None: "–"}[ag.bold_agree]]
        else:
            out += ["", ""]
        lines.append("| " + " | ".join(out) + " |")
    lines += ["", *_notes(notes, rows)]
    choices = [c for s in stores for c in s.tuning]
    if choices:
        lines += ["", "## Tuning", "", "The paper's protocol: every setting of the grid on the "
                  "starred tasks, scored per task by mean − std of the metric over the seeds, "
                  "min-max normalised over the settings and averaged; the best setting runs "
                  "every task of the group above (`policylab bench --grid`)."]
        for c in choices:
            caption, head, body = tuning_table(c)
            lines += ["", md_escape(caption) + ":", "", "| " + " | ".join(head) + " |",
                      "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(md_escape(x) for x in r) + " |" for r in body]
    return "\n".join(lines) + "\n"
