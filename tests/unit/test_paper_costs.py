"""benchmarks/paper_costs.py: --write rewrites only speeds.yaml's paper block, atomically, and
keeps every other entry and comment; the exclusive timers split nested calls."""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location("paper_costs",
                                                  ROOT / "benchmarks" / "paper_costs.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["paper_costs"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_write_speeds_replaces_the_paper_block_only(tmp_path):
    pc = _module()
    path = tmp_path / "speeds.yaml"
    shutil.copy(ROOT / "policylab" / "bench" / "speeds.yaml", path)
    before = yaml.safe_load(path.read_text())
    text_before = path.read_text()
    rows = [pc.Row("rllab/CartPoleBalancing-v0", "reps", steps=1000, cpu=0.5),
            pc.Row("rllab/MountainCar-v0", "cem", steps=3000, cpu=1.0)]
    pc.write_speeds(rows, path)
    after = yaml.safe_load(path.read_text())
    assert after["steps_per_second"]["paper"]["reps"]["rllab/CartPoleBalancing-v0"] == 2000
    assert after["steps_per_second"]["paper"]["cem"]["rllab/MountainCar-v0"] == 3000
    # the other paper entries, the quick block and the env speeds are untouched
    for algo, tasks in before["steps_per_second"]["paper"].items():
        for task, v in tasks.items():
            if (algo, task) not in {(r.algo, r.task) for r in rows}:
                assert after["steps_per_second"]["paper"][algo][task] == v
    assert after["steps_per_second"]["quick"] == before["steps_per_second"]["quick"]
    assert after["env_steps_per_second"] == before["env_steps_per_second"]
    tail = text_before[text_before.index("\n# Env steps per CPU second"):]
    assert path.read_text().endswith(tail)  # comments below the block kept verbatim
    assert not path.with_suffix(".yaml.tmp").exists()


def test_split_counts_nested_parts_once(monkeypatch):
    pc = _module()
    clock = [0.0]  # a fake CPU clock that the timed functions advance

    class Owner:
        @staticmethod
        def outer():
            clock[0] += 2.0
            Owner.inner()
            clock[0] += 1.0

        @staticmethod
        def inner():
            clock[0] += 3.0

    monkeypatch.setattr(pc.time, "process_time", lambda: clock[0])
    split = pc.Split()
    split.wrap(Owner, "outer", "sampling")
    split.wrap(Owner, "inner", "env")
    Owner.outer()
    Owner.inner()
    split.uninstall()
    assert split.total["env"] == 6.0
    assert split.total["sampling"] == 3.0  # its own time, the env call inside excluded
    assert not getattr(Owner.outer, "_split_wrapped", False)  # restored
