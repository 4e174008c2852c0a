"""``policylab bench``: suites × algorithms × seeds as one resumable sweep.

    policylab bench --suite basic --seeds 0-4 --protocol paper --store results.db --workers 2
    policylab bench --config sweep.yaml --store results.db
    policylab bench --status results.db
    policylab bench --export results.db --out runs.csv
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from policylab.errors import ConfigError

_EXAMPLES = """\
examples:
  policylab bench --suite basic --seeds 0-4 --protocol paper --store results.db --workers 2
  policylab bench --suite classic --algos trpo,cem --protocol quick --store r.db --dry-run
  policylab bench --suite basic --protocol quick --store r.db --backend ray --ray-address auto
  policylab bench --suite basic --grid grid.yaml --store r.db     # tune on the starred tasks
  policylab bench --config sweep.yaml --store r.db                # any tasks x algos x grids
  policylab bench --status r.db
  policylab bench --export r.db --out runs.csv                    # + runs.iterations.csv

Rerunning the same command resumes: done runs are skipped, runs a killed driver left running
are re-queued and continue from their checkpoints, failed runs are retried up to --retries.
One driver per store: a second `policylab bench` on a store whose driver is alive is refused
(--status shows the driver). A Ray cluster on several machines: docs/cluster.md.
sweep.yaml keys: sweep, suite or tasks, algos, seeds, protocol, iterations, batch_size,
options ({algo or all: {option: value or [values]}}). grid.yaml: {algo or all: {option:
[values]}}. The store format and the protocols are described in docs/bench.md.
"""


def register(sub: Any) -> argparse.ArgumentParser:
    """Add ``policylab bench`` to the policylab parser."""
    from policylab.bench.suites import ALGORITHMS, SUITES

    b = sub.add_parser(
        "bench", allow_abbrev=False, formatter_class=argparse.RawDescriptionHelpFormatter,
        help="run a benchmark sweep (suites x algorithms x seeds) into a results store",
        description="Run tasks x algorithms x option settings x seeds as one resumable sweep "
                    "recorded in an SQLite results store; or show a store's status, or export "
                    "it as CSV.", epilog=_EXAMPLES)
    what = b.add_argument_group("what to run")
    what.add_argument("--suite", default=None, metavar="NAME",
                      help=f"task suite in Table-1 order: {', '.join(SUITES)} (default: basic)")
    what.add_argument("--tasks", default=None, metavar="ID,...",
                      help="comma-separated Gymnasium ids instead of (or within) the suite")
    what.add_argument("--algos", default=None, metavar="NAME,...",
                      help=f"algorithms (default: Table 1's {','.join(ALGORITHMS)})")
    what.add_argument("--seeds", default=None, metavar="SEEDS",
                      help="a range 0-4, a list 0,1,2 or a count 5 (= 0-4) (default: 0-4)")
    what.add_argument("--protocol", default=None, metavar="NAME|FILE.yaml",
                      help="paper, quick or a protocol YAML file (default: paper)")
    what.add_argument("--iterations", type=int, default=None, metavar="N",
                      help="override the protocol's iterations (smoke runs)")
    what.add_argument("--batch-size", type=int, default=None, metavar="B",
                      help="override the protocol's env steps per iteration (smoke runs)")
    what.add_argument("--config", default=None, metavar="SWEEP.yaml",
                      help="a sweep file: tasks x algos x option grids x seeds (flags win)")
    what.add_argument("--grid", default=None, metavar="GRID.yaml",
                      help="tuning protocol: search this grid on each group's two starred "
                           "tasks, choose by mean - std of the metric, use it on the group")
    where = b.add_argument_group("where and how")
    where.add_argument("--store", default=None, metavar="FILE.db",
                       help="results store (SQLite); created if missing; run directories go to "
                            "FILE.db.runs/ beside it")
    where.add_argument("--sweep", default=None, metavar="NAME",
                       help="sweep name inside the store (default: from suite and protocol)")
    where.add_argument("--backend", default="local", choices=["local", "ray"],
                       help="local process pool (default) or Ray tasks")
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="runs at once (default: the CPU cores, or the Ray cluster's CPUs)")
    where.add_argument("--ray-address", default=None, metavar="ADDR",
                       help="join a Ray cluster (e.g. auto after `ray start --head`); default: "
                            "start a local Ray with --workers CPUs")
    where.add_argument("--retries", type=int, default=2, metavar="R",
                       help="extra attempts for a failed run over all invocations (default: 2)")
    where.add_argument("--rerun", action="store_true",
                       help="start the planned runs over, finished or failed ones too (their "
                            "results and checkpoints replaced; after an interruption resume "
                            "without --rerun)")
    where.add_argument("--dry-run", action="store_true",
                       help="print the plan (runs, steps, estimated time) and run nothing")
    where.add_argument("--progress", action=argparse.BooleanOptionalAction,
                       default=sys.stderr.isatty(), help="live progress (default: on a TTY)")
    look = b.add_argument_group("inspect a store")
    look.add_argument("--status", default=None, metavar="FILE.db",
                      help="done / running / failed / pending per task x algorithm cell")
    look.add_argument("--export", default=None, metavar="FILE.db",
                      help="write one CSV row per run (--out) and one per iteration "
                           "(OUT.iterations.csv)")
    look.add_argument("--out", default="runs.csv", metavar="FILE.csv",
                      help="CSV path for --export (default: runs.csv)")
    b.set_defaults(func=cmd_bench)
    return b


# ---------------------------------------------------------------------------- helpers
def _split(text: str | list[str] | None) -> list[str]:
    if text is None:
        return []
    if isinstance(text, list):
        return [str(t).strip() for t in text if str(t).strip()]
    return [t.strip() for t in str(text).split(",") if t.strip()]


def _read_yaml(path: str, what: str) -> dict[str, Any]:
    from policylab.config import load_config_file

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what} file {path!r} does not exist; check the path.")
    return load_config_file(p)


def _grid(data: Any, what: str) -> dict[str, dict[str, Any]]:
    if data is None:
        return {}
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ConfigError(f"{what} must map an algorithm (or all) to {{option: [values]}}, "
                          "e.g. trpo: {max_kl: [0.01, 0.05]}.")
    return {str(k): dict(v) for k, v in data.items()}


def _fmt_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def _speeds(store_path: str | None) -> dict[tuple[str, str, str], float]:
    """Measured env steps per second, keyed (protocol or batch size, algo, task): the store's
    done runs (keyed by their batch size), and the table shipped in speeds.yaml (by protocol)."""
    from importlib import resources

    import yaml

    out: dict[tuple[str, str, str], float] = {}
    text = resources.files("policylab.bench").joinpath("speeds.yaml").read_text()
    table = yaml.safe_load(text)
    for proto, algos in (table.get("steps_per_second") or {}).items():
        for algo, tasks in (algos or {}).items():
            for task, sps in tasks.items():
                out[(str(proto), algo, task)] = float(sps)
    for proto, tasks in (table.get("env_steps_per_second") or {}).items():
        for task, sps in (tasks or {}).items():
            out[(f"env:{proto}", "*", task)] = float(sps)
    if store_path and Path(store_path).is_file():
        from policylab.bench.store import Store

        acc: dict[tuple[str, str, str], list[float]] = {}
        with Store.open(store_path) as st:
            for r in st.runs():
                if r.status == "done" and r.steps and r.wall_time:
                    key = (f"b{r.config.get('batch_size')}", r.algo, r.task)
                    acc.setdefault(key, []).append(r.steps / r.wall_time)
        out.update({k: sum(v) / len(v) for k, v in acc.items()})
    return out


def _speed_for(speeds: dict[tuple[str, str, str], float], run: Any) -> float:
    """The run's measured speed: the store's for its batch size, else the table's for its
    protocol and task; else, from the algorithm's speed on a listed task, its own cost per step
    (that time less the listed task's env time) plus this task's env time (the slowest such
    estimate); else the algorithm's slowest listed task."""
    return _speed_source(speeds, run)[0]


def _speed_source(speeds: dict[tuple[str, str, str], float], run: Any) -> tuple[float, str]:
    """:func:`_speed_for` and where it comes from: 'store' (finished runs of the store),
    'speeds.yaml' (measured for this task), 'env-scaled' (another task's figure with this
    task's env time), 'other task' (the slowest listed task) or '?' (none)."""
    cfg = run.config
    proto = str(cfg.get("protocol"))
    for key, source in (((f"b{cfg.get('batch_size')}", run.algo, run.task), "store"),
                        ((proto, run.algo, run.task), "speeds.yaml")):
        if key in speeds:
            return speeds[key], source
    listed = {t: v for (p, a, t), v in speeds.items() if a == run.algo and p == proto}
    env = {t: v for (p, _, t), v in speeds.items() if p == f"env:{proto}"}
    if run.task in env:
        own = [max(1.0 / v - 1.0 / env[t], 0.0) for t, v in listed.items() if t in env]
        if own:
            return 1.0 / (max(own) + 1.0 / env[run.task]), "env-scaled"
    return (min(listed.values()), "other task") if listed else (math.nan, "?")


# ---------------------------------------------------------------------------- status / export
def cmd_status(path: str, sweep: str | None) -> int:
    from policylab.bench.store import STATUSES, Store

    with Store.open(path) as st:
        sweeps = [sweep] if sweep else st.sweeps()
        drv = st.driver()
        if drv is not None:
            state = "stopped, its lease is stale" if drv.stale() else "alive"
            print(f"driver: {drv.describe()} — {state}")
        if not sweeps:
            print(f"{path}: no sweeps yet")
            return 0
        for name in sweeps:
            runs = st.runs(name)
            c = st.counts(name)
            print(f"sweep {name}: {len(runs)} runs — " + ", ".join(f"{s} {c[s]}"
                                                                 for s in STATUSES))
            cells: dict[tuple[str, str], dict[str, Any]] = {}
            for r in runs:
                cell = cells.setdefault((r.task, r.algo), {s: 0 for s in STATUSES} | {"m": []})
                cell[r.status] += 1
                if r.status == "done" and r.metric is not None:
                    cell["m"].append(r.metric)
            w = max([len(t) for t, _ in cells] + [4])
            print(f"  {'task':{w}s}  {'algo':9s}  done  run  fail  pend  metric (mean of done)")
            for (task, algo), cell in cells.items():
                m = f"{sum(cell['m']) / len(cell['m']):.1f}" if cell["m"] else "-"
                print(f"  {task:{w}s}  {algo:9s}  {cell['done']:4d}  {cell['running']:3d}  "
                      f"{cell['failed']:4d}  {cell['pending']:4d}  {m}")
            errs = [r for r in runs if r.status == "failed"]
            for r in errs[:5]:
                first = (r.error or "").splitlines()[0][:160]
                print(f"  failed run {r.id} ({r.algo} on {r.task}, seed {r.seed}, "
                      f"{r.attempts} attempts): {first}")
            if len(errs) > 5:
                print(f"  ... and {len(errs) - 5} more failed runs")
    return 0


def cmd_export(path: str, out: str, sweep: str | None) -> int:
    from policylab.bench.store import Store
    from policylab.io import atomic_write_text

    cols = ["id", "sweep", "task", "algo", "seed", "status", "attempts", "metric",
            "metric_pooled", "final_eval",
            "steps", "wall_time", "started", "ended", "host", "config_hash", "git_commit",
            "error", "versions", "config"]
    icols = ["run_id", "sweep", "task", "algo", "seed", "iteration", "timesteps", "return_sum",
             "episodes", "return_mean", "wall_time"]
    runs_buf, it_buf = io.StringIO(), io.StringIO()
    wr, wi = csv.writer(runs_buf), csv.writer(it_buf)
    wr.writerow(cols)
    wi.writerow(icols)
    n_it = 0
    with Store.open(path) as st:
        runs = st.runs(sweep)
        for r in runs:
            d = dict(r.__dict__)
            d["config"] = json.dumps(r.config, sort_keys=True)
            d["versions"] = json.dumps(r.versions, sort_keys=True)
            wr.writerow(["" if d[c] is None else d[c] for c in cols])
            for it in st.iterations(r.id):
                wi.writerow([r.id, r.sweep, r.task, r.algo, r.seed, it.iteration, it.timesteps,
                             repr(it.return_sum), it.episodes,
                             "" if math.isnan(it.return_mean) else repr(it.return_mean),
                             "" if math.isnan(it.wall_time) else f"{it.wall_time:.6g}"])
                n_it += 1
    p = Path(out)
    ip = p.with_name(p.stem + ".iterations" + (p.suffix or ".csv"))
    atomic_write_text(p, runs_buf.getvalue())
    atomic_write_text(ip, it_buf.getvalue())
    print(f"wrote {p} ({len(runs)} runs) and {ip} ({n_it} iterations)")
    return 0


# ---------------------------------------------------------------------------- run / plan
def _settings(args: argparse.Namespace) -> dict[str, Any]:
    """Flags over the sweep file over the defaults."""
    from policylab.bench.suites import ALGORITHMS

    cfg: dict[str, Any] = {}
    if args.config:
        cfg = _read_yaml(args.config, "sweep config")
        known = {"sweep", "suite", "tasks", "algos", "seeds", "protocol", "iterations",
                 "batch_size", "options", "grid"}
        bad = sorted(set(cfg) - known)
        if bad:
            raise ConfigError(f"sweep config {args.config!r} has unknown keys {bad}; use "
                              f"{', '.join(sorted(known))}.")
    s: dict[str, Any] = {
        "suite": args.suite or cfg.get("suite"),
        "tasks": _split(args.tasks) or _split(cfg.get("tasks")),
        "algos": _split(args.algos) or _split(cfg.get("algos")) or list(ALGORITHMS),
        "seeds": args.seeds if args.seeds is not None else cfg.get("seeds", "0-4"),
        "protocol": args.protocol or cfg.get("protocol") or "paper",
        "iterations": args.iterations if args.iterations is not None else cfg.get("iterations"),
        "batch_size": args.batch_size if args.batch_size is not None else cfg.get("batch_size"),
        "options": _grid(cfg.get("options"), f"options in {args.config!r}"),
        "grid": _grid(_read_yaml(args.grid, "grid") if args.grid else cfg.get("grid"),
                      "the tuning grid"),
        "sweep": args.sweep or cfg.get("sweep"),
    }
    for key in ("iterations", "batch_size"):
        v = s[key]
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
            raise ConfigError(f"{key} must be a positive integer, not {v!r}.")
    if not s["suite"] and not s["tasks"]:
        s["suite"] = "basic"
    if s["sweep"] is None:
        base = s["suite"] or (Path(args.config).stem if args.config else "tasks")
        proto = Path(str(s["protocol"])).stem
        s["sweep"] = f"{base}-{proto}" + (f"-i{s['iterations']}" if s["iterations"] else "") + (
            f"-b{s['batch_size']}" if s["batch_size"] else "")
    return s


def _tasks(s: dict[str, Any]) -> list[Any]:
    from policylab.bench.protocol import _env_limit
    from policylab.bench.suites import suite, task_info
    from policylab.envs.options import split_options

    tasks = list(suite(s["suite"])) if s["suite"] else []
    if s["tasks"]:
        ids = {t.id for t in tasks}
        for t in s["tasks"]:
            if tasks and t not in ids:
                raise ConfigError(f"task {t!r} is not in the {s['suite']} suite; drop --suite to "
                                  "run any Gymnasium id.")
        tasks = [t for t in tasks if t.id in s["tasks"]] if tasks else [
            task_info(t) for t in s["tasks"]]
    for t in tasks:  # an unknown id: one sentence before anything runs (a variant: its base id)
        _env_limit(split_options(t.id)[0])
    return tasks


def cmd_bench(args: argparse.Namespace) -> int:
    try:
        return _cmd_bench(args)
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to resume.", file=sys.stderr)
        return 130


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.status:
        return cmd_status(args.status, args.sweep)
    if args.export:
        return cmd_export(args.export, args.out, args.sweep)
    from policylab import registry
    from policylab.bench import runner
    from policylab.bench.protocol import load_protocol

    s = _settings(args)
    seeds = runner.parse_seeds(s["seeds"])
    algos = [registry.get(a).name for a in s["algos"]]
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers {args.workers} is invalid; pass a positive number.")
    if args.retries < 0:
        raise ConfigError(f"--retries {args.retries} is invalid; pass 0 or more.")
    protocol = load_protocol(str(s["protocol"]))
    tasks = _tasks(s)
    if not args.store:
        raise ConfigError("no results store given; add --store results.db.")
    from policylab.bench.store import Store

    Store.check_path(args.store)  # a directory: one sentence, before the plan is printed
    plan_kw = dict(iterations=s["iterations"], batch_size=s["batch_size"])
    plan, notes = runner.plan_runs([t.id for t in tasks], algos, seeds, protocol,
                                   options=s["options"], **plan_kw)
    if s["grid"]:  # validate every grid point before anything runs
        runner.plan_runs([t.id for t in tasks if t.starred], algos, seeds[:1], protocol,
                         options=s["grid"], **plan_kw)
    if args.dry_run:
        return _print_plan(args, s, plan, notes, protocol, tasks, algos, seeds)
    for n in notes:
        print(f"note: skipping {n}", file=sys.stderr)
    from policylab.bench.store import Store

    store = Store.create(args.store)
    command = "policylab " + " ".join(sys.argv[1:]) if sys.argv else None

    def say(message: str) -> None:
        print(message, file=sys.stderr)

    run_kw = dict(backend=args.backend, workers=args.workers, retries=args.retries,
                  rerun=args.rerun,
                  ray_address=args.ray_address, progress=args.progress, log=say)
    try:
        store.acquire_driver(command)  # held through tuning and the sweep; close() releases it
        if s["grid"]:
            chosen = runner.tune(store, s["sweep"], tasks, algos, s["grid"], seeds, protocol,
                                 command=command, **plan_kw, **run_kw)
            for (group, algo), opts in sorted(chosen.items()):
                print(f"tuned {algo} on {group}: {json.dumps(opts, sort_keys=True)}")
            plan, _ = runner.plan_runs([t.id for t in tasks], algos, seeds, protocol,
                                       options=s["options"], choices=chosen, **plan_kw)
        res = runner.run_sweep(store, s["sweep"], plan, command=command, **run_kw)
        c = res.counts
        print(f"sweep {res.sweep}: {c['done']} done, {c['failed']} failed, {c['pending']} "
              f"pending ({res.done} finished now, {res.skipped} skipped) in "
              f"{_fmt_time(res.wall_time)}; store {args.store}")
        if res.interrupted:
            print("interrupted; rerun the same command to resume.", file=sys.stderr)
            return 130
        return 0 if c["failed"] == 0 else 1
    finally:
        store.close()


def _print_plan(args: argparse.Namespace, s: dict[str, Any], plan: list[Any],
                notes: list[str], protocol: Any, tasks: list[Any], algos: list[str],
                seeds: list[int]) -> int:
    from policylab.bench import runner
    from policylab.bench.store import TUNE_SUFFIX, Store

    speeds = _speeds(args.store)
    workers = args.workers or os.cpu_count() or 1
    chosen: dict[tuple[str, str], dict[str, Any]] = {}
    stages: list[tuple[str, list[Any], str]] = []
    plan_kw = dict(iterations=s["iterations"], batch_size=s["batch_size"])
    if s["grid"]:  # the tuning stage runs first, on each group's starred tasks (runner.tune)
        tune, _ = runner.plan_runs([t.id for t in tasks if t.starred], algos, seeds, protocol,
                                   options=s["grid"], **plan_kw)
        stages.append((s["sweep"] + TUNE_SUFFIX, tune, "every setting of the grid"))
        if args.store and Path(args.store).is_file():
            with Store.open(args.store) as st:
                chosen = st.choices(s["sweep"])
        if chosen:
            plan, _ = runner.plan_runs([t.id for t in tasks], algos, seeds, protocol,
                                       options=s["options"], choices=chosen, **plan_kw)
    note = ("the stored tuned settings" if chosen else
            "the setting tuning chooses; estimated at the protocol's values") if s["grid"] else ""
    stages.append((s["sweep"], plan, note))
    print(f"plan: sweep {s['sweep']!r}, protocol {protocol.name} — {protocol.description}")
    sums = [0.0, 0, 0, 0, 0]  # core-seconds, runs to run, steps to run, of unknown speed, runs
    for sweep, runs, what in stages:
        if len(stages) > 1:
            print(f"stage: sweep {sweep!r} ({len(runs)} runs; {what})")
        part = _plan_table(args.store, sweep, runs, speeds, args.rerun)
        sums = [a + b for a, b in zip(sums, [*part, len(runs)])]
    for n in notes:
        print(f"  skipped: {n}")
    total_t, todo_n, todo_steps, unknown, n_runs = sums
    print(f"total: {n_runs} runs ({todo_n} to run), {todo_steps:,} env steps to run; "
          f"estimated {_fmt_time(total_t)} of one core, {_fmt_time(total_t / workers)} on "
          f"{workers} workers" + (f" (+ {unknown} runs of unknown speed)" if unknown else ""))
    print("source: 'store' = the store's finished runs (wall time); 'speeds.yaml' = measured "
          "on one core (benchmarks/paper_costs.py --write measures this machine); "
          "'env-scaled' / 'other task' = another task's figure (see docs/bench.md)")
    return 0


def _plan_table(store_path: str | None, sweep: str, plan: list[Any], speeds: Any,
                rerun: bool = False) -> tuple[float, int, int, int]:
    """Print one sweep's rows; (core-seconds, runs to run, steps to run, runs of unknown speed)."""
    from policylab.bench.store import Store, config_hash

    done_keys: set[tuple[str, str, int, str]] = set()
    if store_path and Path(store_path).is_file() and not rerun:
        with Store.open(store_path) as st:
            done_keys = {(r.task, r.algo, r.seed, config_hash(r.config))
                         for r in st.runs() if r.status == "done"}  # any sweep: reused
    cells: dict[tuple[str, str], list[Any]] = {}
    for r in plan:
        cells.setdefault((r.task, r.algo), []).append(r)
    w = max([len(t) for t, _ in cells] + [4])
    print(f"  {'task':{w}s}  {'algo':9s}  runs  todo  steps/run    steps/s   time/run  source")
    total_t, todo_n, todo_steps, unknown = 0.0, 0, 0, 0
    for (task, algo), runs in cells.items():
        todo = [r for r in runs if (r.task, r.algo, r.seed, config_hash(r.config))
                not in done_keys]
        sps, source = _speed_source(speeds, runs[0])
        per = runs[0].steps / sps if math.isfinite(sps) else math.nan
        if math.isfinite(per):
            total_t += per * len(todo)
        elif todo:
            unknown += len(todo)
        todo_n += len(todo)
        todo_steps += sum(r.steps for r in todo)
        sps_s = f"{sps:9.0f}" if math.isfinite(sps) else "        ?"
        print(f"  {task:{w}s}  {algo:9s}  {len(runs):4d}  {len(todo):4d}  {runs[0].steps:9d}  "
              f"{sps_s}  {_fmt_time(per):>9s}  {source}")
    return total_t, todo_n, todo_steps, unknown

