"""The sweep runner of ``policylab bench``: plan, execute on a backend, record in the store.

A **plan** is the list of runs (task × algorithm × option setting × seed), each with its full
configuration from a protocol (:mod:`policylab.bench.protocol`). :func:`run_sweep` adds the plan
to the store (idempotently: a run is keyed by sweep, task, algorithm, seed and config hash),
re-queues runs a killed driver left ``running``, skips ``done`` ones, copies a run that another
sweep of the store already finished with the same config and seed (the tuning sweep's chosen
setting on the starred tasks), retries ``failed`` ones up to ``retries`` more attempts, and hands
the rest to a backend:

- ``local``: a pool of worker processes (spawned once, one run at a time each, one torch/BLAS
  thread); a run that raises comes back as its error text; a worker that dies is replaced and
  its run recorded as failed (and retried, from its checkpoint);
- ``ray``: each run a Ray task (``num_cpus=1``, ``max_retries`` when a worker dies), results
  collected with ``ray.wait`` as they finish.

Only the driver writes the store, and one driver at a time: :func:`run_sweep` holds the store's
driver lease (:class:`~policylab.bench.store.DriverLease`, renewed by a heartbeat), so a second
driver on the same store is refused with a sentence naming the live one, while a driver that
was killed leaves a stale lease that the next one takes over (re-queueing its runs). Each run
trains with ``pl.train(..., run_dir=...)`` in its own directory beside the store and
checkpoints every few iterations, so a run cut short (driver or worker killed, Ctrl-C)
continues from its last checkpoint with the same numbers as an uninterrupted run.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from policylab.bench.store import (
    TUNE_SUFFIX,
    DriverLease,
    IterRecord,
    LeaseLost,
    Store,
    config_hash,
)
from policylab.bench.suites import Task, task_info
from policylab.errors import ConfigError, PolicylabError

__all__ = ["PlannedRun", "execute_run", "expand_grid", "parse_seeds", "plan_runs",
           "run_dir_for", "run_sweep"]

_MANIFEST = "manifest.json"


# ---------------------------------------------------------------------------- plan
def parse_seeds(text: str | int | Sequence[int]) -> list[int]:
    """``"0-4"`` (inclusive range), ``"0,3,7"``, or ``"5"`` (= seeds 0..4) → seed list."""
    if isinstance(text, int) and not isinstance(text, bool):
        text = str(text)
    if isinstance(text, (list, tuple)):
        seeds = [int(s) for s in text]
    else:
        s = str(text).strip()
        try:
            if "-" in s and "," not in s:
                a, b = s.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ConfigError(f"seed range {s!r} is empty ({hi} < {lo}); write it low to "
                                      f"high, e.g. {hi}-{lo}.")
                seeds = list(range(lo, hi + 1))
            elif "," in s:
                seeds = [int(x) for x in s.split(",") if x.strip()]
            else:
                n = int(s)
                if n < 1:
                    raise ConfigError(f"--seeds {s} asks for no seeds (a single number is a "
                                      "count); pass a count such as 5, a range such as 0-4, or "
                                      "0-0 for seed 0 alone.")
                seeds = list(range(n))
        except ConfigError:
            raise
        except ValueError:
            raise ConfigError(f"cannot read seeds {s!r}; pass a count such as 5, a range such "
                              "as 0-4 or a list such as 0,1,2.") from None
    if not seeds or any(x < 0 for x in seeds) or len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds {text!r} must be distinct non-negative integers, e.g. 0-4.")
    return seeds


def expand_grid(grid: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    """``{lr: [1e-3, 1e-4], hidden: [[64, 64]]}`` → one dict per point of the Cartesian product
    (a scalar is a one-point axis)."""
    if not grid:
        return [{}]
    keys = list(grid)
    axes = [v if isinstance(v, list) else [v] for v in (grid[k] for k in keys)]
    return [dict(zip(keys, point)) for point in itertools.product(*axes)]


@dataclass(frozen=True)
class PlannedRun:
    """One run of a plan: the store key (task, algo, seed, config) and the task's entry."""

    task: str
    algo: str
    seed: int
    config: dict[str, Any] = field(hash=False, compare=False)
    info: Task | None = field(default=None, hash=False, compare=False)

    @property
    def steps(self) -> int:
        return int(self.config["options"]["total_timesteps"])


_ACTION_KIND: dict[str, str] = {}


def _action_kind(task_id: str) -> str:
    """'discrete' or 'box' for a Gymnasium id (rllab tasks are all Box)."""
    task_id = task_id.partition("?")[0]  # a variant's options do not change its spaces
    if task_id.startswith("rllab/"):
        return "box"
    if task_id not in _ACTION_KIND:
        import gymnasium as gym

        import policylab.envs  # noqa: F401 - registers the policylab ids
        from policylab.envs.spaces import action_kind

        env = gym.make(task_id)
        try:
            _ACTION_KIND[task_id] = action_kind(env.action_space)
        finally:
            env.close()
    return _ACTION_KIND[task_id]


