"""The same sweep on the local pool and on a local Ray, back to back in one process.

    python benchmarks/ray_vs_local.py [--workers 2] [--seeds 0-3] [--iterations 6]
    python benchmarks/ray_vs_local.py --iterations 0     # the quick protocol's own iterations

The quick protocol's REINFORCE and Random on CartPole-v1 (8 runs of 6 iterations by default),
each backend on a fresh store with ``--workers`` workers, through :func:`run_sweep` as
``policylab bench`` calls it: its wall time (the one ``policylab bench`` prints) includes
starting the backend (forking the pool; starting Ray) and shutting it down. The local pool runs
first, since it forks only while the driver has no other thread.

Prints each backend's wall time split into start / runs / shutdown, the ratio, the CPU seconds
of every process the backend started (sampled just before its shutdown: Ray's own daemons and
the workers, whose CPU includes their imports), the runs' own summed train time, and checks
that both gave the same per-run numbers.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from policylab.bench import runner
from policylab.bench.protocol import load_protocol
from policylab.bench.store import Store

_LABELS = (("gcs_server", "ray gcs_server"), ("raylet", "ray raylet"),
           ("autoscaler/_private/monitor.py", "ray autoscaler monitor"),
           ("dashboard/dashboard.py", "ray dashboard (API server)"),
           ("log_monitor.py", "ray log monitor"), ("ray_process_reaper", "ray reaper"),
           ("ray::DashboardAgent", "ray dashboard agent"),
           ("ray::RuntimeEnvAgent", "ray runtime-env agent"), ("ray::", "workers"),
           ("default_worker.py", "workers"), ("", "workers"))


def _descendants_cpu() -> dict[str, float]:
    """CPU seconds (user + system) of every live descendant of this process, by role."""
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
    hz = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = defaultdict(float)
    for pid in mine:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            cmd = Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
        except OSError:
            continue
        f = stat[stat.rindex(")") + 2:].split()
        label = next(lab for key, lab in _LABELS if key in cmd)
        out[label] += (int(f[11]) + int(f[12])) / hz
    return dict(out)


def _numbers(st: Store) -> dict:
    return {(r.task, r.algo, r.seed): (r.status, r.metric, r.final_eval, r.steps,
                                       [(i.timesteps, i.return_sum, i.episodes)
                                        for i in st.iterations(r.id)])
            for r in st.runs()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", default="0-3")
    ap.add_argument("--iterations", type=int, default=6, help="0: the protocol's own")
    ap.add_argument("--algos", default="reinforce,random")
    ap.add_argument("--task", default="CartPole-v1")
    args = ap.parse_args()
    plan, _ = runner.plan_runs([args.task], args.algos.split(","),
                               runner.parse_seeds(args.seeds), load_protocol("quick"),
                               iterations=args.iterations or None)
    split: dict[str, dict[str, float]] = {}
    cpu: dict[str, dict[str, float]] = {}
    real_make = runner.make_backend

    def make(name: str, *a: Any, **kw: Any) -> Any:  # time the start and the shutdown
        t = time.perf_counter()
        pool = real_make(name, *a, **kw)
        split[name] = {"start": time.perf_counter() - t}
        real_shutdown = pool.shutdown

        def shutdown() -> None:
            cpu[name] = _descendants_cpu()
            t = time.perf_counter()
            real_shutdown()
            split[name]["shutdown"] = time.perf_counter() - t

        pool.shutdown = shutdown
        return pool

    runner.make_backend = make
    walls: dict[str, float] = {}
    numbers: dict[str, dict] = {}
    train: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as d:
        for backend in ("local", "ray"):
            with Store.create(Path(d) / f"{backend}.db") as st:
                t = time.perf_counter()
                res = runner.run_sweep(st, "s", plan, backend=backend, workers=args.workers)
                walls[backend] = time.perf_counter() - t
                assert res.done == len(plan), f"{backend}: {res.done} of {len(plan)} runs done"
                numbers[backend] = _numbers(st)
                train[backend] = sum(r.wall_time or 0.0 for r in st.runs())
    print(f"{len(plan)} runs ({args.algos} on {args.task}, seeds {args.seeds}, "
          f"{args.iterations or 'the protocol'} iterations), {args.workers} workers; "
          f"load average {os.getloadavg()[0]:.1f}")
    for b in ("local", "ray"):
        s = split[b]
        runs = walls[b] - s["start"] - s["shutdown"]
        print(f"{b:5s} {walls[b]:6.2f} s = start {s['start']:5.2f} + runs {runs:5.2f} + shutdown "
              f"{s['shutdown']:5.2f}   (runs' own train time, summed: {train[b]:5.2f} s)")
    print(f"ratio ray / local: {walls['ray'] / walls['local']:.2f}")
    for b in ("local", "ray"):
        total = sum(cpu[b].values())
        parts = ", ".join(f"{k} {v:.2f}" for k, v in sorted(cpu[b].items(), key=lambda kv: -kv[1]))
        print(f"CPU s of the processes {b} started: {total:5.2f} ({parts})")
    same = numbers["local"] == numbers["ray"]
    print(f"same per-run numbers: {same}")
    if not same:
        raise SystemExit("the backends gave different per-run numbers")


if __name__ == "__main__":
    main()
