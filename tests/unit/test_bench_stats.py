"""policylab.bench.stats and paper: against SciPy, brute-force loops and exact enumeration."""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from policylab.bench import paper
from policylab.bench import stats as st
from policylab.bench.store import IterRecord, paper_metric, pooled_metric

# ----------------------------------------------------------------------------- paper.py


def test_table1_shape_and_a_few_cells() -> None:
    assert len(paper.TABLE1) == 28
    assert paper.ALGOS == ("random", "reinforce", "tnpg", "rwr", "reps", "trpo", "cem",
                           "cmaes", "ddpg")
    assert [r.label for r in paper.TABLE1[:3]] == [
        "Cart-Pole Balancing", "Inverted Pendulum*", "Mountain Car"]
    assert paper.cell("rllab/CartPoleBalancing-v0", "trpo") == paper.PaperCell(4869.8, 37.6, 5)
    assert paper.cell("rllab/CartPoleSwingUp-v0", "random") == paper.PaperCell(-153.4, 0.2, 5)
    assert paper.cell("rllab/AcrobotSwingUp-v0", "ddpg") == paper.PaperCell(-223.6, 5.8, 5)
    assert paper.cell("rllab/HalfCheetah-v0", "ddpg") == paper.PaperCell(2148.6, 702.7, 5)
    assert paper.cell("rllab/Humanoid-v0", "cmaes") is None
    assert paper.row("rllab/Humanoid-v0").missing == {"cmaes": "N/A"}
    assert paper.cell("rllab/AcrobotSwingUp-SI-v0", "cmaes") == paper.PaperCell(-245.0, 5.5, 5)
    for r in paper.TABLE1:
        if r.category == "partially-observable":
            assert r.cells["ddpg"] is None and r.missing["ddpg"] == "–"
    assert sum(r.tuned for r in paper.TABLE1) == 10  # two per category
    assert paper.normalization("rllab/SwimmerMaze-v0") is None  # every entry 0.0
    assert paper.normalization("rllab/CartPoleSwingUp-NO-v0") is None  # signs in doubt
    assert sum(r.sign_doubtful for r in paper.TABLE1) == 4
    assert paper.normalization("rllab/MountainCar-v0") == (-415.4, -61.7)


def _reference_table() -> list[list[str]] | None:
    here = Path(__file__).resolve()
    for parent in here.parents:
        ref = parent / "shared" / "reference" / "duan2016.md"
        if ref.is_file():
            text = ref.read_text()
            start = text.index("## Table 1")
            return [[c.strip() for c in line.strip().strip("|").split("|")]
                    for line in text[start:].splitlines()
                    if line.startswith("| ") and "±" in line]
    return None


def test_table1_matches_the_reference_transcription() -> None:
    """Every entry against the transcription in the project's reference notes, where present."""
    rows = _reference_table()
    if rows is None:
        pytest.skip("the reference notes (shared/reference/duan2016.md) are not checked out")
    assert len(rows) == len(paper.TABLE1)
    for ref, ours in zip(rows, paper.TABLE1):
        assert ref[0].removesuffix(" (swing-up)") == ours.label
        for algo, entry in itertools.zip_longest(paper.ALGOS, ref[1:], fillvalue="–"):
            c = ours.cells[algo]
            if entry in ("N/A", "–"):
                assert c is None and ours.missing[algo] == entry
                continue
            m, s = (float(v.replace("−", "-")) for v in re.split(r"\s*±\s*", entry))
            assert c is not None and (c.mean, c.std, c.n) == (m, s, 5), (ours.label, algo)


# ----------------------------------------------------------------------------- per cell


def test_paper_metric_is_the_average_over_iterations_of_their_average_returns() -> None:
    rng = np.random.default_rng(3)
    episodes = [rng.normal(100, 30, size=k) for k in (1, 4, 2, 7)]  # iterations
    its = [IterRecord(i, 1000 * (i + 1), float(e.sum()), len(e), float(e.mean()), 0.0)
           for i, e in enumerate(episodes)]
    metric = paper_metric(its)
    # rllab's AverageReturn per iteration, averaged over the iterations (Table 1's caption)
    brute = np.mean([np.mean(e) for e in episodes])
    assert metric == pytest.approx(brute, rel=1e-12)
    pooled = sum(float(r) for e in episodes for r in e) / sum(len(e) for e in episodes)
    assert pooled_metric(its) == pytest.approx(pooled, rel=1e-12)
    assert abs(metric - pooled) > 1e-3  # not the pooled mean
    assert math.isnan(paper_metric([IterRecord(0, 10, 0.0, 0, math.nan, 0.0)]))


def test_cell_stats_uses_ddof_1_and_drops_missing_runs() -> None:
    c = st.cell_stats([1.0, 2.0, 4.0, np.nan])
    assert c.n == 3 and c.mean == pytest.approx(7 / 3)
    assert c.std == pytest.approx(math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2
                                             + (4 - 7 / 3) ** 2) / 2))
    one = st.cell_stats([5.0])
    assert one.n == 1 and one.mean == 5.0 and math.isnan(one.std)


