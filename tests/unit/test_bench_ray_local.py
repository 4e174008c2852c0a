"""The Ray backend starting a local Ray of its own (no --ray-address): a lean head without the
autoscaler monitor, the log monitor and the dashboard's API server (or, where Ray's private
``Node`` API differs, ``ray.init`` with them), workers with the runs' imports preloaded before
their first task, the local pool's numbers, and a shutdown that leaves none of the processes it
started behind. The workers run at the driver's niceness."""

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


# command-line fragments of the daemons the lean head leaves out
SPARED = ("autoscaler/_private/monitor.py", "_private/log_monitor.py", "dashboard/dashboard.py")


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
    except OSError:
        return ""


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

        def niceness() -> int:
            import os

            return os.nice(0)

        # at the driver's priority, as the local pool's workers (Ray's default renices to 15)
        assert ray.get(ray.remote(num_cpus=1)(niceness).remote()) == os.nice(0)
        started = _descendants() - before
        assert started, "the local Ray started no process"
        assert pool._node is not None, "the lean head fell back to ray.init"
        cmds = [_cmdline(p) for p in started]
        assert any("raylet/raylet" in c for c in cmds) and any("gcs_server" in c for c in cmds)
        assert not [c for c in cmds if any(k in c for k in SPARED)], "a spared daemon runs"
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


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_own_local_ray_falls_back_to_ray_init(monkeypatch):
    """Where Ray's private ``Node`` API does not take the lean head's arguments, the backend
    starts Ray through ``ray.init`` (all of its daemons), its workers still preloaded, and still
    stops every process it started."""
    if ray.is_initialized():
        pytest.skip("another test module's Ray is still up")
    import ray._private.parameter as parameter

    real = parameter.RayParams

    def other_ray(*args: object, **kwargs: object) -> object:  # a Ray without the option
        if "no_monitor" in kwargs:
            raise TypeError("__init__() got an unexpected keyword argument 'no_monitor'")
        return real(*args, **kwargs)

    monkeypatch.setattr(parameter, "RayParams", other_ray)
    before = _descendants()
    pool = runner.RayBackend(2)
    try:
        assert pool._node is None and pool.slots == 2
        started = _descendants() - before
        assert any("autoscaler/_private/monitor.py" in _cmdline(p) for p in started)

        def has(name: str) -> bool:
            import sys

            return name in sys.modules

        assert ray.get(ray.remote(num_cpus=1)(has).remote("torch._dynamo"))
    finally:
        pool.shutdown()
    assert not ray.is_initialized()
    assert not (started & _descendants()), "processes of the local Ray outlived its shutdown"
