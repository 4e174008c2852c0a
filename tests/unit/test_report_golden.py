"""The report's numbers do not move: ``summary.json`` and ``table1.md`` of two small stores
(one store; two compared, the paper's rows without runs left out) byte for byte against files
recorded before the report became a package (``tests/unit/data/report/``).

A change that means to alter the report's numbers or table regenerates them on purpose, and the
diff of the recorded files is then part of the review:

    .venv/bin/python tests/unit/test_report_golden.py
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from policylab.bench import report
from policylab.bench.store import IterRecord, Store

DATA = Path(__file__).parent / "data" / "report"
CP, MC, ACRO = "rllab/CartPoleBalancing-v0", "rllab/MountainCar-v0", "rllab/AcrobotSwingUp-v0"
QUICK = {"protocol": "quick", "options": {"total_timesteps": 62500}}
# (task, algo) → (per-seed metric, None: the seed failed; extra config)
RUNS: dict[tuple[str, str], tuple[list[float | None], dict[str, Any]]] = {
    (CP, "random"): ([77.0, 77.2, 77.1], {}),
    (CP, "trpo"): ([4900.0, 4910.0, 4890.0], {}),
    (CP, "reinforce"): ([4895.0, 4905.0, 4880.0], {}),
    (CP, "cem"): ([1000.0, 1010.0, 990.0], QUICK),        # outside the band, explained
    (CP, "cmaes"): ([2400.0, 2500.0, None], {}),           # one failed seed
    (CP, "ddpg"): ([None, None, None], {}),                # every seed failed
    (MC, "random"): ([-415.0, -415.5, -415.2], {}),
    (MC, "trpo"): ([-62.0, -61.0, -63.0], {}),
    (MC, "cem"): ([-200.0, -201.0, -199.0], {}),           # outside, nothing explains it
    (ACRO, "random"): ([-1297.0, -1290.0, -1300.0], {}),   # a task difference
    (ACRO, "trpo"): ([-330.0, -300.0, -310.0], {}),
}
ERROR = ("Traceback (most recent call last):\n  ...\nFloatingPointError: NaN in <the critic's> "
         "loss & \"its\" gradient")


def _iterations(value: float, k: int = 6) -> list[IterRecord]:
    d = np.linspace(-1.0, 1.0, k) * (abs(value) * 0.1 + 1.0)
    return [IterRecord(i, 1000 * (i + 1), float(2 * (value + d[i])), 2, float(value + d[i]),
                       0.1 * i) for i in range(k)]


def make_store(path: Path, shift: float = 0.0) -> Path:
    s = Store.create(path)
    try:
        for (task, algo), (values, extra) in RUNS.items():
            for seed, v in enumerate(values):
                rid = s.add_run("golden", task, algo, seed, {"algo": algo, **extra})
                s.mark_running(rid, host="host-a")
                if v is None:
                    s.record_failure(rid, ERROR)
                else:
                    s.record_result(rid, steps=6000, wall_time=1.0,
                                    iterations=_iterations(v + shift),
                                    versions={"policylab": "0.1.0"}, git_commit="0123456789ab")
        s.add_run("golden", MC, "reps", 0, {"algo": "reps"})  # pending
        rid = s.add_run("golden", MC, "reinforce", 0, {"algo": "reinforce"})
        s.record_result(rid, iterations=[IterRecord(0, 1000, 0.0, 0, float("nan"), 0.1)])
    finally:
        s.close()
    return path


def write(case: str, where: Path) -> Path:
    """The report of ``case`` (``one`` or ``compare``) written under ``where``, the stores named
    by relative paths so that no machine path enters the files."""
    old = Path.cwd()
    os.chdir(where)
    try:
        make_store(Path("v1.db"))
        stores = ["v1.db"]
        if case == "compare":
            make_store(Path("v2.db"), shift=150.0)
            stores.append("v2.db")
        report.write_report(stores, Path("out"), n_resamples=200,
                            skip_empty_rows=case == "compare")
    finally:
        os.chdir(old)
    return where / "out"


def _first_difference(a: Any, b: Any, path: str = "") -> str:
    if type(a) is not type(b):
        return f"{path or '/'}: {a!r} != {b!r}"
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}/{k}: only in one"
            d = _first_difference(a[k], b[k], f"{path}/{k}")
            if d:
                return d
        return ""
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} items != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path}/{i}")
            if d:
                return d
        return ""
    return "" if a == b else f"{path}: {a!r} != {b!r}"


@pytest.fixture(scope="module", params=["one", "compare"])
def written(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[str, Path]:
    return request.param, write(request.param, tmp_path_factory.mktemp(request.param))


def test_summary_and_table_are_the_recorded_bytes(written: tuple[str, Path]) -> None:
    case, out = written
    got = (out / "summary.json").read_bytes()
    want = (DATA / case / "summary.json").read_bytes()
    if got != want:
        where = _first_difference(json.loads(got), json.loads(want))
        pytest.fail(f"summary.json differs from the recorded one at {where or 'formatting'}")
    assert (out / "table1.md").read_text() == (DATA / case / "table1.md").read_text()


def test_the_page_escapes_what_the_store_holds(written: tuple[str, Path]) -> None:
    """The template's autoescaping: an error text with markup in it shows as text."""
    _, out = written
    page = (out / "index.html").read_text()
    assert "<the critic" not in page and "&lt;the critic&#39;s&gt; loss &amp; &#34;its&#34;" in page
    assert "<style>" in page and "{{" not in page and "{%" not in page


if __name__ == "__main__":  # regenerate the recorded files (on purpose)
    import tempfile

    for name in ("one", "compare"):
        with tempfile.TemporaryDirectory() as d:
            out = write(name, Path(d))
            (DATA / name).mkdir(parents=True, exist_ok=True)
            for f in ("summary.json", "table1.md"):
                (DATA / name / f).write_bytes((out / f).read_bytes())
        print(f"wrote {DATA / name}", file=sys.stderr)