ROW = {
    "a": [10.0, 11.0, 12.0, 10.5, 11.5],    # best
    "b": [9.0, 12.5, 10.0, 11.8, 8.9],      # overlaps a: not significantly different
    "c": [5.0, 5.5, 6.0, 5.2, 5.9],         # far below
    "d": [10.9, 11.1],                      # n = 2, close
}


def test_welch_bold_set_matches_scipy() -> None:
    res = st.bold_from_samples(ROW)
    assert res.best == "a"
    for k in ("b", "c", "d"):
        want = sps.ttest_ind(ROW[k], ROW["a"], equal_var=False).pvalue
        assert res.p_vs_best[k] == pytest.approx(want, rel=1e-12)
    expected = {k for k in ROW if k == "a"
                or sps.ttest_ind(ROW[k], ROW["a"], equal_var=False).pvalue >= 0.05}
    assert res.bold == expected == {"a", "b", "d"}
    # the same rule from summary statistics gives the same set
    cells = {k: st.cell_stats(v) for k, v in ROW.items()}
    from_stats = st.bold_from_stats(cells)
    assert from_stats.bold == res.bold
    for k in ROW:
        assert from_stats.p_vs_best[k] == pytest.approx(res.p_vs_best[k], rel=1e-9)


@pytest.mark.filterwarnings("ignore:Precision loss:RuntimeWarning")  # SciPy, on a constant
def test_welch_zero_variance_and_tiny_cells() -> None:
    assert st.welch_p([3.0, 3.0, 3.0], [3.0, 3.0]) == 1.0     # equal constants
    assert st.welch_p([3.0, 3.0, 3.0], [2.0, 2.0]) == 0.0     # different constants
    one_const = st.welch_p([3.0, 3.0, 3.0], [2.0, 4.0, 3.5])  # one side varies: SciPy's answer
    assert one_const == pytest.approx(
        sps.ttest_ind([3.0, 3.0, 3.0], [2.0, 4.0, 3.5], equal_var=False).pvalue)
    assert math.isnan(st.welch_p([1.0], [1.0, 2.0]))          # n < 2: untestable
    res = st.bold_from_samples({"x": [7.0, 7.0, 7.0], "y": [7.0, 7.0], "z": [6.0, 6.0],
                                "w": [6.9]})
    assert res.best == "x" and res.bold == {"x", "y"}  # w is untestable, z certainly worse
    # the paper's Cart-Pole row through ttest_ind_from_stats
    row = paper.row("rllab/CartPoleBalancing-v0")
    cells = {k: st.CellStats(c.mean, c.std, c.n) for k, c in row.cells.items()}
    b = st.bold_from_stats(cells)
    assert b.best == "trpo"
    for k, c in cells.items():
        want = sps.ttest_ind_from_stats(c.mean, c.std, 5, 4869.8, 37.6, 5,
                                        equal_var=False).pvalue
        assert (k in b.bold) == (k == "trpo" or want >= 0.05)
    assert b.bold == {"trpo", "rwr", "tnpg"}  # TNPG: 3986.4 ± 748.9, too wide to separate


def test_inside_band_and_kendall() -> None:
    assert st.inside_band(4869.8 + 2 * 37.6, 4869.8, 37.6)
    assert not st.inside_band(4869.8 + 2 * 37.7 + 0.2, 4869.8, 37.6)
    assert st.inside_band(77.2, 77.1, 0.0) and not st.inside_band(77.3, 77.1, 0.0)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=7), rng.normal(size=7)
    conc = sum(np.sign(x[i] - x[j]) * np.sign(y[i] - y[j])
               for i in range(7) for j in range(i + 1, 7))
    tau, p = st.kendall_tau(x, y)
    assert tau == pytest.approx(conc / 21) and 0 <= p <= 1
    assert st.kendall_tau([1, 2, 3], [10, 20, 30])[0] == pytest.approx(1.0)
    assert st.kendall_tau([1, 2, 3], [3, 2, 1])[0] == pytest.approx(-1.0)
    assert math.isnan(st.kendall_tau([0, 0, 0], [1, 2, 3])[0])


# ----------------------------------------------------------------------------- aggregates


def _brute_iqm(values: list[float]) -> float:
    v = sorted(values)
    k = len(v) // 4
    kept = v[k:len(v) - k]
    return sum(kept) / len(kept)


@pytest.mark.parametrize("n", [1, 3, 4, 5, 8, 11, 13])
def test_iqm_against_sort_and_cut(n: int) -> None:
    rng = np.random.default_rng(n)
    s = rng.normal(size=(n, 1))
    assert st.iqm(s) == pytest.approx(_brute_iqm(list(s.ravel())), rel=1e-12)
    s2 = np.concatenate([s, np.full((n, 1), np.nan)], axis=1)
    assert st.iqm(s2) == pytest.approx(_brute_iqm(list(s.ravel())), rel=1e-12)


