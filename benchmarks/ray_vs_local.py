"""The same sweep on the local pool and on a local Ray, back to back in one process.

    python benchmarks/ray_vs_local.py [--workers 2] [--seeds 0-3] [--iterations 6]
    python benchmarks/ray_vs_local.py --iterations 0     # the quick protocol's own iterations
    python benchmarks/ray_vs_local.py --plain-ray        # also Ray through ray.init, two ways
    python benchmarks/ray_vs_local.py --suite basic --algos all --seeds 0-0 --iterations 0
                                                         # the quick basic suite, one seed

The quick protocol's REINFORCE and Random on CartPole-v1 (8 runs of 6 iterations by default),
each backend on a fresh store with ``--workers`` workers, through :func:`run_sweep` as
``policylab bench`` calls it: its wall time (the one ``policylab bench`` prints) includes
starting the backend (forking the pool; starting Ray) and shutting it down. The local pool runs
first, since it forks only while the driver has no other thread.

Prints each backend's wall time split into start / runs / shutdown and its ratio to the local
pool's; the CPU seconds of the driver and of every process the backend started (sampled just
before its shutdown: Ray's own daemons and the workers, whose CPU includes their imports) and
their ratio, the steadier one on a shared machine, where the wall time also measures the other
jobs (each sweep's 1-min load average is printed with it); the runs' own summed train time; and
checks that all gave the same per-run numbers. ``--plain-ray`` adds two sweeps on a local Ray
started through ``ray.init`` (``benchmarks/ray_startup.py`` says how): ``ray init`` with the
workers prestarted and preloading but all of Ray's daemons, ``ray plain`` as the backend started
Ray before any start-up lever. Compare the ratios within one run of this script, and repeat it
for their spread.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from ray_startup import descendants_cpu, variant

from policylab.bench import runner
from policylab.bench.protocol import load_protocol
from policylab.bench.store import Store


def _own_cpu() -> float:
    t = os.times()
    return t.user + t.system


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
    ap.add_argument("--suite", default=None, help="a suite's tasks instead of --task")
    ap.add_argument("--plain-ray", action="store_true",
                    help="also Ray started through ray.init, with and without the levers")
    args = ap.parse_args()
    from policylab.bench.suites import ALGORITHMS, suite

    tasks = [t.id for t in suite(args.suite)] if args.suite else [args.task]
    algos = list(ALGORITHMS) if args.algos == "all" else args.algos.split(",")
    plan, _ = runner.plan_runs(tasks, algos,
                               runner.parse_seeds(args.seeds), load_protocol("quick"),
                               iterations=args.iterations or None)
    split: dict[str, dict[str, float]] = {}
    cpu: dict[str, dict[str, float]] = {}
    real_make = runner.make_backend
    current = [""]  # the label of the sweep under way

    def make(backend: str, *a: Any, **kw: Any) -> Any:  # time the start and the shutdown
        name = current[0]
        t = time.perf_counter()
        pool = real_make(backend, *a, **kw)
        split[name] = {"start": time.perf_counter() - t}
        real_shutdown = pool.shutdown

        def shutdown() -> None:
            cpu[name] = descendants_cpu()
            t = time.perf_counter()
            real_shutdown()
            split[name]["shutdown"] = time.perf_counter() - t

        pool.shutdown = shutdown
        return pool

    runner.make_backend = make
    walls: dict[str, float] = {}
    numbers: dict[str, dict] = {}
    train: dict[str, float] = {}
    driver: dict[str, float] = {}  # the driver's own CPU seconds in the sweep
    load: dict[str, float] = {}  # the 1-min load average once the sweep ended
    labels = ["local", "ray"] + (["ray init", "ray plain"] if args.plain_ray else [])
    with tempfile.TemporaryDirectory() as d:
        for i, label in enumerate(labels):
            current[0] = label
            start = label.split()[1] if " " in label else "lean"
            with Store.create(Path(d) / f"{i}.db") as st, variant(start):
                t, c = time.perf_counter(), _own_cpu()
                res = runner.run_sweep(st, "s", plan, backend=label.split()[0],
                                       workers=args.workers)
                walls[label] = time.perf_counter() - t
                driver[label] = _own_cpu() - c
                assert res.done == len(plan), f"{label}: {res.done} of {len(plan)} runs done"
                numbers[label] = _numbers(st)
                train[label] = sum(r.wall_time or 0.0 for r in st.runs())
                load[label] = os.getloadavg()[0]
    print(f"{len(plan)} runs ({args.algos} on {args.suite or args.task}, seeds {args.seeds}, "
          f"{args.iterations or 'the protocol'} iterations), {args.workers} workers on "
          f"{os.cpu_count()} cores")
    for b in labels:
        s = split[b]
        runs = walls[b] - s["start"] - s["shutdown"]
        print(f"{b:9s} {walls[b]:6.2f} s = start {s['start']:5.2f} + runs {runs:5.2f} + shutdown "
              f"{s['shutdown']:5.2f}   (runs' own train time, summed: {train[b]:5.2f} s; "
              f"load {load[b]:.1f})")
    print("ratio to local: " + ", ".join(f"{b} {walls[b] / walls['local']:.2f}"
                                         for b in labels[1:]))
    total = {b: driver[b] + sum(cpu[b].values()) for b in labels}
    for b in labels:
        parts = ", ".join(f"{k} {v:.2f}" for k, v in sorted(cpu[b].items(), key=lambda kv: -kv[1]))
        print(f"CPU s of {b}: {total[b]:5.2f} = driver {driver[b]:.2f} + the processes it started "
              f"{total[b] - driver[b]:.2f} ({parts})")
    print("CPU ratio to local: " + ", ".join(f"{b} {total[b] / total['local']:.2f}"
                                             for b in labels[1:]))
    same = all(numbers[b] == numbers["local"] for b in labels)
    print(f"same per-run numbers: {same}")
    if not same:
        raise SystemExit("the backends gave different per-run numbers")


if __name__ == "__main__":
    main()