def plan_runs(tasks: Sequence[str], algos: Sequence[str], seeds: Sequence[int], protocol: Any,
              *, iterations: int | None = None, batch_size: int | None = None,
              options: Mapping[str, Mapping[str, Any]] | None = None,
              choices: Mapping[tuple[str, str], Mapping[str, Any]] | None = None,
              ) -> tuple[list[PlannedRun], list[str]]:
    """The runs of tasks × algos × option grid × seeds (task-major, Table-1 order) and notes on
    the cells left out (an algorithm the protocol drops from a category, or whose action space
    the task lacks).

    ``options`` maps an algorithm name (or ``"all"``) to an option grid; ``choices`` maps
    (tuning group, algorithm) to options chosen by :func:`tune` (a grid on top of them wins).
    """
    from policylab import registry

    names = [registry.get(a).name for a in algos]
    options = dict(options or {})
    for key in options:
        if key != "all" and registry.get(key).name not in names:
            raise ConfigError(f"the option grid names algorithm {key!r}, which is not in this "
                              f"sweep ({', '.join(names)}); add it to --algos or drop it.")
    runs: list[PlannedRun] = []
    notes: list[str] = []
    for task_id in tasks:
        info = task_info(task_id)
        for algo in names:
            spec = registry.get(algo)
            if not protocol.applies(info.category, algo):
                notes.append(f"{algo} on {task_id}: the {protocol.name} protocol has no "
                             f"{algo} column for {info.category} tasks")
                continue
            kind = _action_kind(task_id)
            if kind not in spec.action_spaces:
                notes.append(f"{algo} on {task_id}: {algo} needs a "
                             f"{'/'.join(spec.action_spaces)} action space, the task has {kind}")
                continue
            base = dict((choices or {}).get((info.group, algo), {}))
            grid = {**dict(options.get("all", {})), **dict(options.get(algo, {}))}
            for point in expand_grid(grid):
                cfg = protocol.run_config(task_id, info.category, algo, iterations=iterations,
                                          batch_size=batch_size, options={**base, **point})
                for seed in seeds:
                    runs.append(PlannedRun(task_id, algo, int(seed), cfg, info))
    return runs, notes


def run_dir_for(store_path: str | Path, run_id: int, task: str, algo: str, seed: int) -> Path:
    """``<store>.runs/<id>-<algo>-<task>-s<seed>`` beside the store file; characters of the task
    id that are not letters, digits, ``.``, ``_`` or ``-`` (its ``/``, a variant's ``?``, ``=``
    and ``&``) become ``_``, so the name is a file name on every system."""
    p = Path(store_path)
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", task)
    return p.with_name(p.name + ".runs") / f"{run_id:05d}-{algo}-{safe}-s{seed}"


# ---------------------------------------------------------------------------- versions
def _versions() -> dict[str, str]:
    from importlib import metadata

    import policylab

    out = {"policylab": policylab.__version__, "python": sys.version.split()[0]}
    for pkg in ("torch", "numpy", "gymnasium", "mujoco", "scipy", "cma", "ray"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def git_commit() -> str | None:
    """The commit of the policylab checkout in use, ``+dirty`` when the package has uncommitted
    edits (None outside a git checkout)."""
    here = str(Path(__file__).resolve().parents[1])  # the policylab package
    try:
        out = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=5)
        if out.returncode != 0 or not out.stdout.strip():
            return None
        # "+dirty": the package's files differ from the commit (uncommitted edits)
        dirty = subprocess.run(["git", "-C", here, "diff", "--quiet", "HEAD", "--", "."],
                               capture_output=True, timeout=5).returncode == 1
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() + ("+dirty" if dirty else "")


# ---------------------------------------------------------------------------- one run
def _has_checkpoint(run_dir: Path) -> bool:
    return any((d / _MANIFEST).is_file()
               for d in (run_dir / "checkpoint", run_dir / "checkpoint.old"))


def _make_env(task: str, horizon: int | None, limit: int | None) -> Any:
    """The env id itself when its own time limit is the horizon, else a factory that sets it."""
    if horizon is None or horizon == limit:
        return task

    def factory() -> Any:
        import gymnasium as gym

        return gym.make(task, max_episode_steps=int(horizon))

    return factory


def _ray_node() -> str | None:
    """The Ray node id when running inside a Ray worker."""
    ray = sys.modules.get("ray")
    try:
        return ray.get_runtime_context().get_node_id() if ray and ray.is_initialized() else None
    except Exception:  # noqa: BLE001 - a record detail, never a failure
        return None


def _claim_run_dir(run_dir: Path, resumed: bool) -> Callable[[], bool]:
    """Make this attempt the owner of ``run_dir`` and log it in ``attempts.jsonl`` (pid, host, Ray
    node, whether it resumed a checkpoint); return a check that is true once a newer attempt
    has claimed the directory. An attempt whose node was cut off (a killed raylet) may live on
    for a moment beside the retry Ray starts elsewhere; it stops at its next iteration instead
    of writing checkpoints beside the retry."""
    import json
    import uuid

    from policylab.io import atomic_write_text

    token = uuid.uuid4().hex
    atomic_write_text(run_dir / "attempt", token + "\n")
    record = {"attempt": token, "pid": os.getpid(), "host": socket.gethostname(),
              "node": _ray_node(), "started": time.time(), "resumed": bool(resumed)}
    with open(run_dir / "attempts.jsonl", "a") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")

    def superseded() -> bool:
        try:
            return (run_dir / "attempt").read_text().strip() != token
        except OSError:  # unreadable for a moment (a shared filesystem): keep going
            return False

    return superseded


