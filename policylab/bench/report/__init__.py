"""``policylab report``: a results store side by side with Table 1 of Duan et al. (2016).

:func:`write_report` reads one store (or two, to compare versions) and writes into ``out/``:

- ``table1.md``: rows = tasks in the paper's order, columns = algorithms; each cell our
  mean ± std over seeds (bold by the paper's Welch rule), the paper's value beside it, ``†`` where
  ours lies outside the paper's mean ± 2 std, and what is missing (not run, failed: error);
- ``index.html``: one self-contained page (inline CSS, no network; the PNGs lie beside it);
- ``curves/<task>.png``: the per-iteration average return over timesteps, mean ± std over
  seeds, rolling mean with the raw values faint behind;
- ``aggregate.png`` (IQM and mean with stratified-bootstrap intervals) and ``profiles.png``
  (performance profiles), on scores normalized per task by the paper's Random and best;
- ``summary.json``: every number shown, NaN written as ``null``.

The package, in the order the data flows:

- :mod:`.model`: the stores read once, the table model (rows of cells with every number);
- :mod:`.scores`: normalized scores and the aggregates across tasks (statistics use);
- :mod:`.figures`: the PNGs; :mod:`.markdown`: ``table1.md``; :mod:`.summary`: ``summary.json``;
- :mod:`.page`: ``index.html`` from the Jinja2 template ``templates/index.html.j2``
  (autoescaping on), with :mod:`.text` the number formats the Markdown and the page share;
- :mod:`.write`: :func:`write_report`, which runs them and writes the files atomically.

The numbers come from :mod:`policylab.bench.stats`; see ``docs/report.md`` for what each means.
"""

from policylab.bench.report.figures import aggregate_png, curve_png, profiles_png
from policylab.bench.report.markdown import table_markdown
from policylab.bench.report.model import (
    Agreement,
    Cell,
    Curve,
    Row,
    StoreData,
    build_rows,
    load_store,
    overall_agreement,
)
from policylab.bench.report.page import page_html
from policylab.bench.report.scores import aggregates, normalized_scores, profile_taus
from policylab.bench.report.summary import FORMAT, VERSION, summary
from policylab.bench.report.write import write_report
from policylab.plotting import rolling_mean

__all__ = [
    "FORMAT", "VERSION", "Agreement", "Cell", "Curve", "Row", "StoreData", "aggregate_png",
    "aggregates", "build_rows", "curve_png", "load_store", "normalized_scores",
    "overall_agreement", "page_html", "profile_taus", "profiles_png", "rolling_mean", "summary",
    "table_markdown", "write_report",
]
