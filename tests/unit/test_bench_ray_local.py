"""The Ray backend starting a local Ray of its own (no --ray-address): its workers have the
runs' imports preloaded before their first task, the sweep gives the local pool's numbers, and
its shutdown leaves none of the processes it started behind."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from policylab.bench import runner
from policylab.bench.protocol import load_protocol
from policylab.bench.store import Store

ray = pytest.importorskip("ray")

PROTOCOL = """
description: test protocol
eval_episodes: {value: 2, source: test}
checkpoint_every: {value: 2, source: test}
categories:
  classic:
    batch_size: {value: 256, source: test}
    iterations: {value: 3, source: test}
    horizon: {value: null, source: test}
    discount: {value: 0.99, source: test}
    presets: {}
algorithms:
  reinforce:
    kind: batch
    options:
      hidden: {value: [16], source: test}
"""


def _descendants() -> set[int]:
    parent: dict[int, int] = {}
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                stat = Path(f"/proc/{p}/stat").read_text()
                parent[int(p)] = int(stat[stat.rindex(")") + 2:].split()[1])
            except (OSError, ValueError):
                pass
    mine, frontier = set(), {os.getpid()}
    while frontier:
        frontier = {c for c, pp in parent.items() if pp in frontier} - mine
        mine |= frontier
    return {p for p in mine if Path(f"/proc/{p}").exists()
            and "Z" not in Path(f"/proc/{p}/stat").read_text().split(") ")[1][:1]}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_own_local_ray_preloads_matches_local_and_cleans_up(tmp_path, monkeypatch):
    if ray.is_initialized():
        pytest.skip("another test module's Ray is still up")
    (tmp_path / "p.yaml").write_text(PROTOCOL)
    plan, _ = runner.plan_runs(["CartPole-v1"], ["reinforce"], [0, 1],
                               load_protocol(str(tmp_path / "p.yaml")))
    with Store.create(tmp_path / "local.db") as st:
        assert runner.run_sweep(st, "s", plan, backend="local", workers=2).done == 2
        ref = {(r.seed,): (r.final_eval, [(i.timesteps, i.return_sum, i.episodes)
                                          for i in st.iterations(r.id)]) for r in st.runs()}
    before = _descendants()
    pool = runner.RayBackend(2)
    try:
        assert pool.timings["start"] > 0 and pool.slots == 2
        def preloaded(names: list[str]) -> list[str]:  # defined here: pickled by value
            import sys

            return [m for m in names if m in sys.modules]  # before this task imported any

        probe = ray.remote(num_cpus=1)(preloaded)
        names = list(runner.RayBackend.PRELOAD)
        assert ray.get([probe.remote(names), probe.remote(names)]) == [names] * 2
        started = _descendants() - before
        assert started, "the local Ray started no process"
    except BaseException:
        pool.shutdown()
        raise
    monkeypatch.setattr(runner, "make_backend", lambda *a, **kw: pool)
    with Store.create(tmp_path / "ray.db") as st:
        assert runner.run_sweep(st, "s", plan, backend="ray", workers=2).done == 2
        got = {(r.seed,): (r.final_eval, [(i.timesteps, i.return_sum, i.episodes)
                                          for i in st.iterations(r.id)]) for r in st.runs()}
    assert got == ref
    assert not ray.is_initialized() and "shutdown" in pool.timings
    assert not (started & _descendants()), "processes of the local Ray outlived its shutdown"