def execute_run(config: Mapping[str, Any], seed: int, run_dir: str | Path,
                stop: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Train one run (continuing from ``run_dir``'s checkpoint if it has one), evaluate it, and
    return its result as plain data; an exception comes back as ``{"ok": False, "error": ...}``.

    Runs in a worker process or a Ray task; it never touches the store.
    """
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "worker.pid").write_text(f"{os.getpid()}\n")
        resumed = _has_checkpoint(run_dir)
        superseded = _claim_run_dir(run_dir, resumed)
        import torch

        from policylab.api import train

        env = _make_env(config["env"], config.get("horizon"), config.get("env_time_limit"))
        opts = dict(config["options"])

        def go_on(run: Any) -> bool:
            return not ((stop is not None and stop()) or superseded())

        kw = dict(run_dir=run_dir, checkpoint_every=int(config.get("checkpoint_every", 10)),
                  num_threads=1, callback=go_on)
        if resumed:
            agent = train(config["algo"], env, resume=run_dir,
                          total_timesteps=int(opts["total_timesteps"]), **kw)
        else:
            agent = train(config["algo"], env, seed=int(seed), config=opts, **kw)
        stats = agent.iteration_stats
        if superseded():
            return {"ok": False, "superseded": True, "attempt_time": time.perf_counter() - t0,
                    "error": "a newer attempt of this run took its directory over (this one "
                             "was presumed lost with its node); it stopped"}
        if stop is not None and stop():
            raise KeyboardInterrupt
        t_eval = time.perf_counter()
        n_eval = int(config.get("eval_episodes", 0))
        final_eval = math.nan
        if n_eval > 0:
            eval_seed = 1_000_000 + int(seed)
            torch.manual_seed(eval_seed)  # a policy that samples from torch's generator
            final_eval = float(agent.evaluate(n_episodes=n_eval, seed=eval_seed).mean())
        train_wall = stats[-1][3] if stats else 0.0
        its = [[i + 1, int(t), float(s), int(n), w] for i, (t, s, n, w) in enumerate(stats)]
        return {"ok": True, "iterations": its, "final_eval": final_eval,
                "steps": int(stats[-1][0]) if stats else 0,
                "wall_time": train_wall + (time.perf_counter() - t_eval),
                "attempt_time": time.perf_counter() - t0, "host": socket.gethostname(),
                "versions": _versions(), "pid": os.getpid()}
    except KeyboardInterrupt:
        return {"ok": False, "interrupted": True, "error": "interrupted",
                "attempt_time": time.perf_counter() - t0}
    except Exception as e:  # noqa: BLE001 - every failure is recorded, the sweep goes on
        tb = traceback.format_exc(limit=-6)
        msg = f"{type(e).__name__}: {e}"
        if not isinstance(e, PolicylabError):
            msg += "\n" + tb[-3000:]
        return {"ok": False, "error": msg, "attempt_time": time.perf_counter() - t0,
                "host": socket.gethostname()}


def result_iterations(result: Mapping[str, Any]) -> list[IterRecord]:
    return [IterRecord(int(i), int(t), float(s), int(n), (s / n) if n else math.nan, float(w))
            for i, t, s, n, w in result["iterations"]]


# ---------------------------------------------------------------------------- backends
def _worker_main(conn: Any, parent: int) -> None:
    """A local worker: one run at a time from ``conn`` until it receives None."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C for everyone
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a forked worker may inherit the driver's
    if sys.platform.startswith("linux"):
        try:  # die with the driver even if it is SIGKILLed (no orphan keeps writing a run dir)
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass
    if os.getppid() != parent:
        return

    def orphaned() -> bool:
        return os.getppid() != parent

    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        run_id, config, seed, run_dir = msg
        res = execute_run(config, seed, run_dir, stop=orphaned)
        try:
            conn.send((run_id, res))
        except (BrokenPipeError, OSError):
            return


class LocalBackend:
    """A pool of ``workers`` spawned processes; a dead worker is replaced."""

    name = "local"

    def __init__(self, workers: int) -> None:
        import multiprocessing as mp

        # fork where it is safe (Linux, no other thread yet): a worker then starts in
        # milliseconds with torch already imported; spawn otherwise (a fresh interpreter)
        self._mp = mp
        self.slots = max(1, int(workers))
        self._idle: list[Any] = []
        self._busy: dict[int, tuple[Any, Any, Any]] = {}  # run_id → (proc, conn, job)
        for _ in range(self.slots):
            self._idle.append(self._start())

    def _start(self) -> tuple[Any, Any]:
        import threading
        import warnings

        from policylab.bench.store import HEARTBEAT_THREAD

        # the store lease's heartbeat is the one other thread that may run: it holds a lock
        # around fork, so a forked worker never inherits it mid-way through SQLite
        others = [t for t in threading.enumerate()
                  if t is not threading.current_thread() and t.name != HEARTBEAT_THREAD]
        fork = sys.platform.startswith("linux") and not others
        ctx = self._mp.get_context("fork" if fork else "spawn")
        parent_conn, child_conn = ctx.Pipe()
        proc = ctx.Process(target=_worker_main, args=(child_conn, os.getpid()),
                           daemon=True, name="policylab-bench-worker")
        with warnings.catch_warnings():  # Python >= 3.12 warns of any thread at fork
            warnings.simplefilter("ignore", DeprecationWarning)
            proc.start()
        child_conn.close()
        return proc, parent_conn

    @property
    def free(self) -> int:
        return self.slots - len(self._busy)

    def submit(self, run_id: int, config: Mapping[str, Any], seed: int, run_dir: Path) -> None:
        proc, conn = self._idle.pop() if self._idle else self._start()
        job = (run_id, dict(config), int(seed), str(run_dir))
        conn.send(job)
        self._busy[run_id] = (proc, conn, job)

    def wait(self, timeout: float) -> list[tuple[int, dict[str, Any]]]:
        from multiprocessing.connection import wait

        if not self._busy:
            time.sleep(min(timeout, 0.05))
            return []
        handles = [c for _, c, _ in self._busy.values()]
        handles += [p.sentinel for p, _, _ in self._busy.values()]
        wait(handles, timeout=timeout)
        out = []
        for run_id, (proc, conn, _) in list(self._busy.items()):
            res = None
            if conn.poll():
                try:
                    got_id, res = conn.recv()
                    assert got_id == run_id
                except (EOFError, OSError):
                    res = None
            if res is None and not proc.is_alive():
                code = proc.exitcode
                res = {"ok": False, "error": f"worker process died (exit code {code}) while "
                       "running this run; it is retried from its last checkpoint",
                       "worker_died": True}
                conn.close()
                del self._busy[run_id]
                out.append((run_id, res))
                continue
            if res is not None:
                del self._busy[run_id]
                self._idle.append((proc, conn))
                out.append((run_id, res))
        return out

    def shutdown(self) -> None:
        for _, conn in self._idle:
            try:
                conn.send(None)
            except OSError:
                pass
        for proc, _, _ in self._busy.values():
            proc.terminate()
        for proc, *_ in [*self._idle, *self._busy.values()]:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
        self._idle, self._busy = [], {}


def _ray_missing() -> PolicylabError:
    return PolicylabError("the ray backend needs Ray, which is not installed; "
                          "`pip install policylab[ray]` (or use --backend local).")


class ClusterLost(PolicylabError):
    """The Ray cluster's head stopped answering while the sweep ran."""


class RayBackend:
    """Each run a Ray task (``num_cpus=1``); Ray re-runs a task whose worker or node died.

    The head is probed (a TCP connect to its GCS) every :attr:`PROBE_S` seconds: after
    :attr:`PROBE_MISSES` failures in a row the sweep stops with :class:`ClusterLost`, rather than
    wait for Ray to end the driver process after a minute without its head.

    A local Ray (no ``address``) is a lean one-node head (:func:`_start_local_ray`: none of the
    daemons that only serve a dashboard, log streaming or autoscaling), whose workers start with
    the raylet and import :attr:`PRELOAD` before their first task, while the driver is still
    connecting; a joined cluster is used as its owner configured it. ``timings`` holds the
    seconds of the start and of the shutdown (``benchmarks/ray_vs_local.py``).
    """

    name = "ray"
    PROBE_S = 2.0
    PROBE_MISSES = 5
    # what every run's first attempt imports on a fresh Ray worker (~2.5 CPU-s: torch, the
    # torch._dynamo that torch.optim's first optimizer imports, the runner) where a forked
    # local worker has torch already
    PRELOAD = ("torch", "torch._dynamo", "policylab.bench.runner")

    def __init__(self, workers: int | None, address: str | None = None,
                 max_retries: int = 3, object_store_memory: int = 256 * 1024 ** 2) -> None:
        try:
            import ray
        except ImportError:
            raise _ray_missing() from None
        self._ray = ray
        self._started = False
        self._lost = False
        self._node: Any = None  # the lean head this backend started, if it did
        self.timings: dict[str, float] = {}
        t0 = time.perf_counter()
        if not ray.is_initialized():
            if address:
                try:
                    ray.init(address=address, log_to_driver=False)
                except (ConnectionError, RuntimeError, ValueError) as e:
                    first = (str(e).strip().splitlines() or [type(e).__name__])[0]
                    raise PolicylabError(
                        f"cannot join the Ray cluster at {address!r} ({first.rstrip('.')}); "
                        "start it first (`ray start --head` on the head node, see "
                        "docs/cluster.md) or drop --ray-address to start a local Ray.") from None
            else:
                self._node = _start_local_ray(ray, int(workers or os.cpu_count() or 1),
                                              int(object_store_memory), list(self.PRELOAD))
            self._started = True
            self.timings["start"] = time.perf_counter() - t0
        self._gcs = _host_port(ray.get_runtime_context().gcs_address)
        self._probed, self._misses = time.monotonic(), 0
        self._workers = workers
        self.slots = self._cluster_slots()
        self._sized = time.monotonic()
        self._task = ray.remote(num_cpus=1, max_retries=int(max_retries))(execute_run)
        self._refs: dict[Any, int] = {}

    def _cluster_slots(self) -> int:
        cpus = int(self._ray.cluster_resources().get("CPU", 1))
        return max(1, int(self._workers or cpus))

    def _check_head(self) -> None:
        now = time.monotonic()
        if self._gcs is None or now - self._probed < self.PROBE_S:
            return
        self._probed = now
        try:
            socket.create_connection(self._gcs, timeout=self.PROBE_S).close()
            self._misses = 0
        except OSError:
            self._misses += 1
        if self._misses >= self.PROBE_MISSES:
            self._lost = True
            host, port = self._gcs
            raise ClusterLost(
                f"lost the Ray cluster: its head at {host}:{port} stopped answering; the runs "
                "under way are back to pending, so restart the cluster and rerun the same "
                "command to resume from the store (they continue from their checkpoints).")
        if self._misses == 0 and self._workers is None and now - self._sized > 10.0:
            # nodes joined or left; asked only right after the head answered, since the call
            # blocks for as long as a dead head does not
            self._sized = now
            self.slots = self._cluster_slots()

    @property
    def free(self) -> int:
        return self.slots - len(self._refs)

    def submit(self, run_id: int, config: Mapping[str, Any], seed: int, run_dir: Path) -> None:
        self._refs[self._task.remote(dict(config), int(seed), str(run_dir))] = run_id

    def wait(self, timeout: float) -> list[tuple[int, dict[str, Any]]]:
        self._check_head()
        if not self._refs:
            time.sleep(min(timeout, 0.05))
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=1, timeout=timeout)
        if ready:  # take every other finished one too
            more, _ = self._ray.wait(list(self._refs), num_returns=len(self._refs), timeout=0)
            ready = list(dict.fromkeys([*ready, *more]))
        out = []
        for ref in ready:
            run_id = self._refs.pop(ref)
            try:
                res = self._ray.get(ref)
            except Exception as e:  # noqa: BLE001 - retries used up, or the task was lost
                res = {"ok": False, "error": f"Ray task failed: {type(e).__name__}: "
                       f"{str(e).splitlines()[0] if str(e) else ''}"}
            out.append((run_id, res))
        return out

    def shutdown(self) -> None:
        if self._lost:  # nothing to cancel or disconnect from; Ray's calls would only hang
            self._refs = {}
            return
        for ref in list(self._refs):
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001
                pass
        self._refs = {}
        if self._started:
            t0 = time.perf_counter()
            if self._node is not None:
                _stop_local_ray(self._node, self._ray)
            else:
                _stop_autoscaler_monitor(self._ray)
                self._ray.shutdown()
            self.timings["shutdown"] = time.perf_counter() - t0


def _start_local_ray(ray: Any, cpus: int, object_store_memory: int,
                     preload: list[str]) -> Any:
    """Start a one-node Ray for this driver and connect to it; return the head's
    ``ray._private.node.Node`` (None when it fell back to a plain ``ray.init``).

    ``ray.init`` starts, besides the GCS, the raylet and its two agents, three Python daemons
    this backend has no use for: the autoscaler monitor (one node, nothing to scale), the log
    monitor (it streams worker output to the driver, which ``log_to_driver=False`` drops) and
    the dashboard's API server (``include_dashboard=False`` still starts it for usage stats, and
    ``ray.init`` waits for it to register before it starts the raylet): ~2 CPU-s of imports
    in all, and a wait on the start's critical path. The head started here (Ray's own ``Node``,
    as ``ray.init`` builds it) leaves the three out. Its workers are prestarted with the raylet and
    import ``preload`` before accepting work, while the driver is still connecting (Ray would
    otherwise start them once the driver has connected, and each would import torch at its
    first run), and at the driver's niceness. ``Node`` is Ray's private API: if it does not take
    these arguments, the start falls back to ``ray.init`` with the same settings, the three
    daemons included.
    """
    import atexit
    import logging

    # worker_niceness 0: the workers run at the driver's priority, as the local pool's do (Ray
    # renices its workers to 15 by default: on a shared machine every other job came first)
    system_config = {"enable_worker_prestart": True, "preload_python_modules": list(preload),
                     "worker_niceness": 0}
    try:
        from ray._private.node import Node
        from ray._private.parameter import RayParams

        class _LeanHead(Node):  # type: ignore[misc,valid-type]
            def start_api_server(self, *args: Any, **kwargs: Any) -> None:
                return None  # the dashboard's API server: not started

        params = RayParams(num_cpus=cpus, num_gpus=0, object_store_memory=object_store_memory,
                           include_dashboard=False, no_monitor=True, include_log_monitor=False,
                           _system_config=system_config)
        node = _LeanHead(params, head=True, shutdown_at_exit=False, spawn_reaper=True,
                         ray_init_cluster=True)
    except (ImportError, AttributeError, TypeError):  # another Ray's private API
        ray.init(num_cpus=cpus, num_gpus=0, object_store_memory=object_store_memory,
                 include_dashboard=False, log_to_driver=False, _system_config=system_config)
        return None
    atexit.register(_stop_local_ray, node, ray)  # a driver leaving without shutdown()
    try:  # WARNING: Ray's INFO line would call this head an "existing Ray cluster"
        ray.init(address=node.address, log_to_driver=False, logging_level=logging.WARNING)
    except BaseException:
        _stop_local_ray(node, ray)
        raise
    return node


def _stop_local_ray(node: Any, ray: Any) -> None:
    """Disconnect from the head :func:`_start_local_ray` started (``ray.shutdown`` only
    disconnects from a head it did not start) and stop every process of it; calling it again
    does nothing."""
    import atexit

    atexit.unregister(_stop_local_ray)
    if getattr(node, "_policylab_stopped", False):
        return
    node._policylab_stopped = True
    if ray.is_initialized():
        ray.shutdown()
    try:
        node.destroy_external_storage()  # objects spilled to disk, if any
    except Exception:  # noqa: BLE001 - best effort, as in ray.shutdown
        pass
    node.kill_all_processes(check_alive=False, allow_graceful=True)


def _stop_autoscaler_monitor(ray: Any) -> None:
    """SIGKILL the autoscaler monitor of the local Ray this driver started, before
    ``ray.shutdown``: a one-node Ray has nothing for it to scale, and ``ray.shutdown`` stops it
    after the GCS, so its SIGTERM handler blocks writing to the gone GCS until a 1 s timeout
    (1.0 of Ray's 1.3 s shutdown here). Ray's private API, hence every failure ignored: the
    shutdown then only takes that second longer."""
    try:
        node = ray._private.worker._global_node
        if node is not None and node.is_head():
            node.kill_monitor(check_alive=False)
    except Exception:  # noqa: BLE001 - a speed-up, never a failure
        pass


def _host_port(address: str | None) -> tuple[str, int] | None:
    """``"10.0.0.1:6379"`` → ``("10.0.0.1", 6379)`` (None when it is not of that form)."""
    host, _, port = str(address or "").rpartition(":")
    return (host, int(port)) if host and port.isdigit() else None


def make_backend(name: str, workers: int | None, *, address: str | None = None,
                 retries: int = 2) -> LocalBackend | RayBackend:
    if name == "local":
        return LocalBackend(workers or os.cpu_count() or 1)
    if name == "ray":
        return RayBackend(workers, address=address, max_retries=max(1, retries + 1))
    raise ConfigError(f"unknown backend {name!r}; choose local or ray.")


# ---------------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    """What :func:`run_sweep` did."""

    sweep: str
    done: int = 0
    failed: int = 0
    skipped: int = 0
    reused: int = 0
    """Runs (counted in ``skipped``) copied from an identical finished run of another sweep."""
    interrupted: bool = False
    wall_time: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)


