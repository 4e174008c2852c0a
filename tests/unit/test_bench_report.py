"""policylab.bench.report on synthetic stores: the table, the files, the page in Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from policylab.bench import paper, report
from policylab.bench import stats as st
from policylab.bench.store import IterRecord, Store
from policylab.errors import PolicylabError

CP, MC = "rllab/CartPoleBalancing-v0", "rllab/MountainCar-v0"

# per-seed values of the paper's metric: (task, algo) → values (None: the seed failed)
RUNS: dict[tuple[str, str], list[float | None]] = {
    (CP, "random"): [77.0, 77.2, 77.1],
    (CP, "trpo"): [4900.0, 4910.0, 4890.0],
    (CP, "reinforce"): [4895.0, 4905.0, 4880.0],   # overlaps TRPO: bold
    (CP, "cem"): [4000.0, 4010.0, 3990.0],         # far below, and outside the paper's ± 2 std
    (CP, "cmaes"): [2400.0, 2500.0, None],         # one failed seed
    (CP, "ddpg"): [None, None, None],              # every seed failed
    (MC, "random"): [-415.0, -415.5, -415.2],
    (MC, "trpo"): [-62.0, -61.0, -63.0],
    (MC, "cem"): [-66.0, -64.0, -67.0],
}
ERROR = "Traceback (most recent call last):\n  ...\nFloatingPointError: NaN in the critic loss"


def _iterations(value: float, k: int = 6) -> list[IterRecord]:
    """k iterations whose Σ returns / Σ episodes is ``value`` exactly, rising over time."""
    d = np.linspace(-1.0, 1.0, k) * (abs(value) * 0.1 + 1.0)
    out = []
    for i in range(k):
        eps = 2
        out.append(IterRecord(i, 1000 * (i + 1), float(eps * (value + d[i])), eps,
                              float(value + d[i]), 0.1 * i))
    return out


def make_store(path: Path, runs: dict[tuple[str, str], list[float | None]] = RUNS,
               shift: float = 0.0) -> Path:
    s = Store.create(path)
    try:
        for (task, algo), values in runs.items():
            for seed, v in enumerate(values):
                rid = s.add_run("test", task, algo, seed, {"algo": algo})
                s.mark_running(rid)
                if v is None:
                    s.record_failure(rid, ERROR)
                else:
                    s.record_result(rid, final_eval=v, steps=6000, wall_time=1.0,
                                    iterations=_iterations(v + shift), git_commit="0123456789ab")
        s.add_run("test", MC, "reps", 0, {"algo": "reps"})  # pending
        rid = s.add_run("test", MC, "reinforce", 0, {"algo": "reinforce"})
        s.record_result(rid, iterations=[IterRecord(0, 1000, 0.0, 0, float("nan"), 0.1)])
    finally:
        s.close()
    return path


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("report")
    db = make_store(d / "results.db")
    out = d / "report"
    report.write_report([db], out, n_resamples=300)
    return db, out


def _md_row(md: str, label: str) -> dict[str, str]:
    lines = md.splitlines()
    head = next(line for line in lines if line.startswith("| task |"))
    names = [c.strip() for c in head.strip("|").split(" | ")]
    row = next(line for line in lines if line.startswith(f"| {label} |"))
    return dict(zip(names, (c.strip() for c in row.strip().strip("|").split(" | "))))


def test_table_renders_bold_missing_and_failed_cells(built: tuple[Path, Path]) -> None:
    _, out = built
    md = (out / "table1.md").read_text()
    cp = _md_row(md, "Cart-Pole Balancing")
    want_bold = {a for a in ("random", "trpo", "reinforce", "cem", "cmaes")
                 if a == "trpo" or sps.ttest_ind(
                     [v for v in RUNS[(CP, a)] if v is not None], RUNS[(CP, "trpo")],
                     equal_var=False).pvalue >= 0.05}
    assert want_bold == {"trpo", "reinforce"}
    for algo in ("random", "trpo", "reinforce", "cem", "cmaes"):
        assert cp[paper.ALGO_LABELS[algo]].startswith("**") == (algo in want_bold), algo
    assert cp["TRPO"].startswith("**4900.0 ± 10.0** (**4869.8 ± 37.6**)")
    assert cp["CEM"] == "4000.0 ± 10.0 † (4815.4 ± 4.8)"          # outside the paper's band
    assert cp["RWR"] == "not run (**4861.5 ± 12.3**)"
    assert cp["DDPG"] == "failed: FloatingPointError: NaN in the critic loss (4634.4 ± 87.8)"
    assert "[n=2, 1 failed]" in cp["CMA-ES"] and cp["CMA-ES"].startswith("2450.0 ± 70.7")
    # ours: TRPO > REINFORCE > CEM > CMA-ES > Random, the paper swaps REINFORCE and CEM: τ = 8/10
    assert cp["Kendall τ"] == "0.80" and cp["bold sets agree"] == "no"  # paper: TRPO only
    mc = _md_row(md, "Mountain Car")
    assert mc["TRPO"].startswith("**−62.0 ± 1.0**") and mc["REPS"].startswith("pending")
    assert mc["REINFORCE"].startswith("failed: finished without a completed episode")
    hop = _md_row(md, "Hopper")
    assert hop["TRPO"] == "not run (**1183.3 ± 150.0**)"
    assert _md_row(md, "Full Humanoid")["CMA-ES"] == "not run (N/A)"
    assert sum(line.startswith("| ") for line in md.splitlines()) == 1 + len(paper.TABLE1)


def test_summary_holds_the_numbers_shown(built: tuple[Path, Path]) -> None:
    db, out = built
    doc = json.loads((out / "summary.json").read_text())
    assert doc["format"] == "policylab-report" and doc["stores"][0]["counts"]["done"] == 24
    rows = {r["task"]: r for r in doc["rows"]}
    assert [r["task"] for r in doc["rows"]] == [r.task for r in paper.TABLE1]
    cem = rows[CP]["cells"]["cem"]["stores"][0]
    assert cem["values"] == [4000.0, 4010.0, 3990.0] and cem["std"] == pytest.approx(10.0)
    assert cem["inside_paper_2std"] is False and not cem["bold"]
    assert cem["p_vs_paper"] == pytest.approx(sps.ttest_ind_from_stats(
        4000.0, 10.0, 3, 4815.4, 4.8, 5, equal_var=False).pvalue)
    assert cem["p_vs_best"] == pytest.approx(sps.ttest_ind(
        RUNS[(CP, "cem")], RUNS[(CP, "trpo")], equal_var=False).pvalue)
    assert rows[CP]["cells"]["ddpg"]["stores"][0]["failed"][0]["error"] == ERROR
    assert rows[CP]["cells"]["trpo"]["paper_bold"] is True
    # Cart-Pole: τ 0.8, bold sets differ; Mountain Car: same order, both bold TRPO only
    assert rows[MC]["agreement"][0]["bold_ours"] == rows[MC]["agreement"][0]["bold_paper"] \
        == ["trpo"]
    assert doc["stores"][0]["agreement"] == {"rows": 2, "bold_agree": 1,
                                             "median_tau": pytest.approx(0.9)}
    # the IQM of TRPO's normalized scores over the two tasks, by hand
    norm = []
    for task in (CP, MC):
        lo, hi = paper.normalization(task)
        norm += [(v - lo) / (hi - lo) for v in RUNS[(task, "trpo")]]
    agg = doc["aggregates"]["stores"][0]["aggregate"]["trpo"]
    assert agg["tasks"] == [CP, MC] and agg["runs"] == 6
    assert agg["iqm"]["value"] == pytest.approx(st.iqm(np.array([norm])))
    assert agg["iqm"]["lo"] <= agg["iqm"]["value"] <= agg["iqm"]["hi"]
    # same store, same seed: the same numbers
    again = out.parent / "again"
    report.write_report([db], again, n_resamples=300)
    assert (again / "summary.json").read_bytes() == (out / "summary.json").read_bytes()


def test_every_file_the_report_names_exists(built: tuple[Path, Path]) -> None:
    _, out = built
    doc = json.loads((out / "summary.json").read_text())
    assert {"index.html", "table1.md", "summary.json", "aggregate.png", "profiles.png",
            "curves/rllab/CartPoleBalancing-v0.png", "curves/rllab/MountainCar-v0.png"} \
        <= set(doc["files"])
    for name in doc["files"]:
        assert (out / name).is_file(), name
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "index.html").read_text()
    srcs = re.findall(r'<img src="([^"]+)"', page)
    assert len(srcs) == 4 and "aggregate.png" in srcs and "profiles.png" in srcs
    for src in srcs:
        assert (out / src).is_file(), src
    assert "http://" not in page and "https://" not in page  # nothing from the network
    assert not list(out.rglob(".*"))  # no temporary files left behind


def test_compare_two_stores(tmp_path: Path) -> None:
    small = {k: v for k, v in RUNS.items() if k[0] == CP and None not in v}
    a = make_store(tmp_path / "v1.db", small)
    b = make_store(tmp_path / "v2.db", small, shift=300.0)
    out = tmp_path / "cmp"
    report.write_report([a, b], out, n_resamples=200)
    md = (out / "table1.md").read_text()
    cp = _md_row(md, "Cart-Pole Balancing")
    assert cp["TRPO"].startswith("**4900.0 ± 10.0** / **5200.0 ± 10.0**")
    assert "‡" in cp["TRPO"]
    doc = json.loads((out / "summary.json").read_text())
    cell = next(r for r in doc["rows"] if r["task"] == CP)["cells"]["trpo"]
    assert cell["p_between_stores"] == pytest.approx(sps.ttest_ind(
        [4900.0, 4910.0, 4890.0], [5200.0, 5210.0, 5190.0], equal_var=False).pvalue)
    poi = doc["aggregates"]["b_over_a"]["trpo"]
    assert poi["value"] == 1.0  # every v2 run beats every v1 run
    assert [s["label"] for s in doc["stores"]] == ["v1", "v2"]


def test_store_without_finished_runs_is_one_sentence(tmp_path: Path) -> None:
    s = Store.create(tmp_path / "empty.db")
    s.add_run("x", CP, "trpo", 0, {})
    s.close()
    with pytest.raises(PolicylabError, match="holds no finished runs") as e:
        report.write_report([tmp_path / "empty.db"], tmp_path / "out")
    assert "\n" not in str(e.value)
    with pytest.raises(PolicylabError, match="no sweep 'nope'"):
        report.write_report([tmp_path / "empty.db"], tmp_path / "out", sweep="nope")


def test_rolling_mean_against_a_loop() -> None:
    y = np.array([1.0, 5.0, 2.0, 8.0, 3.0])
    want = [np.mean(y[max(0, i - 2):i + 1]) for i in range(5)]
    np.testing.assert_allclose(report.rolling_mean(y, 3), want)
    np.testing.assert_allclose(report.rolling_mean(y, 1), y)


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which(
    "google-chrome")

_CHECK = """<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var bad = imgs.filter(function (i) { return !i.complete || i.naturalWidth === 0; })
                .map(function (i) { return i.getAttribute('src'); });
  var pre = document.createElement('pre');
  pre.id = 'check';
  pre.textContent = JSON.stringify({images: imgs.length, bad: bad,
    rows: document.querySelectorAll('#table1 tbody tr').length,
    cells: document.querySelectorAll('#table1 tbody td').length,
    pageWidth: document.documentElement.scrollWidth, viewWidth: window.innerWidth});
  document.body.appendChild(pre);
});
</script>"""


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed")
def test_page_renders_in_chromium_with_every_image(built: tuple[Path, Path],
                                                   tmp_path: Path) -> None:
    _, out = built
    page = tmp_path / "page"
    shutil.copytree(out, page)
    html = (page / "index.html").read_text()
    (page / "check.html").write_text(html.replace("</body>", _CHECK + "</body>"))
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={profile}", "--window-size=1366,900",
             "--allow-file-access-from-files", "--dump-dom", (page / "check.html").as_uri()],
            capture_output=True, text=True, timeout=90)
    m = re.search(r'<pre id="check">(.*?)</pre>', proc.stdout)
    assert m, proc.stderr[-2000:]
    got = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    assert got["images"] == 4 and got["bad"] == []
    categories = len({r.category for r in paper.TABLE1})
    assert got["rows"] == len(paper.TABLE1) + categories
    assert got["cells"] == len(paper.TABLE1) * len(paper.ALGOS)
    assert got["pageWidth"] <= got["viewWidth"]  # the page fits a laptop; the table scrolls


def test_named_differences_mark_explained_cells(tmp_path: Path) -> None:
    """A cell outside the paper's band gets †k when a task difference (differences.yaml) or a
    protocol difference (a smaller budget than the paper's) accounts for it; the others keep †."""
    acro = "rllab/AcrobotSwingUp-v0"
    s = Store.create(tmp_path / "d.db")
    quick = {"protocol": "quick", "options": {"total_timesteps": 62500}}
    cells = {(acro, "random"): ([-1297.0, -1290.0, -1300.0], {}),      # a task difference
             (CP, "trpo"): ([1000.0, 1010.0, 990.0], quick),          # the protocol's
             (MC, "random"): ([-300.0, -301.0, -302.0], quick),       # random: budget-free
             (MC, "trpo"): ([-200.0, -201.0, -199.0], {})}            # paper protocol: none
    try:
        for (task, algo), (values, extra) in cells.items():
            for seed, v in enumerate(values):
                rid = s.add_run("t", task, algo, seed, {"algo": algo, **extra})
                s.mark_running(rid)
                s.record_result(rid, iterations=_iterations(v))
    finally:
        s.close()
    out = tmp_path / "r"
    report.write_report([tmp_path / "d.db"], out, n_resamples=200)
    md = (out / "table1.md").read_text()
    assert _md_row(md, "Cart-Pole Balancing")["TRPO"].startswith("**1000.0 ± 10.0** †1 (")
    assert _md_row(md, "Mountain Car")["Random"].startswith("−301.0 ± 1.0 † (")
    assert _md_row(md, "Mountain Car")["TRPO"].startswith("**−200.0 ± 1.0** † (")
    assert _md_row(md, "Acrobot")["Random"].startswith("**−1295.7 ± 5.1** †2 (")
    assert "4 cells lie outside the paper's mean ± 2 std; 2 of them have a named difference:" in md
    notes = [line for line in md.splitlines() if line[:3] in ("1. ", "2. ")]
    assert notes[0].startswith("1. (protocol) run at the quick protocol (62,500 env steps")
    assert notes[1].startswith("2. (task) The paper's random acrobot")
    page = (out / "index.html").read_text()
    assert page.count('class="out expl"') == 2 and 'id="diff2"' in page
    doc = json.loads((out / "summary.json").read_text())
    row = next(r for r in doc["rows"] if r["task"] == CP)
    assert row["cells"]["trpo"]["stores"][0]["explained"]["kind"] == "protocol"
    mc = next(r for r in doc["rows"] if r["task"] == MC)
    assert mc["cells"]["random"]["stores"][0]["explained"] is None


def test_differences_data_and_bad_file() -> None:
    from policylab.bench import differences as dif

    entries = dif.task_differences()
    assert entries and all(e.diff.note and e.diff.evidence for e in entries)
    known = {r.task for r in paper.TABLE1}
    assert all(t in known for e in entries for t in e.tasks)  # ids the table has
    assert dif.explain(MC, "trpo", [{"protocol": "paper"}]) is None
    assert dif.explain(MC, "random", [{"protocol": "quick"}]) is None
    with pytest.raises(PolicylabError, match="needs 'tasks' and 'note'"):
        dif._parse({"differences": [{"tasks": [CP]}]})


def test_a_difference_the_run_s_task_variant_removes_does_not_explain_it() -> None:
    """The reset entry explains Random on rllab's released cart-pole (the quick protocol) but not
    runs of the consistent reset (the paper protocol's variant)."""
    from policylab.bench import differences as dif

    cp = "rllab/CartPoleBalancing-v0"
    released = [{"protocol": "quick", "env": cp}]
    variant = [{"protocol": "paper", "env": cp + "?reset_mode=consistent"}]
    assert "reset" in dif.explain(cp, "random", released).note
    assert dif.explain(cp, "random", variant) is None
    acro = "rllab/AcrobotSwingUp-v0"
    assert dif.explain(acro, "random", [{"protocol": "paper", "env": acro + "?max_torque=3.0"}]) \
        is None
    assert dif.explain(acro, "random", [{"protocol": "paper", "env": acro + "?max_torque=50.0"}])


def test_tuning_sweep_stays_out_of_the_table_and_its_choice_is_shown(tmp_path: Path) -> None:
    """A tuning sweep's other settings would pool into the table's cells: the table holds the
    main sweep only, and the choice is reported with every setting's mean − std and score."""
    db = tmp_path / "r.db"
    s = Store.create(db)
    try:
        cfg = {"algo": "reinforce", "lr": 0.01}
        for seed, v in enumerate([4800.0, 4810.0, 4790.0]):
            rid = s.add_run("main", CP, "reinforce", seed, cfg)
            s.record_result(rid, final_eval=v, iterations=_iterations(v))
            for lr, w in ((0.01, v), (0.001, 100.0 + seed)):  # the tuning sweep's two settings
                rid = s.add_run("main:tune", CP, "reinforce", seed, {**cfg, "lr": lr})
                s.record_result(rid, final_eval=w, iterations=_iterations(w))
        s.record_choice("main", "basic", "reinforce", {"learning_rate": 0.01}, 1.0,
                        {"tasks": [CP], "settings": [{"learning_rate": 0.001},
                                                     {"learning_rate": 0.01}],
                         "mean_minus_std": [[100.2, 4791.8]]})
    finally:
        s.close()
    out = tmp_path / "rep"
    report.write_report([db], out, n_resamples=300)
    md = (out / "table1.md").read_text()
    row = _md_row(md, "Cart-Pole Balancing")
    assert row["REINFORCE"].startswith("**4800.0 ± 10.0**") and "configs" not in row["REINFORCE"]
    assert "## Tuning" in md and "learning\\_rate = 0.01, chosen on Cart-Pole Balancing" in md
    assert "| learning\\_rate = 0.001 | 100.2 | 0.00 |" in md
    assert "| learning\\_rate = 0.01 | 4791.8 | 1.00 |" in md
    doc = json.loads((out / "summary.json").read_text())
    (choice,) = doc["stores"][0]["tuning"]
    assert choice["options"] == {"learning_rate": 0.01} and choice["scores"] == [0.0, 1.0]
    assert doc["stores"][0]["sweeps"] == ["main"]
    html = (out / "index.html").read_text()
    assert 'id="tuning"' in html and "learning_rate = 0.001" in html


def test_a_task_variant_row_follows_its_task_and_is_compared_with_the_paper(tmp_path: Path
                                                                          ) -> None:
    variant = CP + "?reset_mode=rllab"
    db = make_store(tmp_path / "r.db", {(CP, "trpo"): [4880.0, 4890.0, 4870.0],
                                        (CP, "random"): [77.0, 77.2, 77.1],
                                        (variant, "trpo"): [4700.0, 4710.0, 4690.0]})
    out = tmp_path / "rep"
    report.write_report([db], out, n_resamples=300)
    md = (out / "table1.md").read_text()
    labels = [ln.split(" | ")[0].lstrip("| ") for ln in md.splitlines() if ln.startswith("| ")]
    i = labels.index("Cart-Pole Balancing")
    assert labels[i + 1] == "Cart-Pole Balancing [reset\\_mode=rllab]"
    row = _md_row(md, "Cart-Pole Balancing [reset\\_mode=rllab]")
    # compared with the paper's TRPO cell (4869.8 ± 37.6): 4700 lies outside ± 2 std
    assert row["TRPO"].startswith("**4700.0 ± 10.0** †") and "(**4869.8 ± 37.6**)" in row["TRPO"]
    assert row["Kendall τ"] == "" and row["bold sets agree"] == ""  # no ranking of its own
    doc = json.loads((out / "summary.json").read_text())
    assert "reset_mode" not in json.dumps(doc["aggregates"])  # scores count the paper's rows
