"""`policylab bench`: a sweep killed with SIGKILL (twice) resumes to the same results, failures
are recorded while the rest finish, retries, the metric, and one sentence for bad input."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from policylab.bench import runner
from policylab.bench.protocol import load_protocol
from policylab.bench.store import Store
from policylab.cli import main

# checkpoint after every iteration so a kill lands mid-run; small but not instant runs
PROTOCOL = """
description: test protocol (tiny budgets, a checkpoint every iteration)
eval_episodes: {value: 2, source: test}
checkpoint_every: {value: 1, source: test}
categories:
  classic:
    batch_size: {value: 256, source: test}
    iterations: {value: 8, source: test}
    horizon: {value: null, source: test}
    discount: {value: 0.99, source: test}
    presets: {}
algorithms:
  reinforce:
    kind: batch
    options:
      hidden: {value: [16], source: test}
      baseline: {value: none, source: test}
  cem:
    kind: blackbox
    options:
      popsize: {value: 6, source: test}
      hidden: {value: [], source: test}
  random: {kind: batch}
"""


def _bench(tmp_path: Path, store: Path, *extra: str) -> list[str]:
    proto = tmp_path / "tiny.yaml"
    if not proto.exists():
        proto.write_text(PROTOCOL)
    return [sys.executable, "-m", "policylab", "bench", "--tasks", "CartPole-v1",
            "--algos", "reinforce,cem", "--seeds", "0-1", "--protocol", str(proto),
            "--store", str(store), "--workers", "2", "--no-progress", *extra]


def _results(store: Path) -> dict[tuple, tuple]:
    with Store.open(store) as st:
        out = {}
        for r in st.runs():
            its = [(i.iteration, i.timesteps, i.return_sum, i.episodes)
                   for i in st.iterations(r.id)]
            out[(r.task, r.algo, r.seed, r.config_hash)] = (r.status, r.metric, r.final_eval,
                                                            r.steps, tuple(its))
        return out


def _counts(store: Path, since: float = 0.0) -> tuple[int, int]:
    """(done runs, runs started after ``since`` that are running and have a checkpoint written
    in this attempt), read without the Store class."""
    if not store.exists():
        return 0, 0
    try:
        con = sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5)
        rows = con.execute("SELECT id, status, started FROM runs").fetchall()
        con.close()
    except sqlite3.Error:
        return 0, 0
    done = sum(s == "done" for _, s, _ in rows)
    runs_dir = store.with_name(store.name + ".runs")
    mid = 0
    for run_id, status, started in rows:
        if status != "running" or (started or 0) < since:
            continue
        for d in runs_dir.glob(f"{run_id:05d}-*"):
            ck = d / "checkpoint" / "manifest.json"
            if ck.is_file() and ck.stat().st_mtime > started:
                mid += 1
    return done, mid


def _kill_when(cmd: list[str], ready, timeout: float = 90.0) -> int:
    """Start the driver, SIGKILL it once ``ready()`` holds; returns its exit status."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    t0 = time.time()
    while proc.poll() is None and time.time() - t0 < timeout:
        if ready():
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.05)
    proc.wait(timeout=60)
    return proc.returncode


def test_sigkill_twice_resumes_to_the_uninterrupted_results(tmp_path):
    ref, killed = tmp_path / "ref.db", tmp_path / "killed.db"
    # kill 1: as soon as a run is mid-way (it has a checkpoint but is not done)
    rc1 = _kill_when(_bench(tmp_path, killed), lambda: _counts(killed)[1] >= 1)
    # kill 2: the same again, once the relaunched driver has a run mid-way
    t = time.time()
    rc2 = _kill_when(_bench(tmp_path, killed), lambda: _counts(killed, t)[1] >= 1)
    assert rc1 == -signal.SIGKILL and rc2 == -signal.SIGKILL
    # then Ctrl-C mid-run (a KeyboardInterrupt in this process while it drives the sweep, from
    # a timer signal rather than a thread so the workers still fork): a clean stop, the runs
    # under way back to pending
    t0 = time.time()

    def tick(signum, frame):
        if _counts(killed, t0)[1] >= 1 or time.time() - t0 > 90:
            signal.setitimer(signal.ITIMER_REAL, 0)
            raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, tick)
    signal.setitimer(signal.ITIMER_REAL, 0.05, 0.05)
    try:
        rc = main(_bench(tmp_path, killed)[3:])
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert rc == 130
    with Store.open(killed) as st:
        assert st.counts()["running"] == 0
    # the rest in this process (no interpreter start-up): finish the killed sweep, run the
    # reference sweep uninterrupted
    assert main(_bench(tmp_path, killed)[3:]) == 0
    assert main(_bench(tmp_path, ref)[3:]) == 0
    a, b = _results(ref), _results(killed)
    assert len(a) == 4 and a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k], k
        assert a[k][0] == "done" and len(a[k][4]) >= 2
    with Store.open(killed) as st:
        runs = st.runs()
        assert len(runs) == 4  # no duplicate runs ...
        assert max(r.attempts for r in runs) >= 2  # ... and some run was resumed after a kill
        for r in runs:  # ... and no duplicate iterations
            its = [i.iteration for i in st.iterations(r.id)]
            assert its == list(range(1, len(its) + 1))