class _Display:
    """A rich progress line: runs done / running / failed / pending and an ETA from steps."""

    def __init__(self, enabled: bool, total: int, steps_total: int) -> None:
        self._p = None
        self.total, self.steps_total = total, max(1, steps_total)
        self.t0 = time.perf_counter()
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

        self._p = Progress(TextColumn("[bold]bench"), BarColumn(), MofNCompleteColumn(),
                           TextColumn("{task.fields[state]}"), TextColumn("eta {task.fields[eta]}"),
                           console=Console(stderr=True), transient=False)
        self._p.start()
        self._task = self._p.add_task("bench", total=total, state="", eta="-")

    def update(self, done: int, running: int, failed: int, pending: int, steps_done: int) -> None:
        if self._p is None:
            return
        el = time.perf_counter() - self.t0
        eta = "-"
        if steps_done > 0:
            left = el * (self.steps_total - steps_done) / steps_done
            eta = time.strftime("%H:%M:%S", time.gmtime(max(0.0, left)))
        self._p.update(self._task, completed=done + failed,
                       state=f"done {done} · running {running} · failed {failed} · "
                             f"pending {pending}", eta=eta)

    def close(self) -> None:
        if self._p is not None:
            self._p.stop()
            self._p = None


def _finished_elsewhere(store: Store, sweep: str) -> dict[tuple[str, str, int, str], Any]:
    """Done runs of the store's other sweeps by (task, algo, seed, recomputed config hash)."""
    return {(r.task, r.algo, r.seed, config_hash(r.config)): r for r in store.runs()
            if r.status == "done" and r.sweep != sweep}


