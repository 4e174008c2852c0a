"""The bench results store: schema, read/write API, foreign files, the paper's metric."""

from __future__ import annotations

import math
import sqlite3
import subprocess
import sys

import pytest

from policylab.bench.store import IterRecord, Store, config_hash, paper_metric, pooled_metric
from policylab.errors import PolicylabError


def _iters(rows):
    return [IterRecord(i + 1, t, s, n, s / n if n else math.nan, 0.1 * (i + 1))
            for i, (t, s, n) in enumerate(rows)]


def test_round_trip_and_idempotent_add(tmp_path):
    path = tmp_path / "r.db"
    with Store.create(path) as st:
        a = st.add_run("s1", "CartPole-v1", "trpo", 0, {"num_steps": 10, "hidden": (8, 8)})
        b = st.add_run("s1", "CartPole-v1", "trpo", 1, {"num_steps": 10, "hidden": (8, 8)})
        # the same key (tuple and list spell the same config) is the same row
        assert st.add_run("s1", "CartPole-v1", "trpo", 0, {"hidden": [8, 8], "num_steps": 10}) == a
        st.mark_running(a)
        st.record_result(a, final_eval=12.5, steps=40, wall_time=2.0,
                         iterations=_iters([(20, 30.0, 3), (40, 10.0, 1)]),
                         versions={"policylab": "0.1.0"}, git_commit="abc")
        st.mark_running(b)
        st.record_failure(b, "ValueError: boom")
    with Store.open(path) as st:
        assert st.sweeps() == ["s1"]
        ra, rb = st.runs("s1")
        assert (ra.status, ra.attempts, ra.steps, ra.git_commit) == ("done", 1, 40, "abc")
        # the mean of the iterations' averages (10 and 10); the pooled mean is beside it
        assert ra.metric == pytest.approx((30.0 / 3 + 10.0 / 1) / 2)
        assert ra.metric_pooled == pytest.approx(40.0 / 4)
        assert ra.config == {"hidden": [8, 8], "num_steps": 10}
        assert ra.versions == {"policylab": "0.1.0"}
        assert (rb.status, rb.error, rb.metric) == ("failed", "ValueError: boom", None)
        its = st.iterations(a)
        assert [(i.iteration, i.timesteps, i.episodes) for i in its] == [(1, 20, 3), (2, 40, 1)]
        assert st.counts("s1") == {"pending": 0, "running": 0, "done": 1, "failed": 1}
        # a second result replaces the iterations: no duplicate rows
        st.record_result(a, final_eval=1.0, steps=20, wall_time=1.0,
                         iterations=_iters([(20, 5.0, 1)]))
        assert len(st.iterations(a)) == 1 and st.run(a).metric == 5.0
        assert st.runs("other") == []


def test_requeue_stale_running(tmp_path):
    with Store.create(tmp_path / "r.db") as st:
        ids = [st.add_run("s", "T", "cem", s, {}) for s in range(3)]
        st.mark_running(ids[0])
        st.mark_running(ids[1])
        st.record_result(ids[1], steps=1, iterations=_iters([(1, 1.0, 1)]))
        assert st.requeue_stale("s") == 1
        assert [r.status for r in st.runs()] == ["pending", "done", "pending"]
        assert st.run(ids[0]).attempts == 1


def test_paper_metric_is_the_mean_of_the_iteration_means():
    # iteration 1 ends 4 episodes of return 10, iteration 2 one of 100, iteration 3 none
    its = _iters([(100, 40.0, 4), (200, 100.0, 1), (300, 0.0, 0)])
    assert paper_metric(its) == pytest.approx((10.0 + 100.0) / 2)  # iteration 3 has no average
    assert pooled_metric(its) == pytest.approx(140.0 / 5)
    assert math.isnan(paper_metric([])) and math.isnan(pooled_metric([]))


def test_a_store_written_with_the_pooled_metric_reads_the_paper_metric(tmp_path):
    """Stores committed before the metric changed hold the pooled mean in `metric`; readers
    recompute both from the iterations, so no run needs rerunning."""
    path = tmp_path / "old.db"
    with Store.create(path) as st:
        rid = st.add_run("s", "T", "trpo", 0, {})
        st.record_result(rid, metric=28.0, iterations=_iters([(100, 40.0, 4), (200, 100.0, 1)]))
        lone = st.add_run("s", "T", "trpo", 1, {})
        st.record_result(lone, metric=7.0)  # no iterations: the column's value stands
    with Store.open(path) as st:
        r = st.run(rid)
        assert (r.metric, r.metric_pooled) == (pytest.approx(55.0), pytest.approx(28.0))
        assert [x.metric for x in st.runs("s")] == [pytest.approx(55.0), 7.0]