def _plan(tmp_path, tasks=("CartPole-v1",), algos=("reinforce",), seeds=(0,)):
    (tmp_path / "tiny.yaml").write_text(PROTOCOL)
    proto = load_protocol(str(tmp_path / "tiny.yaml"))
    plan, _ = runner.plan_runs(list(tasks), list(algos), list(seeds), proto, iterations=3)
    return plan


def test_failing_run_is_recorded_and_retried_while_the_rest_finish(tmp_path):
    plan = _plan(tmp_path, algos=("reinforce", "random"), seeds=(0,))
    bad_cfg = json.loads(json.dumps(plan[0].config))
    bad_cfg["env"] = "NoSuchTask-v9"  # fails inside the worker, not at planning time
    bad = runner.PlannedRun("NoSuchTask-v9", "reinforce", 0, bad_cfg)
    store = Store.create(tmp_path / "r.db")
    res = runner.run_sweep(store, "s", [bad, *plan], workers=2, retries=1)
    assert (res.done, res.failed) == (2, 1)
    recs = {(r.task, r.algo, r.seed): r for r in store.runs("s")}
    failed = recs[("NoSuchTask-v9", "reinforce", 0)]
    assert failed.status == "failed" and failed.attempts == 2  # 1 + retries
    assert "NoSuchTask-v9" in failed.error
    assert all(r.status == "done" and r.metric is not None
               for k, r in recs.items() if k[0] != "NoSuchTask-v9")
    # the same command again: done runs skipped, the failed one has used its attempts
    res = runner.run_sweep(store, "s", [bad, *plan], workers=1, retries=1)
    assert (res.done, res.failed, res.skipped) == (0, 0, 3)
    # more retries allowed: it is attempted again (and fails again)
    res = runner.run_sweep(store, "s", [bad], workers=1, retries=2)
    assert res.failed == 1 and store.run(failed.id).attempts == 3
    store.close()


def test_metric_is_sum_over_all_episodes_of_all_iterations(tmp_path):
    (plan_run,) = _plan(tmp_path, algos=("random",))
    out = runner.execute_run(plan_run.config, 0, tmp_path / "run")
    assert out["ok"], out.get("error")
    import csv

    with open(tmp_path / "run" / "progress.csv") as f:
        rows = list(csv.DictReader(f))
    n = [int(r["episodes"]) for r in rows]
    sums = [float(r["episode_return_mean"]) * k for r, k in zip(rows, n) if k]
    its = runner.result_iterations(out)
    assert [i.episodes for i in its] == n
    assert sum(i.return_sum for i in its) == pytest.approx(sum(sums), rel=1e-5)
    store = Store.create(tmp_path / "m.db")
    rid = store.add_run("s", plan_run.task, "random", 0, plan_run.config)
    store.record_result(rid, final_eval=out["final_eval"], steps=out["steps"],
                        wall_time=out["wall_time"], iterations=its)
    means = [float(r["episode_return_mean"]) for r, k in zip(rows, n) if k]
    assert store.run(rid).metric == pytest.approx(sum(means) / len(means), rel=1e-5)
    assert store.run(rid).metric_pooled == pytest.approx(sum(sums) / sum(n), rel=1e-5)
    assert out["steps"] == plan_run.steps
    store.close()


