"""`policylab bench --dry-run` says where each row's speed comes from."""

from __future__ import annotations

from types import SimpleNamespace

from policylab.bench.cli_bench import _speed_source
from policylab.cli import main


def test_each_estimate_names_its_source():
    speeds = {("paper", "trpo", "A"): 1000.0, ("env:paper", "*", "A"): 4000.0,
              ("env:paper", "*", "B"): 2000.0, ("b50000", "trpo", "D"): 700.0}

    def run(task, algo="trpo"):
        return SimpleNamespace(algo=algo, task=task,
                               config={"protocol": "paper", "batch_size": 50000})

    assert _speed_source(speeds, run("A")) == (1000.0, "speeds.yaml")
    assert _speed_source(speeds, run("B"))[1] == "env-scaled"
    assert _speed_source(speeds, run("C")) == (1000.0, "other task")
    assert _speed_source(speeds, run("D")) == (700.0, "store")
    sps, source = _speed_source(speeds, run("A", algo="reps"))
    assert source == "?" and sps != sps  # NaN: nothing measured


def test_dry_run_prints_the_source_column_and_the_workers_total(tmp_path, capsys):
    rc = main(["bench", "--tasks", "rllab/CartPoleBalancing-v0", "--algos", "trpo,cmaes",
               "--protocol", "paper", "--seeds", "0-1", "--workers", "2",
               "--store", str(tmp_path / "r.db"), "--dry-run"])
    out = capsys.readouterr().out
    assert rc == 0
    rows = [line.split() for line in out.splitlines() if "CartPoleBalancing" in line]
    assert {r[1]: r[-1] for r in rows}["trpo"] == "speeds.yaml"
    assert "source" in out and "on 2 workers" in out