def test_foreign_missing_and_other_version_files(tmp_path):
    with pytest.raises(PolicylabError, match="does not exist"):
        Store.open(tmp_path / "nope.db")
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite at all" * 100)
    with pytest.raises(PolicylabError, match="not a policylab results store"):
        Store.open(junk)
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    with pytest.raises(PolicylabError, match="not a policylab results store"):
        Store.open(other)
    old = tmp_path / "old.db"
    Store.create(old).close()
    con = sqlite3.connect(old)
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()
    with pytest.raises(PolicylabError, match="schema version 99"):
        Store.open(old)


def test_config_hash_stable_across_processes():
    cfg = {"b": 1.5, "a": [64, 64], "env": "CartPole-v1", "nested": {"y": None, "x": True}}
    code = ("from policylab.bench.store import config_hash; "
            "print(config_hash({'nested': {'x': True, 'y': None}, 'env': 'CartPole-v1', "
            "'a': (64, 64), 'b': 1.5}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={"PYTHONHASHSEED": "123", "PATH": ""}).stdout.strip()
    assert out == config_hash(cfg)
    assert config_hash({**cfg, "b": 1.25}) != config_hash(cfg)


def test_speed_options_do_not_make_another_run(tmp_path):
    """A run stored before TRPO had ``fvp`` is the run a newer plan (with it) asks for."""
    old = {"algo": "trpo", "options": {"max_kl": 0.01}}
    new = {"algo": "trpo", "options": {"max_kl": 0.01, "fvp": "auto"}}
    assert config_hash(old) == config_hash(new)
    assert config_hash({"algo": "trpo", "options": {"max_kl": 0.02, "fvp": "auto"}}) != \
        config_hash(old)
    cem = {"algo": "cem", "options": {"popsize": 10}}
    assert config_hash({**cem, "options": {"popsize": 10, "num_workers": 2}}) == config_hash(cem)
    ppo = {"algo": "ppo", "options": {"n": 1}}  # PPO's Ray workers change its numbers
    assert config_hash({**ppo, "options": {"n": 1, "num_workers": 2}}) != config_hash(ppo)
    with Store.create(tmp_path / "s.db") as st:
        a = st.add_run("s", "T", "trpo", 0, old)
        assert st.add_run("s", "T", "trpo", 0, new) == a
        # a row whose stored hash came from an older rule is still found by its config
        st._conn.execute("UPDATE runs SET config_hash = 'stale' WHERE id = ?", (a,))
        st._conn.commit()
        assert st.add_run("s", "T", "trpo", 0, new) == a


def test_options_at_their_default_do_not_make_another_run():
    """A run stored before an option was added (defaulting to the old behaviour) is the run a
    newer plan that spells the default out asks for; any other value is another run."""
    from policylab.algos.trpo import Config

    old = {"algo": "trpo", "options": {"max_kl": 0.01}}
    spelled = {"algo": "trpo", "options": {"max_kl": 0.01, "fvp_subsample": 1.0,
                                           "cg_iters": Config().cg_iters}}
    assert config_hash(spelled) == config_hash(old)
    assert config_hash({"algo": "trpo", "options": {"max_kl": 0.01, "fvp_subsample": 0.1}}) \
        != config_hash(old)
    # an unknown algorithm keeps every option
    assert config_hash({"algo": "nope", "options": {"a": 1}}) != \
        config_hash({"algo": "nope", "options": {}})


def test_tuning_choice_is_mean_minus_std_normalised_per_task():
    from policylab.bench.runner import choose_setting

    # task 1 (scale 1000s) barely prefers setting 2 to 1; task 2 (scale 1s) strongly prefers 1
    a = [[1000.0, 1019.0, 1020.0],
         [1.0, 0.9, 0.0]]
    best, score = choose_setting(a)
    assert best == 1  # raw sums would pick setting 2 (1020.0 > 1019.9)
    assert score.tolist() == pytest.approx([0.5, (0.95 + 0.9) / 2, 0.5])
    # a setting with a failed run (-inf) is never chosen
    best, _ = choose_setting([[5.0, -math.inf], [1.0, 2.0]])
    assert best == 0