def _exact_quantiles(columns: list[list[float]], fn, qs: list[float]) -> list[float]:
    """Exact bootstrap distribution of fn over every stratified resample (each task's runs
    drawn with replacement independently; all index tuples equally likely)."""
    per_task = [list(itertools.product(c, repeat=len(c))) for c in columns]
    values = sorted(fn([x for part in combo for x in part])
                    for combo in itertools.product(*per_task))
    return [values[min(int(q * len(values)), len(values) - 1)] for q in qs]


def test_stratified_bootstrap_interval_matches_exact_enumeration() -> None:
    # two tasks on very different scales: a pooled (unstratified) bootstrap would mix them
    scores = np.array([[0.0, 10.0], [1.0, 13.0], [3.0, 11.0]])
    agg = st.aggregate(scores, np.random.default_rng(0), n_resamples=20000)
    assert agg["iqm"].value == pytest.approx(_brute_iqm(list(scores.ravel())))
    cols = [list(scores[:, 0]), list(scores[:, 1])]
    lo_band = _exact_quantiles(cols, _brute_iqm, [0.015, 0.035])
    hi_band = _exact_quantiles(cols, _brute_iqm, [0.965, 0.985])
    assert lo_band[0] <= agg["iqm"].lo <= lo_band[1]
    assert hi_band[0] <= agg["iqm"].hi <= hi_band[1]
    mean_lo = _exact_quantiles(cols, lambda v: sum(v) / len(v), [0.015, 0.035])
    assert mean_lo[0] <= agg["mean"].lo <= mean_lo[1]
    # the same Generator seed gives the same interval
    again = st.aggregate(scores, np.random.default_rng(0), n_resamples=20000)
    assert again["iqm"] == agg["iqm"]


def test_single_run_tasks_enter_the_bootstrap_as_constants() -> None:
    scores = np.array([[0.0, 5.0], [2.0, np.nan], [4.0, np.nan]])
    agg = st.aggregate(scores, np.random.default_rng(1), n_resamples=20000)
    cols = [[0.0, 2.0, 4.0], [5.0]]
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    lo = _exact_quantiles(cols, mean, [0.015, 0.035])
    hi = _exact_quantiles(cols, mean, [0.965, 0.985])
    assert lo[0] <= agg["mean"].lo <= lo[1] and hi[0] <= agg["mean"].hi <= hi[1]
    only_one = st.aggregate(np.array([[1.0, 3.0]]), np.random.default_rng(0))
    assert only_one["mean"] == st.Interval(2.0, 2.0, 2.0)


def test_probability_of_improvement_against_a_loop() -> None:
    rng = np.random.default_rng(5)
    x = rng.normal(0.3, 1, size=(4, 3))
    y = rng.normal(0.0, 1, size=(5, 3))
    x[0, 1] = np.nan
    y[:, 2] = np.nan  # task 2: y has no runs, so it is left out
    y[1, 0] = x[2, 0]  # a tie counts one half
    brute = []
    for t in range(2):
        xs = [v for v in x[:, t] if np.isfinite(v)]
        ys = [v for v in y[:, t] if np.isfinite(v)]
        s = sum(1.0 if a > b else 0.5 if a == b else 0.0 for a in xs for b in ys)
        brute.append(s / (len(xs) * len(ys)))
    assert st.probability_of_improvement(x, y) == pytest.approx(np.mean(brute), rel=1e-12)
    assert st.probability_of_improvement(x, x) == pytest.approx(0.5)
    iv = st.probability_of_improvement_ci(x, y, np.random.default_rng(0), n_resamples=500)
    assert iv.lo <= iv.value <= iv.hi and 0 <= iv.lo and iv.hi <= 1 and iv.hi > iv.lo


def test_performance_profile_against_a_loop() -> None:
    s = np.array([[0.1, 0.9], [0.5, np.nan], [0.7, 1.2]])
    taus = np.array([0.0, 0.5, 1.0])
    brute = []
    for tau in taus:
        fr = []
        for t in range(2):
            col = [v for v in s[:, t] if np.isfinite(v)]
            fr.append(sum(v > tau for v in col) / len(col))
        brute.append(np.mean(fr))
    np.testing.assert_allclose(st.performance_profile(s, taus), brute, rtol=1e-12)
    lo, hi = st.performance_profile_ci(s, taus, np.random.default_rng(0), n_resamples=400)
    assert lo.shape == hi.shape == (3,)
    assert np.all(lo <= np.asarray(brute) + 1e-12) and np.all(np.asarray(brute) <= hi + 1e-12)
    assert lo[0] == hi[0] == 1.0  # every run beats τ = 0 in every resample
