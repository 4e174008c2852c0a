"""The results store from the command line: one true sentence (exit != 0) for a store path that
cannot be one, a damaged store left untouched, and one driver per store (a second live driver
refused, a SIGKILLed driver's runs recovered by the next)."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from policylab.bench.store import Store
from policylab.cli import main

QUICK = Path(__file__).resolve().parents[2] / "benchmarks/results/duan2016/quick.db"
RUN = ["--tasks", "CartPole-v1", "--algos", "random", "--protocol", "quick", "--iterations", "1",
       "--seeds", "0-0", "--no-progress"]

PROTOCOL = """
description: test protocol (tiny budgets, a checkpoint every iteration)
eval_episodes: {value: 2, source: test}
checkpoint_every: {value: 1, source: test}
categories:
  classic:
    batch_size: {value: 256, source: test}
    iterations: {value: 6, source: test}
    horizon: {value: null, source: test}
    discount: {value: 0.99, source: test}
    presets: {}
algorithms:
  reinforce:
    kind: batch
    options:
      hidden: {value: [16], source: test}
  random: {kind: batch}
"""


def _one_sentence(capsys, rc: int, *needles: str) -> str:
    err = capsys.readouterr().err
    assert rc != 0, err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_a_path_where_no_file_can_be_created(tmp_path, capsys):
    rc = main(["bench", *RUN, "--store", "/proc/nope.db"])
    _one_sentence(capsys, rc, "cannot create a results store at '/proc/nope.db'",
                  "does not take new files", "directory you can write")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    rc = main(["bench", *RUN, "--store", str(a_file / "r.db")])
    _one_sentence(capsys, rc, "cannot create a results store", "is not a directory")
    assert a_file.read_text() == "x"
    for args in (["report", "/proc/nope.db", "--out", str(tmp_path / "rep")],
                 ["bench", "--status", "/proc/nope.db"],
                 ["bench", "--export", "/proc/nope.db", "--out", str(tmp_path / "o.csv")]):
        err = _one_sentence(capsys, main(args), "no results store at '/proc/nope.db'",
                            "does not exist")
        assert "to create one" not in err  # bench could not create one there either


@pytest.mark.parametrize("how", ["run", "dry-run", "status", "export", "report"])
def test_a_directory_is_named_as_one(tmp_path, capsys, how):
    d = tmp_path / "results"
    d.mkdir()
    args = {"run": ["bench", *RUN, "--store", str(d)],
            "dry-run": ["bench", *RUN, "--store", str(d), "--dry-run"],
            "status": ["bench", "--status", str(d)],
            "export": ["bench", "--export", str(d), "--out", str(tmp_path / "o.csv")],
            "report": ["report", str(d), "--out", str(tmp_path / "rep")]}[how]
    err = _one_sentence(capsys, main(args), f"'{d}' is a directory, not a results store file",
                        str(d / "results.db"))
    assert "does not exist" not in err
    assert list(d.iterdir()) == []


@pytest.mark.parametrize("how", ["run", "dry-run", "status", "export", "report"])
def test_a_truncated_store_is_damaged_and_left_as_it_is(tmp_path, capsys, how):
    half = tmp_path / "half.db"
    shutil.copyfile(QUICK, half)
    os.truncate(half, half.stat().st_size // 2)
    before = _digest(half)
    args = {"run": ["bench", *RUN, "--store", str(half)],
            "dry-run": ["bench", *RUN, "--store", str(half), "--dry-run"],
            "status": ["bench", "--status", str(half)],
            "export": ["bench", "--export", str(half), "--out", str(tmp_path / "o.csv")],
            "report": ["report", str(half), "--out", str(tmp_path / "rep")]}[how]
    err = _one_sentence(capsys, main(args), "is a damaged policylab results store",
                        "cut short", "left as it is")
    assert "not a policylab results store" not in err
    assert _digest(half) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["half.db"]  # no -wal, no report


def test_a_store_corrupt_inside_is_damaged(tmp_path, capsys):
    bad = tmp_path / "bad.db"
    shutil.copyfile(QUICK, bad)
    size = bad.stat().st_size
    with open(bad, "r+b") as f:  # garbage over a stretch of b-tree pages, the size unchanged
        f.seek(size // 2)
        f.write(b"\xa5" * 200_000)
    before = _digest(bad)
    rc = main(["bench", "--status", str(bad)])
    _one_sentence(capsys, rc, "is a damaged policylab results store", "SQLite")
    assert _digest(bad) == before


def test_a_foreign_and_an_empty_file(tmp_path, capsys):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"\x00garbage" * 64)
    _one_sentence(capsys, main(["report", str(junk)]), "not a policylab results store")
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE runs (x)")
    con.commit()
    con.close()
    _one_sentence(capsys, main(["bench", "--status", str(other)]),
                  "an SQLite database but not a policylab results store")
    empty = tmp_path / "empty.db"  # a new store can be made in an empty file
    empty.touch()
    with Store.create(empty) as st:
        assert st.sweeps() == []


# ---------------------------------------------------------------------------- two drivers
def _driver(tmp_path: Path, store: Path) -> subprocess.Popen:
    proto = tmp_path / "tiny.yaml"
    proto.write_text(PROTOCOL)
    cmd = [sys.executable, "-m", "policylab", "bench", "--tasks", "CartPole-v1", "--algos",
           "random,reinforce", "--seeds", "0-1", "--protocol", str(proto), "--store", str(store),
           "--workers", "1", "--no-progress"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})


def _rows(store: Path, sql: str) -> list[tuple]:
    try:
        con = sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute(sql).fetchall()
        finally:
            con.close()
    except sqlite3.Error:
        return []


def _wait(proc: subprocess.Popen, cond, timeout: float = 120.0) -> None:
    t0 = time.time()
    while not cond():
        assert proc.poll() is None, proc.communicate()
        assert time.time() - t0 < timeout, "the first driver never got that far"
        time.sleep(0.05)


def _second(tmp_path: Path, store: Path) -> list[str]:
    return ["bench", "--tasks", "CartPole-v1", "--algos", "random,reinforce", "--seeds", "0-1",
            "--protocol", str(tmp_path / "tiny.yaml"), "--store", str(store), "--workers", "1",
            "--no-progress"]


def test_a_second_driver_is_refused_while_the_first_lives_and_recovers_after_a_sigkill(
        tmp_path, capsys):
    store = tmp_path / "s.db"
    first = _driver(tmp_path, store)
    try:
        # while the first driver is alive (a run under way): refused, nothing changed
        _wait(first, lambda: _rows(store, "SELECT pid FROM driver")
              and _rows(store, "SELECT 1 FROM runs WHERE status = 'running'"))
        rc = main(_second(tmp_path, store))
        _one_sentence(capsys, rc, f"is in use by another driver, pid {first.pid} on host",
                      "driving since", "pass another --store")
        assert all(a <= 1 for (a,) in _rows(store, "SELECT attempts FROM runs"))
        assert _rows(store, "SELECT pid FROM driver") == [(first.pid,)]
        # SIGKILL it: its lease stays behind, and the next driver takes it over at once
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    running = _rows(store, "SELECT id FROM runs WHERE status = 'running'")
    assert running and _rows(store, "SELECT pid FROM driver") == [(first.pid,)]
    rc = main(_second(tmp_path, store))
    err = capsys.readouterr().err
    assert rc == 0, err
    assert (f"re-queued {len(running)} run(s) that a stopped driver (pid {first.pid} on host"
            in err), err
    rows = _rows(store, "SELECT id, status, attempts FROM runs")
    assert [s for _, s, _ in rows] == ["done"] * 4
    assert all(a == (2 if (i,) in running else 1) for i, _, a in rows), rows
    assert _rows(store, "SELECT * FROM driver") == []  # released at the end
