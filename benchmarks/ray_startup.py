"""What a local Ray backend pays before its first run trains, phase by phase.

    python benchmarks/ray_startup.py [--start lean|init|plain]

Starts a local Ray with 2 CPUs as ``policylab bench --backend ray`` does, then prints the
seconds of the start, of two no-op tasks (returning once both workers are up, and done
preloading where they preload), of two tasks that import what a run imports (torch,
torch._dynamo, the runner: what a fresh worker pays at its first run unless it preloaded them)
and of the shutdown, and the CPU seconds of every process the start left running, by role.

The starts (``--start``; :func:`variant` gives ``benchmarks/ray_vs_local.py`` the same three):

- ``lean`` (the backend's, ``RayBackend(2)``): a one-node head without the autoscaler monitor,
  the log monitor and the dashboard's API server; workers prestarted with the raylet, importing
  ``RayBackend.PRELOAD`` before their first task, at the driver's niceness.
- ``init``: the same workers, but through ``ray.init`` with all of Ray's daemons (the backend's
  fallback where Ray's private ``Node`` API differs), the autoscaler monitor SIGKILLed before
  ``ray.shutdown`` (which otherwise waits 1 s on it).
- ``plain``: ``ray.init(num_cpus=2, object_store_memory=256 MiB, include_dashboard=False,
  log_to_driver=False)``, the backend's start before any of these levers (workers at Ray's
  default niceness, 15).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

VARIANTS = ("lean", "init", "plain")

# command-line fragments of a local Ray's processes → their role (the first match counts)
_ROLES = (("gcs_server", "ray gcs_server"), ("raylet", "ray raylet"),
          ("autoscaler/_private/monitor.py", "ray autoscaler monitor"),
          ("dashboard/dashboard.py", "ray dashboard (API server)"),
          ("log_monitor.py", "ray log monitor"), ("ray_process_reaper", "ray reaper"),
          ("ray::DashboardAgent", "ray dashboard agent"),
          ("ray::RuntimeEnvAgent", "ray runtime-env agent"), ("ray::", "workers"),
          ("default_worker.py", "workers"), ("", "workers"))


def descendants_cpu() -> dict[str, float]:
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
        role = next(r for key, r in _ROLES if key in cmd)
        out[role] += (int(f[11]) + int(f[12])) / hz
    return dict(out)


@contextlib.contextmanager
def variant(name: str) -> Iterator[None]:
    """Within: ``RayBackend`` starts its local Ray the ``name`` way (see the module doc)."""
    if name not in VARIANTS:
        raise SystemExit(f"unknown start {name!r}; choose one of {', '.join(VARIANTS)}.")
    from policylab.bench import runner

    if name == "lean":
        yield
        return
    real_start, real_stop = runner._start_local_ray, runner._stop_autoscaler_monitor

    def start(ray: Any, cpus: int, object_store_memory: int, preload: list[str]) -> None:
        extra: dict[str, Any] = {}
        if name == "init":
            extra = {"num_gpus": 0, "_system_config": {"enable_worker_prestart": True,
                                                       "preload_python_modules": preload,
                                                       "worker_niceness": 0}}
        ray.init(num_cpus=cpus, object_store_memory=object_store_memory,
                 include_dashboard=False, log_to_driver=False, **extra)

    runner._start_local_ray = start
    if name == "plain":
        runner._stop_autoscaler_monitor = lambda ray: None
    try:
        yield
    finally:
        runner._start_local_ray, runner._stop_autoscaler_monitor = real_start, real_stop


def _first_imports() -> float:
    t = time.perf_counter()
    import torch  # noqa: F401
    import torch._dynamo  # noqa: F401

    import policylab.bench.runner  # noqa: F401

    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--start", default="lean", choices=VARIANTS,
                    help="how the local Ray starts (default: the backend's, lean)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    import ray

    from policylab.bench import runner  # the driver's own imports, as `policylab bench` has them

    t1 = time.perf_counter()
    with variant(args.start):
        pool = runner.RayBackend(2)
    t2 = time.perf_counter()

    @ray.remote(num_cpus=1)
    def noop() -> int:
        time.sleep(0.05)  # so that the two calls land on the two workers
        return 1

    ray.get([noop.remote(), noop.remote()])
    t3 = time.perf_counter()
    cpu = descendants_cpu()
    first = ray.remote(num_cpus=1)(_first_imports)
    imports = ray.get([first.remote(), first.remote()])
    t4 = time.perf_counter()
    with variant(args.start):
        pool.shutdown()
    t5 = time.perf_counter()
    print(f"driver imports (ray, policylab)            {t1 - t0:6.2f} s")
    print(f"{f'start ({args.start})':43s}{t2 - t1:6.2f} s")
    print(f"two no-op tasks (workers up)               {t3 - t2:6.2f} s")
    print(f"two tasks importing torch, _dynamo, runner {t4 - t3:6.2f} s "
          f"(in the tasks: {imports[0]:.2f} s, {imports[1]:.2f} s)")
    print(f"shutdown                                   {t5 - t4:6.2f} s")
    parts = ", ".join(f"{k} {v:.2f}" for k, v in sorted(cpu.items(), key=lambda kv: -kv[1]))
    print(f"CPU s of Ray's processes once the workers were up: {sum(cpu.values()):.2f} ({parts})")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", file=sys.stderr)


if __name__ == "__main__":
    main()
