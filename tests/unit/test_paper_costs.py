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


def _search_agent(hidden: int = 4):
    from types import SimpleNamespace

    import gymnasium as gym
    import numpy as np

    from policylab.algos.cem import Config, build_policy

    cfg = Config(hidden=(hidden,))
    policy = build_policy(cfg, gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
                          gym.spaces.Discrete(2))
    return SimpleNamespace(policy=policy, env_id="CartPole-v1", env_factory=None)


def test_the_batch_floor_iterates_as_the_batch_criterion(monkeypatch):
    """rllab's batch criterion at full-length episodes: populations of 3 asked until their
    20-step episodes reach 100 steps (2 asks), the 5 members up to it told at once; the steps
    counted are the told members', the evaluated sixth member's are not."""
    import numpy as np

    from policylab.blackbox.cem import CEM
    from policylab.blackbox.params import ParamView

    pc = _module()
    agent = _search_agent()
    es = CEM(ParamView(agent.policy).get(), init_std=1.0, popsize=3, elite_frac=0.4,
             rng=np.random.default_rng(0))
    told = []
    tell = es.tell
    monkeypatch.setattr(es, "tell", lambda thetas, f: told.append(len(f)) or tell(thetas, f))
    opts = {"samples_per_iteration": 100, "fitness": "discounted", "gamma": 0.99}
    row = pc.Row("CartPole-v1", "cem")
    extra = pc._batch_floor(agent, es, opts, row, horizon=20, iterations=2)
    assert told == [5, 5, 5]  # the warm-up iteration and the two timed ones
    assert extra["asks"] == 2 and extra["members"] == 5
    assert row.steps == 2 * 5 * 20
    assert row.cpu == sum(row.parts.values()) > 0
    assert abs(extra["ask_s"] + extra["eval_s"] + extra["tell_s"] - row.cpu / 2) < 1e-9


def test_the_cma_floor_spreads_one_decomposition_over_cmas_gap():
    pc = _module()
    agent = _search_agent(hidden=8)  # 58 parameters
    opts = {"samples_per_iteration": 200, "fitness": "undiscounted", "sigma0": 1.0,
            "popsize": None, "diagonal": False, "sigma_adaptation": "csa"}
    row = pc.Row("CartPole-v1", "cmaes")
    extra = pc._cma_floor(agent, opts, row, horizon=10)
    assert extra["dim"] == 58 and extra["popsize"] == 16  # cma's 4 + 3 ln 58
    assert extra["asks"] == 2 and extra["members"] == 20  # 16 + 4 members of 10 steps
    assert 0 < extra["eigh_gap"] < 10 and extra["eigh_s"] > 0
    parts = extra["ask_s"] + extra["eval_s"] + extra["tell_s"]
    assert abs(row.cpu / extra["iterations"] - parts - extra["eigh_s"] / extra["eigh_gap"]) < 1e-9