def copy_run(src: Store, donor: Any, dst: Store, run_id: int) -> None:
    """Record ``donor`` (a done run of ``src``) as run ``run_id`` of ``dst`` — result,
    iterations, host, versions, commit — and copy its run directory over ``run_id``'s.

    A run is a pure function of its config and seed, so copying one is the same as running it
    again: a tuning sweep's chosen setting on the starred tasks is the main sweep's run there,
    and a sweep run elsewhere (another machine, a fresh store) merges into this one
    (``tools/store_merge.py``).
    """
    dst.record_result(run_id, metric=donor.metric, final_eval=donor.final_eval,
                      steps=donor.steps, wall_time=donor.wall_time,
                      iterations=src.iterations(donor.id), host=donor.host,
                      versions=donor.versions, git_commit=donor.git_commit)
    s_dir = run_dir_for(src.path, donor.id, donor.task, donor.algo, donor.seed)
    d_dir = run_dir_for(dst.path, run_id, donor.task, donor.algo, donor.seed)
    if s_dir.resolve() != d_dir.resolve():
        shutil.rmtree(d_dir, ignore_errors=True)
        if s_dir.is_dir():
            shutil.copytree(s_dir, d_dir, ignore=shutil.ignore_patterns("worker.pid"))


def run_sweep(store: Store, sweep: str, plan: Sequence[PlannedRun], *, backend: str = "local",
              workers: int | None = None, retries: int = 2, ray_address: str | None = None,
              progress: bool = False, command: str | None = None,
              log: Callable[[str], None] | None = None, rerun: bool = False) -> SweepResult:
    """Run the plan's unfinished runs on ``backend``; return the counts (see module docstring).

    ``rerun`` starts every planned run over (a finished or failed one too: its result,
    iterations and run directory are dropped first), e.g. after a change that keeps a run's
    config but not its numbers (a speed option such as DDPG's ``update``).

    A run is attempted at most ``1 + retries`` times over all invocations; a Ctrl-C (or
    SIGTERM) stops the workers, puts their runs back to ``pending`` and returns. The sweep
    holds the store's driver lease throughout: :class:`~policylab.bench.store.StoreBusy` when
    another live driver holds it, :class:`~policylab.bench.store.LeaseLost` (workers stopped,
    runs left to the driver that took over) if it is taken over meanwhile.
    """
    t0 = time.perf_counter()
    with store.acquire_driver(command) as lease:  # one driver per store: see DriverLease
        return _run_sweep(store, lease, sweep, plan, backend=backend, workers=workers,
                          retries=retries, ray_address=ray_address, progress=progress,
                          command=command, say=log or (lambda s: None), t0=t0, rerun=rerun)


