"""What a local Ray backend pays before its first run trains, next to the local pool.

    python benchmarks/ray_startup.py

Prints the seconds of ``ray.init`` (2 CPUs, as ``policylab bench --backend ray`` starts it),
of two no-op tasks, and of two tasks that import torch and policylab's training entry point
(what the first run on each Ray worker pays: Ray's workers are fresh interpreters, while the
local pool forks its workers from the driver with torch already imported, so it pays none).
"""

from __future__ import annotations

import time


def main() -> None:
    t0 = time.perf_counter()
    import ray

    import policylab  # noqa: F401 - the driver's own imports, as `policylab bench` has them

    t1 = time.perf_counter()
    ray.init(num_cpus=2, object_store_memory=256 * 1024**2, include_dashboard=False,
             log_to_driver=False)
    t2 = time.perf_counter()

    @ray.remote(num_cpus=1)
    def noop() -> int:
        return 1

    @ray.remote(num_cpus=1)
    def first_imports() -> float:
        t = time.perf_counter()
        import torch  # noqa: F401

        from policylab.api import train  # noqa: F401

        return time.perf_counter() - t

    ray.get([noop.remote(), noop.remote()])
    t3 = time.perf_counter()
    imports = ray.get([first_imports.remote(), first_imports.remote()])
    t4 = time.perf_counter()
    ray.shutdown()
    t5 = time.perf_counter()
    print(f"driver imports (ray, policylab)      {t1 - t0:6.1f} s")
    print(f"ray.init(num_cpus=2)                 {t2 - t1:6.1f} s")
    print(f"two no-op tasks                      {t3 - t2:6.1f} s")
    print(f"two tasks importing torch+policylab  {t4 - t3:6.1f} s "
          f"(in the tasks: {imports[0]:.1f} s, {imports[1]:.1f} s)")
    print(f"ray.shutdown()                       {t5 - t4:6.1f} s")


if __name__ == "__main__":
    main()