@pytest.mark.parametrize("args,needle", [
    (["--suite", "nosuch"], "unknown suite 'nosuch'"),
    (["--suite", "classic", "--algos", "trpo,nosuch"], "unknown algorithm 'nosuch'"),
    (["--tasks", "NoSuchTask-v0"], "unknown task 'NoSuchTask-v0'"),
    (["--suite", "classic", "--seeds", "4-0"], "seed range '4-0' is empty"),
    (["--suite", "classic", "--protocol", "nosuch"], "unknown protocol 'nosuch'"),
    (["--suite", "classic", "--tasks", "Pendulum-v1,Hopper-v5"], "not in the classic suite"),
])
def test_bad_input_one_sentence(tmp_path, capsys, args, needle):
    rc = main(["bench", *args, "--store", str(tmp_path / "r.db"), "--dry-run"])
    err = capsys.readouterr().err
    assert rc != 0 and needle in err, err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err


def test_task_variant_on_the_command_line_plans(tmp_path, capsys):
    """An id with task options (``ID?key=value``) is checked by its registered base id and
    planned as its own row, its options in the run's env id."""
    store = tmp_path / "r.db"
    acro = "rllab/AcrobotSwingUp-v0?max_torque=50.0"
    rc = main(["bench", "--tasks", acro, "--algos", "trpo", "--seeds", "0-1",
               "--protocol", "paper", "--store", str(store), "--dry-run"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert acro in out and "total: 2 runs (2 to run)" in out
    plan = load_protocol("paper").run_config(acro, "basic", "trpo")
    assert plan["env"] == acro  # given options win over the protocol's max_torque=3.0


def test_dry_run_with_a_grid_plans_the_tuning_stage(tmp_path, capsys):
    """--grid runs every setting on the starred tasks first; the plan counts those runs too."""
    grid = tmp_path / "grid.yaml"
    grid.write_text("reinforce:\n  learning_rate: [0.001, 0.01]\n")
    rc = main(["bench", "--suite", "basic", "--algos", "reinforce", "--grid", str(grid),
               "--protocol", "paper", "--store", str(tmp_path / "r.db"), "--dry-run"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    # 2 settings x 2 starred tasks x 5 seeds, then the 5 tasks x 5 seeds with the choice
    assert "stage: sweep 'basic-paper:tune' (20 runs" in out
    assert "stage: sweep 'basic-paper' (25 runs" in out and "total: 45 runs (45 to run)" in out


def _tiny_two_seeds(tmp_path: Path, algo: str) -> tuple[Path, list[str]]:
    """(store, the bench arguments) of 2 seeds x 2 iterations of ``algo`` on CartPole-v1."""
    (tmp_path / "tiny.yaml").write_text(PROTOCOL)
    store = tmp_path / "r.db"
    return store, ["bench", "--tasks", "CartPole-v1", "--algos", algo, "--seeds", "0-1",
                   "--protocol", str(tmp_path / "tiny.yaml"), "--store", str(store),
                   "--workers", "1", "--iterations", "2", "--no-progress"]


def test_rerun_starts_finished_runs_over_with_the_same_numbers(tmp_path, capsys):
    store, base = _tiny_two_seeds(tmp_path, "reinforce")
    assert main(base) == 0
    before = _results(store)
    capsys.readouterr()
    assert main([*base, "--rerun", "--dry-run"]) == 0
    assert "(2 to run)" in capsys.readouterr().out
    with Store.open(store) as st:
        ended = {r.id: r.ended for r in st.runs()}
    assert main([*base, "--rerun"]) == 0
    out, err = capsys.readouterr()
    assert "starting 2 run(s) over (--rerun)" in err and "2 finished now" in out
    assert _results(store) == before  # deterministic runs: the same numbers again
    with Store.open(store) as st:
        for r in st.runs():
            assert r.attempts == 1 and r.ended > ended[r.id]
    assert main(base) == 0 and "0 finished now, 2 skipped" in capsys.readouterr().out


def test_bad_grid_key_and_bad_stores(tmp_path, capsys):
    grid = tmp_path / "grid.yaml"
    grid.write_text("trpo:\n  max_kll: [0.01, 0.1]\n")
    rc = main(["bench", "--suite", "classic", "--algos", "trpo", "--grid", str(grid),
               "--store", str(tmp_path / "r.db"), "--dry-run"])
    err = capsys.readouterr().err
    assert rc != 0 and "unknown option 'max_kll' for trpo" in err and err.count("\n") == 1
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"\x00garbage" * 64)
    foreign = tmp_path / "foreign.db"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE runs (x)")
    con.commit()
    con.close()
    for path, needle in [(junk, "not a policylab results store"),
                         (foreign, "not a policylab results store"),
                         (tmp_path / "missing.db", "does not exist")]:
        for flag in ("--status", "--export"):
            rc = main(["bench", flag, str(path), "--out", str(tmp_path / "o.csv")])
            err = capsys.readouterr().err
            assert rc != 0 and needle in err and err.count("\n") == 1, err


def test_dry_run_status_and_export(tmp_path, capsys):
    store, base = _tiny_two_seeds(tmp_path, "random")
    assert main([*base, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "total: 2 runs (2 to run), 1,024 env steps" in out and not store.exists()
    assert main(base) == 0
    assert "2 done, 0 failed" in capsys.readouterr().out
    assert main([*base, "--dry-run"]) == 0
    assert "(0 to run)" in capsys.readouterr().out
    assert main(["bench", "--status", str(store)]) == 0
    out = capsys.readouterr().out
    assert "done 2" in out and "CartPole-v1" in out
    assert main(["bench", "--export", str(store), "--out", str(tmp_path / "runs.csv")]) == 0
    runs = (tmp_path / "runs.csv").read_text().splitlines()
    its = (tmp_path / "runs.iterations.csv").read_text().splitlines()
    assert len(runs) == 3 and len(its) == 1 + 2 * 2


def test_help_lists_every_flag(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    out = capsys.readouterr().out
    for flag in ("--suite", "--algos", "--seeds", "--protocol", "--store", "--workers",
                 "--backend", "--ray-address", "--tasks", "--iterations", "--batch-size",
                 "--config", "--grid", "--status", "--export", "--out", "--dry-run",
                 "--retries", "--sweep"):
        assert flag in out


def test_dead_local_worker_is_replaced(tmp_path):
    (slow,) = _plan(tmp_path, algos=("reinforce",))
    slow.config["options"]["total_timesteps"] = 10 ** 7  # runs until killed
    (quick,) = _plan(tmp_path, algos=("random",))
    pool = runner.LocalBackend(1)
    try:
        pool.submit(1, slow.config, 0, tmp_path / "slow")
        t0 = time.time()
        while not (tmp_path / "slow" / "worker.pid").is_file() and time.time() - t0 < 30:
            time.sleep(0.02)
        os.kill(int((tmp_path / "slow" / "worker.pid").read_text()), signal.SIGKILL)
        got = []
        while not got and time.time() - t0 < 30:
            got = pool.wait(0.2)
        assert got[0][0] == 1 and not got[0][1]["ok"] and "worker process died" in got[0][1][
            "error"]
        pool.submit(2, quick.config, 0, tmp_path / "quick")  # a fresh worker takes it
        got = []
        while not got and time.time() - t0 < 60:
            got = pool.wait(0.2)
        assert got[0][0] == 2 and got[0][1]["ok"]
    finally:
        pool.shutdown()


def test_ray_missing_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(Exception, match=r"pip install policylab\[ray\]"):
        runner.make_backend("ray", 1)


def test_tuning_grid_on_starred_tasks_chooses_and_applies(tmp_path, capsys):
    (tmp_path / "tiny.yaml").write_text(PROTOCOL)
    (tmp_path / "grid.yaml").write_text("random:\n  num_steps: [64, 128]\n")
    store = tmp_path / "r.db"
    rc = main(["bench", "--suite", "classic", "--tasks", "CartPole-v1,Pendulum-v1,Acrobot-v1",
               "--algos", "random", "--seeds", "0-1", "--protocol", str(tmp_path / "tiny.yaml"),
               "--iterations", "2", "--grid", str(tmp_path / "grid.yaml"), "--store", str(store),
               "--workers", "2", "--no-progress", "--sweep", "t"])
    out, err = capsys.readouterr()
    assert rc == 0, out
    # the chosen setting's tuning runs are the main sweep's runs on the starred tasks: copied
    assert "reused 4 finished run(s) of other sweeps" in err
    with Store.open(store) as st:
        tune_runs = st.runs("t:tune")
        # 2 settings x the 2 starred tasks (CartPole-v1, Pendulum-v1) x 2 seeds, all done
        assert len(tune_runs) == 8 and {r.task for r in tune_runs} == {"CartPole-v1",
                                                                       "Pendulum-v1"}
        assert all(r.status == "done" for r in tune_runs)
        (choice,) = st.choices("t").items()
        assert choice[0] == ("classic", "random") and choice[1]["num_steps"] in (64, 128)
        main_runs = st.runs("t")
        assert len(main_runs) == 6  # 3 tasks x 2 seeds with the chosen setting
        assert {r.config["options"]["num_steps"] for r in main_runs} == {choice[1]["num_steps"]}
        chosen = {(r.task, r.seed): r for r in tune_runs
                  if r.config["options"]["num_steps"] == choice[1]["num_steps"]}
        copied = [r for r in main_runs if (r.task, r.seed) in chosen]
        assert len(copied) == 4 and all(r.status == "done" for r in main_runs)
        for r in copied:
            donor = chosen[(r.task, r.seed)]
            assert r.metric == donor.metric and r.final_eval == donor.final_eval
            assert [(i.iteration, i.return_sum) for i in st.iterations(r.id)] == [
                (i.iteration, i.return_sum) for i in st.iterations(donor.id)]
    assert f"tuned random on classic: {{\"num_steps\": {choice[1]['num_steps']}}}" in out


def test_sweep_config_file_grids_options(tmp_path, capsys):
    (tmp_path / "tiny.yaml").write_text(PROTOCOL)
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(f"sweep: mine\ntasks: [CartPole-v1, Pendulum-v1]\nalgos: [random, cem]\n"
                     f"seeds: 0-2\nprotocol: {tmp_path / 'tiny.yaml'}\niterations: 2\n"
                     "options:\n  random: {num_steps: [64, 128]}\n  all: {normalize_obs: false}\n")
    assert main(["bench", "--config", str(sweep), "--store", str(tmp_path / "r.db"),
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    # 2 tasks x (random: 2 settings + cem: 1) x 3 seeds
    assert "sweep 'mine'" in out and "total: 18 runs" in out
    sweep.write_text("tasks: [CartPole-v1]\nalgo: [random]\n")
    assert main(["bench", "--config", str(sweep), "--store", str(tmp_path / "r.db"),
                 "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "unknown keys ['algo']" in err and err.count("\n") == 1


def test_dry_run_estimates_an_unlisted_task_from_its_env_speed():
    """An algorithm listed on task A only: on task B it costs its own time per step (A's time
    less A's env time) plus B's env time; a listed task keeps its own figure."""
    from types import SimpleNamespace

    from policylab.bench.cli_bench import _speed_for

    speeds = {("paper", "trpo", "A"): 1000.0, ("env:paper", "*", "A"): 4000.0,
              ("env:paper", "*", "B"): 2000.0}

    def run(task):
        return SimpleNamespace(algo="trpo", task=task,
                               config={"protocol": "paper", "batch_size": 50000})

    assert _speed_for(speeds, run("A")) == 1000.0
    own = 1 / 1000 - 1 / 4000
    assert _speed_for(speeds, run("B")) == pytest.approx(1 / (own + 1 / 2000))
    assert _speed_for(speeds, run("C")) == 1000.0  # no env figure: the slowest listed task


def test_a_variant_run_directory_is_a_plain_file_name(tmp_path):
    d = runner.run_dir_for(tmp_path / "r.db", 7, "rllab/AcrobotSwingUp-v0?max_torque=3.0&x=1",
                           "trpo", 2)
    assert d == tmp_path / "r.db.runs" / "00007-trpo-rllab_AcrobotSwingUp-v0_max_torque_3.0_x_1-s2"
    assert runner.run_dir_for(tmp_path / "r.db", 1, "rllab/CartPoleBalancing-v0", "tnpg",
                              0).name == "00001-tnpg-rllab_CartPoleBalancing-v0-s0"