def _run_sweep(store: Store, lease: DriverLease, sweep: str, plan: Sequence[PlannedRun], *,
               backend: str, workers: int | None, retries: int, ray_address: str | None,
               progress: bool, command: str | None, say: Callable[[str], None],
               t0: float, rerun: bool = False) -> SweepResult:
    store.add_sweep(sweep, command)
    stale = store.requeue_stale(sweep)
    if stale:
        who = f" ({lease.previous.describe()})" if lease.previous is not None else ""
        say(f"re-queued {stale} run(s) that a stopped driver{who} left running")
    ids: list[tuple[int, PlannedRun]] = []
    for r in plan:
        ids.append((store.add_run(sweep, r.task, r.algo, r.seed, r.config), r))
    by_id = dict(ids)
    if rerun:
        for run_id, r in ids:
            store.reset_run(run_id)
            shutil.rmtree(run_dir_for(store.path, run_id, r.task, r.algo, r.seed),
                          ignore_errors=True)
        say(f"starting {len(ids)} run(s) over (--rerun)")
    records = {rec.id: rec for rec in store.runs(sweep)}
    queue: deque[int] = deque()
    res = SweepResult(sweep)
    donors = {} if rerun else _finished_elsewhere(store, sweep)
    for run_id, r in ids:
        rec = records[run_id]
        donor = donors.get((r.task, r.algo, r.seed, config_hash(r.config)))
        if rec.status != "done" and donor is not None:
            copy_run(store, donor, store, run_id)
            res.reused += 1
        if rec.status == "done" or donor is not None:
            res.skipped += 1
        elif rec.status == "failed" and rec.attempts >= 1 + retries:
            res.skipped += 1
        else:
            queue.append(run_id)
    if res.reused:
        say(f"reused {res.reused} finished run(s) of other sweeps with the same task, "
            "algorithm, seed and config (runs are deterministic: the same numbers)")
    attempts = {run_id: records[run_id].attempts for run_id in queue}
    commit = git_commit()
    steps_total = sum(by_id[i].steps for i in queue)
    if not queue:
        res.counts = store.counts(sweep)
        res.wall_time = time.perf_counter() - t0
        return res
    pool = make_backend(backend, workers, address=ray_address, retries=retries)
    display = _Display(progress, len(queue), steps_total)
    running: set[int] = set()
    steps_done = 0

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term) if _main_thread() else None
    lost = False
    try:
        while queue or running:
            if lease.lost.is_set():
                lost = True
                raise lease.lost_error()
            while queue and pool.free > 0:
                run_id = queue.popleft()
                r = by_id[run_id]
                store.mark_running(run_id)
                attempts[run_id] += 1
                pool.submit(run_id, r.config, r.seed,
                            run_dir_for(store.path, run_id, r.task, r.algo, r.seed))
                running.add(run_id)
            for run_id, out in pool.wait(0.25):
                running.discard(run_id)
                if out.get("ok"):
                    store.record_result(
                        run_id, final_eval=out["final_eval"], steps=out["steps"],
                        wall_time=out["wall_time"], iterations=result_iterations(out),
                        host=out.get("host"), versions=out.get("versions"), git_commit=commit)
                    res.done += 1
                    steps_done += by_id[run_id].steps
                elif out.get("interrupted"):
                    raise KeyboardInterrupt
                else:
                    store.record_failure(run_id, out.get("error", "unknown error"),
                                         wall_time=out.get("attempt_time"), host=out.get("host"))
                    r = by_id[run_id]
                    first = str(out.get("error", "")).splitlines()[0][:200]
                    if attempts[run_id] < 1 + retries:
                        say(f"run {run_id} ({r.algo} on {r.task}, seed {r.seed}) failed: {first}; "
                            f"retrying (attempt {attempts[run_id] + 1} of {1 + retries})")
                        queue.append(run_id)
                    else:
                        say(f"run {run_id} ({r.algo} on {r.task}, seed {r.seed}) failed: {first}")
                        res.failed += 1
                        steps_done += by_id[run_id].steps
            display.update(res.done, len(running), res.failed, len(queue), steps_done)
    except KeyboardInterrupt:
        res.interrupted = True
    except LeaseLost:  # another driver owns the runs now: stop without touching them
        lost = True
        raise
    except ClusterLost:  # the runs under way went with the cluster: back to pending
        res.interrupted = True
        raise
    finally:
        # a second Ctrl-C / SIGTERM (e.g. `timeout` forwarding one) must not cut the cleanup
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
        if old_term is not None:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            display.close()
            pool.shutdown()
            if res.interrupted and not lost:
                store.requeue_stale(sweep)
        finally:
            if old_int is not None:
                signal.signal(signal.SIGINT, old_int)
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
    res.counts = store.counts(sweep)
    res.wall_time = time.perf_counter() - t0
    return res


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# ---------------------------------------------------------------------------- tuning
def tune(store: Store, sweep: str, tasks: Sequence[Task], algos: Sequence[str],
         grid: Mapping[str, Mapping[str, Any]], seeds: Sequence[int], protocol: Any,
         **kw: Any) -> dict[tuple[str, str], dict[str, Any]]:
    """The paper's tuning protocol: every setting of ``grid`` on the two starred tasks of each
    tuning group, ``seeds`` each; per group and algorithm the setting with the best score is
    kept in the store and returned as {(group, algo): options}.

    Score of a setting: for each starred task, mean − std of the metric over seeds, min-max
    normalised over the settings (so tasks of different scales weigh the same), averaged over
    the tasks. ``kw`` goes to :func:`run_sweep`.
    """
    import numpy as np

    plan_kw = {k: kw.pop(k) for k in ("iterations", "batch_size") if k in kw}
    tune_sweep = sweep + TUNE_SUFFIX
    groups: dict[str, list[Task]] = {}
    for t in tasks:
        groups.setdefault(t.group, [])
    starred = [t for t in tasks if t.starred and t.group in groups]
    for t in starred:
        groups[t.group].append(t)
    plan, _ = plan_runs([t.id for t in starred], algos, seeds, protocol, options=dict(grid),
                        **plan_kw)
    if plan:
        run_sweep(store, tune_sweep, plan, **kw)
    recs = {(r.task, r.algo, r.seed, config_hash(r.config)): r for r in store.runs(tune_sweep)}
    chosen: dict[tuple[str, str], dict[str, Any]] = {}
    for group, members in groups.items():
        if not members:
            continue
        for algo in {p.algo for p in plan if task_info(p.task).group == group}:
            settings = expand_grid({**dict(grid.get("all", {})), **dict(grid.get(algo, {}))})
            per_task = []
            for t in members:
                row = []
                for point in settings:
                    cfg = protocol.run_config(t.id, t.category, algo, options=point, **plan_kw)
                    h = config_hash(cfg)
                    vals = [recs[k].metric for s in seeds
                            if (k := (t.id, algo, s, h)) in recs and recs[k].metric is not None]
                    row.append(np.mean(vals) - np.std(vals) if len(vals) == len(seeds)
                               else -np.inf)
                per_task.append(row)
            a = np.asarray(per_task, dtype=float)  # (tasks, settings)
            best, score = choose_setting(a)
            chosen[(group, algo)] = settings[best]
            store.record_choice(sweep, group, algo, settings[best], float(score[best]),
                                {"tasks": [t.id for t in members],
                                 "mean_minus_std": np.where(np.isfinite(a), a, None).tolist(),
                                 "settings": settings})
    return chosen


def choose_setting(mean_minus_std: Any) -> tuple[int, Any]:
    """The index of the best setting and every setting's score.

    ``mean_minus_std`` is ``(tasks, settings)``: per tuning task, mean − std of the metric over
    the seeds (−inf where a run is missing or failed). Each task's row is min-max normalised
    over the settings, so tasks of different scales weigh the same, then averaged over tasks.
    """
    import numpy as np

    a = np.asarray(mean_minus_std, dtype=float)
    finite = np.where(np.isfinite(a), a, np.nan)
    with np.errstate(all="ignore"):
        lo = np.nanmin(np.where(np.isnan(finite).all(1, keepdims=True), 0.0, finite), axis=1,
                       keepdims=True)
        hi = np.nanmax(np.where(np.isnan(finite).all(1, keepdims=True), 0.0, finite), axis=1,
                       keepdims=True)
    span = np.where(hi > lo, hi - lo, 1.0)
    norm = np.where(np.isfinite(a), (a - lo) / span, -np.inf)
    score = norm.mean(axis=0)
    return int(np.argmax(score)), score


def plan_totals(plan: Iterable[PlannedRun]) -> tuple[int, int]:
    runs = list(plan)
    return len(runs), sum(r.steps for r in runs)
