"""What each column of Table 1 costs at the paper's setting, measured here: a few iterations of
every algorithm on each basic task, one process, one torch thread (pin it to one core).

    taskset -c 0 python benchmarks/paper_costs.py [--tasks rllab/CartPoleBalancing-v0,...]
        [--algos random,reinforce,...] [--iterations 2] [--seeds 5] [--workers 2] [--write]
        [--options JSON] [--versus JSON]

For each (task, column) it prints env steps per CPU-second including updates (the first
iteration of each column is a warm-up that is not counted: Numba compiles the env kernels
there), where the time goes — env (inside the vector env's ``step``), sampling (acting and
rollout storage around it), baseline fit (the linear baseline's ridge fits), bookkeeping
(``run.log``, checkpoints) and update (everything else: the algorithm's own loss, optimizer,
ask/tell) — and what one run and the suite cost at that speed (``--seeds`` runs per cell, on
``--workers`` cores).

CEM's and CMA-ES's steps/s are their floor at full-length episodes, since a run spends nearly
all of its 25 M steps there once its candidates balance: an iteration as the protocol runs it —
with ``iteration: samples`` (rllab's batch criterion) populations asked until their episodes
total 50,000 steps, every member up to the one that reaches it told at once (CEM: one
population of 100; CMA-ES: 4 asks of 30, 100 members told) — each population in one batched
rollout with episodes kept going past their end, timed after one warm-up iteration. The timed
first iterations of training (short episodes, where an iteration's asks and env resets
outweigh its steps) are printed beside them. The sampling split counts ``collect`` wherever it
is called from (``collect_gae`` imports it at call time).

DDPG is timed with updates from its first step (``learning_starts=0``), so its figure is the
cost of the 190,000 of its 200,000 steps that update. CMA-ES at the paper's 100-50-25 policy
(6,851 parameters on Cart-Pole: the search policy has no log σ) also gets its own split —
``ask`` (drawing the candidates: O(N²) each), the batched rollout, ``tell`` (the rank-μ update
of C: O(μN²)) and one eigendecomposition of C, which ``cma`` repeats lazily every
⌈1 / ((c1 + cμ) N 10)⌉ iterations (43 here; it counts tells, so batch iterations) — and its
steps/s includes that eigendecomposition spread over its gap.

``--write`` puts the measured figures into policylab/bench/speeds.yaml (``steps_per_second:
paper:``), which ``policylab bench --dry-run`` uses where a store has no finished runs.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

COLUMNS = ("random", "reinforce", "tnpg", "rwr", "reps", "trpo", "cem", "cmaes", "ddpg")
PARTS = ("env", "sampling", "update", "baseline", "bookkeeping")
SPEEDS = Path(__file__).resolve().parent.parent / "policylab" / "bench" / "speeds.yaml"


# ---------------------------------------------------------------------------- exclusive timers
class Split:
    """CPU seconds by part, each exclusive of the parts timed inside it (an env step inside
    ``collect`` counts as env, not sampling)."""

    def __init__(self) -> None:
        self.total = dict.fromkeys(PARTS, 0.0)
        self.stack: list[list[Any]] = []  # [part, start, time of timed children]
        self.patched: list[tuple[Any, str, Any]] = []

    def wrap(self, owner: Any, name: str, part: str) -> None:
        fn = owner.__dict__.get(name) if isinstance(owner, type) else getattr(owner, name, None)
        if fn is None or getattr(fn, "_split_wrapped", False):
            return
        split = self

        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if split.stack and split.stack[-1][0] == part:  # a nested call of the same part
                return fn(*args, **kwargs)
            frame = [part, time.process_time(), 0.0]
            split.stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                split.stack.pop()
                elapsed = time.process_time() - frame[1]
                split.total[part] += elapsed - frame[2]
                if split.stack:
                    split.stack[-1][2] += elapsed

        timed._split_wrapped = True  # type: ignore[attr-defined]
        self.patched.append((owner, name, fn))
        setattr(owner, name, timed)

    def install(self) -> None:
        import policylab.algos as algos_pkg
        import policylab.run as run_mod
        from policylab.algos.random import RandomPolicy
        from policylab.blackbox import population
        from policylab.data import baselines, rollout, sequence
        from policylab.envs.vector import VecEnv
        from policylab.nn.qnets import DeterministicActor

        def subclasses(cls: type) -> list[type]:
            out = [cls]
            for sub in cls.__subclasses__():
                out += subclasses(sub)
            return out

        for cls in subclasses(VecEnv):
            self.wrap(cls, "step", "env")
        sampling = {"collect": rollout.collect, "collect_sequences": sequence.collect_sequences}
        modules = [m for n, m in sys.modules.items()
                   if n.startswith(algos_pkg.__name__ + ".") and m is not None]
        for mod in modules:  # the algorithms import these by name
            for name, fn in sampling.items():
                if getattr(mod, name, None) is fn:
                    self.wrap(mod, name, "sampling")
            for name in ("fit_critic", "fit_recurrent_critic"):
                if hasattr(mod, name):
                    self.wrap(mod, name, "baseline")
        # callers that import at call time (collect_gae: TRPO, TNPG) find the wrapped ones
        self.wrap(rollout, "collect", "sampling")
        self.wrap(sequence, "collect_sequences", "sampling")
        self.wrap(population, "evaluate_population", "sampling")
        self.wrap(DeterministicActor, "act", "sampling")
        self.wrap(RandomPolicy, "act_block", "sampling")
        for name in ("fit", "fill"):
            self.wrap(baselines.RolloutLinearBaseline, name, "baseline")
        self.wrap(run_mod.Run, "log", "bookkeeping")

    def uninstall(self) -> None:
        for owner, name, fn in reversed(self.patched):
            setattr(owner, name, fn)
        self.patched.clear()


# ---------------------------------------------------------------------------- one measurement
@dataclass
class Row:
    task: str
    algo: str
    steps: int = 0
    cpu: float = 0.0
    parts: dict[str, float] = field(default_factory=dict)
    run_steps: int = 0
    note: str = ""
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def sps(self) -> float:
        return self.steps / self.cpu if self.cpu > 0 else float("nan")

    @property
    def run_seconds(self) -> float:
        return self.run_steps / self.sps if self.sps > 0 else float("nan")


def _config(protocol: Any, task: str, algo: str, iterations: int) -> tuple[dict, Any, dict]:
    from policylab.bench.runner import _make_env
    from policylab.bench.suites import task_info

    cat = task_info(task).category
    full = protocol.run_config(task, cat, algo)
    cfg = protocol.run_config(task, cat, algo, iterations=iterations)
    opts = dict(cfg["options"])
    if algo == "ddpg":
        opts["learning_starts"] = 0  # time the steps that update (all but the first 10,000)
    env = _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"])
    return opts, env, full


def measure(protocol: Any, task: str, algo: str, iterations: int,
            cma_iterations: int = 1, options: dict[str, Any] | None = None) -> Row:
    """Train ``algo`` for ``iterations`` iterations of the protocol's budget on ``task``
    after one warm-up iteration (not counted), and split its CPU time. CMA-ES trains
    ``cma_iterations`` iterations instead, without the warm-up (an early iteration of the
    paper protocol asks thousands of members while the pole falls at once: tens of seconds
    at N = 6,851); CEM's and CMA-ES's figures are then their floor (:func:`_batch_floor`)."""
    import policylab as pl

    opts, env, full = _config(protocol, task, algo, iterations)
    opts.update({k: v for k, v in (options or {}).items() if k in opts})
    row = Row(task, algo, run_steps=int(full["options"]["total_timesteps"]))
    per_iter = int(opts["total_timesteps"]) // iterations
    if algo != "cmaes":  # CMA-ES's iteration is minutes; the env warm-up is Random's
        pl.train(algo, env, seed=1, config={**opts, "total_timesteps": per_iter}, num_threads=1)
    split = Split()
    split.install()
    stop = None
    if algo == "cmaes":
        def stop(run: Any) -> bool:
            return run.iteration < cma_iterations
    try:
        t0 = time.process_time()
        agent = pl.train(algo, env, seed=0, config=opts, num_threads=1, callback=stop)
        row.cpu = time.process_time() - t0
    finally:
        split.uninstall()
    row.steps = int(agent.iteration_stats[-1][0])
    row.parts = dict(split.total)
    row.parts["update"] = row.cpu - sum(v for k, v in split.total.items() if k != "update")
    horizon = int(opts.get("max_episode_steps") or 500)
    trained = {"measured_steps": row.steps, "measured_cpu": row.cpu,
               "measured_episodes": float(sum(s[2] for s in agent.iteration_stats)),
               "measured_update": row.parts["update"]}
    if algo == "cmaes":
        row.extra = {**_cma_floor(agent, opts, row, horizon), **trained}
    if algo == "cem":
        row.extra = {**_cem_floor(agent, opts, row, horizon), **trained}
    return row


def _endless_population_env(agent: Any, copies: int) -> tuple[Any, list[float]]:
    """The population env of ``copies`` copies whose episodes never end (a run's floor: only
    the cost is wanted), and the CPU seconds spent inside its ``step`` (a one-item list)."""
    from policylab.blackbox.population import make_population_env

    venv = make_population_env(agent.env_id or agent.env_factory, copies, 0)
    step, env_s = venv.step, [0.0]

    def endless(actions: np.ndarray) -> Any:
        t = time.process_time()
        tr = step(actions)
        env_s[0] += time.process_time() - t
        return tr._replace(terminated=np.zeros_like(tr.terminated),
                           truncated=np.zeros_like(tr.truncated))

    venv.step = endless
    return venv, env_s


def _batch_floor(agent: Any, es: Any, opts: dict[str, Any], row: Row, horizon: int,
                 iterations: int = 2) -> dict[str, float]:
    """A black-box method's iteration at full-length episodes, where a run spends nearly all
    of its steps once its candidates balance (the timed first iterations play episodes of a
    few dozen steps): as ``run_search`` iterates — one population asked, evaluated in one
    batched rollout (episodes kept going past their end) and told; with ``samples_per_iteration``
    (rllab's batch criterion, the paper protocol's ``iteration: samples``) populations asked
    until their steps reach it and the members up to that one told at once. One warm-up
    iteration, then ``iterations`` timed. Rewrites ``row`` with the floor (steps counted as
    the run counts them: the members told)."""
    from policylab.blackbox.population import evaluate_population, take_members

    policy = agent.policy
    k = int(opts.get("episodes_per_member", 1))
    samples = opts.get("samples_per_iteration")
    kind = "discounted" if opts.get("fitness") == "discounted" else "undiscounted"
    gamma = float(opts["gamma"]) if kind == "discounted" else None
    venv, env_s = _endless_population_env(agent, es.popsize * k)
    parts = {"ask": 0.0, "eval": 0.0, "tell": 0.0}

    def iteration(seed: int) -> tuple[int, int, int]:
        asked, results = [], []
        while not results or (samples is not None
                              and sum(r.steps for r in results) < samples):
            t = time.process_time()
            asked.append(es.ask())
            parts["ask"] += time.process_time() - t
            t = time.process_time()
            results.append(evaluate_population(venv, policy, asked[-1], k, seed, horizon, gamma))
            parts["eval"] += time.process_time() - t
        n, res = (take_members(results, int(samples)) if samples is not None
                  else (len(asked[0]), results[0]))
        t = time.process_time()
        es.tell(np.concatenate(asked)[:n], res.fitness(kind))
        parts["tell"] += time.process_time() - t
        return res.steps, len(asked), n

    iteration(0)  # warm-up
    for key in parts:
        parts[key] = 0.0
    env_s[0] = 0.0
    steps = asks = members = 0
    for g in range(iterations):
        s, a, m = iteration(g + 1)
        steps, asks, members = steps + s, asks + a, members + m
    venv.close()
    measured = row.sps
    row.cpu, row.steps = parts["ask"] + parts["eval"] + parts["tell"], steps
    row.parts = {"env": env_s[0], "sampling": parts["eval"] - env_s[0],
                 "update": parts["ask"] + parts["tell"], "baseline": 0.0, "bookkeeping": 0.0}
    row.note = "at full-length episodes (a run's floor)"
    return {"measured_sps": measured, "popsize": es.popsize, "iterations": iterations,
            "asks": asks / iterations, "members": members / iterations,
            "ask_s": parts["ask"] / iterations, "tell_s": parts["tell"] / iterations,
            "eval_s": parts["eval"] / iterations}


def _cem_floor(agent: Any, opts: dict[str, Any], row: Row, horizon: int) -> dict[str, float]:
    """CEM's :func:`_batch_floor` (at the paper's setting one population of 100 full-length
    episodes is the 50,000 samples of an iteration)."""
    from policylab.blackbox.cem import CEM
    from policylab.blackbox.params import ParamView

    es = CEM(ParamView(agent.policy).get(), init_std=float(opts["init_std"]),
             popsize=int(opts["popsize"]), elite_frac=float(opts["elite_frac"]),
             extra_std=float(opts["extra_std"]),
             extra_decay_time=float(opts["extra_decay_time"]), rng=np.random.default_rng(0))
    return _batch_floor(agent, es, opts, row, horizon)


def _cma_floor(agent: Any, opts: dict[str, Any], row: Row, horizon: int) -> dict[str, float]:
    """CMA-ES's :func:`_batch_floor` at the run's dimension (with the paper protocol's batch
    criterion: 4 asks of 30 for the 100 members of 50,000 full-length steps, all told at
    once), plus ``cma``'s lazy eigendecomposition of C: one of the same strategy's, timed
    (``sm.update_now(-1)``: cma's own ``_decompose_C``, np.linalg.eigh by default, on the C of
    its timed tells) and spread over ``cma``'s gap, which counts tells — 1 / ((c1 + cμ) N 10),
    about 43 of them at N = 6,851 (so none falls in the three iterations timed), ~12
    decompositions a run of 500 batch iterations instead of ~39 in ~1,700 one-population
    generations."""
    from policylab.algos.cmaes import strategy_options
    from policylab.blackbox.cmaes import CMAES
    from policylab.blackbox.params import ParamView

    theta = ParamView(agent.policy).get()
    popsize = opts.get("popsize")
    es = CMAES(theta, sigma0=float(opts["sigma0"]),
               popsize=None if popsize is None else int(popsize),
               diagonal=bool(opts.get("diagonal", False)), rng=np.random.default_rng(0),
               options=strategy_options(opts.get("sigma_adaptation", "auto"),
                                        opts.get("samples_per_iteration")))
    extra = _batch_floor(agent, es, opts, row, horizon)
    eigh_s, gap = 0.0, float("inf")
    sm = es.es.sm
    if hasattr(sm, "lazy_update_gap"):  # the full sampler (sep-CMA keeps a diagonal)
        # the check runs at each ask: a decomposition once count_tell ≥ last + gap
        gap = float(max(math.ceil(sm.lazy_update_gap), 1))
        t = time.process_time()
        sm.update_now(-1)  # a decomposition now, whatever the gap
        eigh_s = time.process_time() - t
        row.cpu += extra["iterations"] * eigh_s / gap
        row.parts["update"] += extra["iterations"] * eigh_s / gap
    return {**extra, "dim": len(theta), "eigh_s": eigh_s, "eigh_gap": gap}


# ---------------------------------------------------------------------------- report
def _fmt_time(seconds: float) -> str:
    if not np.isfinite(seconds):
        return "?"
    return f"{seconds / 60:.1f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def report(rows: list[Row], seeds: int, workers: int) -> None:
    print(f"{'task':34s} {'algo':9s} {'steps/s':>9s}  " + "  ".join(f"{p:>11s}" for p in PARTS)
          + f"  {'per run':>9s}")
    total = 0.0
    by_algo: dict[str, float] = {}
    for r in rows:
        parts = "  ".join(f"{100 * r.parts.get(p, 0.0) / r.cpu:10.0f}%" for p in PARTS)
        print(f"{r.task:34s} {r.algo:9s} {r.sps:9.0f}  {parts}  {_fmt_time(r.run_seconds):>9s}")
        total += seeds * r.run_seconds
        by_algo[r.algo] = by_algo.get(r.algo, 0.0) + seeds * r.run_seconds
        if r.extra:
            e = r.extra
            print(f"    {r.algo} popsize {e['popsize']:.0f}: an iteration {e['asks']:.1f} ask(s), "
                  f"{e['members']:.0f} members told; ask {e['ask_s']:.2f} s, batched rollout "
                  f"{e['eval_s']:.2f} s, tell {e['tell_s']:.2f} s"
                  + (f"; one eigh {e['eigh_s']:.1f} s (N = {e['dim']:.0f}) every "
                     f"{e['eigh_gap']:.1f} iterations" if "eigh_s" in e else "")
                  + f"; steps/s and per run {r.note}; the timed first iteration(s) of "
                    f"training: {e['measured_sps']:.0f} steps/s"
                  + (f" ({e['measured_episodes']:.0f} episodes of "
                     f"{e['measured_steps'] / max(e['measured_episodes'], 1):.0f} steps on "
                     f"average, {e['measured_cpu']:.1f} CPU s, update "
                     f"{100 * e['measured_update'] / max(e['measured_cpu'], 1e-9):.0f} %)"
                     if "measured_cpu" in e else ""))
    cmaes = by_algo.get("cmaes", 0.0)
    print(f"projected: {_fmt_time(total)} of one core for {seeds} seed(s) of these cells "
          f"({_fmt_time(total - cmaes)} without CMA-ES, {_fmt_time(cmaes)} CMA-ES); "
          f"{_fmt_time(total / workers)} on {workers} workers")
    for algo, s in by_algo.items():
        print(f"  {algo:9s} {_fmt_time(s)}")


def write_speeds(rows: list[Row], path: Path = SPEEDS) -> None:
    """Rewrite the ``steps_per_second: paper:`` block of speeds.yaml with the measured
    figures, keeping entries of tasks and algorithms not measured now."""
    import yaml

    text = path.read_text()
    table = yaml.safe_load(text)
    paper = {a: dict(t) for a, t in (table["steps_per_second"].get("paper") or {}).items()}
    for r in rows:
        paper.setdefault(r.algo, {})[r.task] = int(round(r.sps))
    stamp = datetime.date.today().isoformat()
    lines = [f"  paper:                                  # 50,000 steps per iteration = 100 "
             f"copies x 500; benchmarks/paper_costs.py, {stamp}",
             f"    # CPU time pinned to one core, load average {os.getloadavg()[0]:.0f} when "
             "written; cem, cmaes: a run's floor (full-length episodes; cmaes: the lazy "
             "eigendecompositions spread over their gap); ddpg: the steps that update"]
    for algo in [a for a in COLUMNS if a in paper] + [a for a in paper if a not in COLUMNS]:
        items = ", ".join(f"{t}: {v}" for t, v in sorted(paper[algo].items()))
        lines.append(f"    {algo}: {{{items}}}")
    block = "\n".join(lines) + "\n"
    # the block runs from "  paper:" under steps_per_second to the first line indented less
    m = re.search(r"^steps_per_second:\n(?:.*\n)*?(  paper:.*\n(?:    .*\n)*)", text,
                  flags=re.M)
    if m is None:
        raise SystemExit(f"{path}: no 'steps_per_second: paper:' block to rewrite")
    new = text[:m.start(1)] + block + text[m.end(1):]
    assert yaml.safe_load(new)["steps_per_second"]["paper"] == {
        a: {t: v for t, v in paper[a].items()} for a in paper}
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(new)
    os.replace(tmp, path)  # atomic
    print(f"wrote {len(rows)} figures to {path}")


def main() -> None:
    from policylab.bench.protocol import load_protocol
    from policylab.bench.suites import suite, task_info

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default=",".join(t.id for t in suite("basic")),
                    help="comma-separated task ids (default: the basic suite)")
    ap.add_argument("--algos", default=",".join(COLUMNS), help="comma-separated columns")
    ap.add_argument("--iterations", type=int, default=2, help="timed iterations per cell")
    ap.add_argument("--cma-iterations", type=int, default=1,
                    help="CMA-ES iterations of training timed besides its floor (an early "
                         "paper-protocol iteration takes tens of seconds)")
    ap.add_argument("--protocol", default="paper")
    ap.add_argument("--seeds", type=int, default=5, help="runs per cell in the projection")
    ap.add_argument("--workers", type=int, default=2, help="cores the projection divides by")
    ap.add_argument("--write", action="store_true", help="rewrite speeds.yaml's paper block")
    ap.add_argument("--options", default="{}",
                    help='JSON overrides for the algorithms that have them, e.g. '
                         '\'{"gradient": "autograd"}\' to time the reference path')
    ap.add_argument("--versus", default=None,
                    help='JSON overrides timed against the protocol\'s own options in the same '
                         'process, each cell both ways (the override first), printing the '
                         'ratio, e.g. \'{"fit_passes": "whole"}\'; --write records the '
                         "protocol's figures only")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    torch.set_num_threads(1)
    protocol = load_protocol(args.protocol)
    tasks = [t for t in args.tasks.split(",") if t]
    algos = [a for a in args.algos.split(",") if a]
    print(f"{args.protocol} protocol, {args.iterations} timed iteration(s) per cell "
          f"({args.cma_iterations} for CMA-ES), one torch "
          f"thread, CPU affinity {sorted(os.sched_getaffinity(0))}, "
          f"load average {os.getloadavg()[0]:.1f}")
    options = json.loads(args.options)
    versus = json.loads(args.versus) if args.versus else None
    rows, ratios = [], []
    for task in tasks:
        for algo in algos:
            if not protocol.applies(task_info(task).category, algo):
                continue
            other = None
            keys = protocol.run_config(task, task_info(task).category, algo)["options"]
            if versus is not None and any(k in keys for k in versus):  # else nothing to compare
                other = measure(protocol, task, algo, args.iterations, args.cma_iterations,
                                {**options, **versus})
                print(f"  {task} {algo} {args.versus}: {other.sps:.0f} steps/s "
                      f"({other.steps} steps, {other.cpu:.1f} CPU s)", flush=True)
            row = measure(protocol, task, algo, args.iterations, args.cma_iterations, options)
            rows.append(row)
            print(f"  {task} {algo}: {row.sps:.0f} steps/s ({row.steps} steps, "
                  f"{row.cpu:.1f} CPU s)", flush=True)
            if other is not None:
                ratios.append((row, other))
    print()
    report(rows, args.seeds, args.workers)
    def upd(r: Row) -> float:  # the update's CPU seconds per 50,000 steps (an iteration)
        return r.parts.get("update", 0.0) / max(r.steps, 1) * 50_000

    if ratios:
        print(f"the protocol's options against {args.versus}, same process:")
    for row, other in ratios:
        print(f"  {row.task:34s} {row.algo:9s} {row.sps:9.0f} vs {other.sps:9.0f} steps/s "
              f"with {args.versus}: {row.sps / other.sps:.2f}x; update {upd(row):.2f} vs "
              f"{upd(other):.2f} CPU s per 50,000 steps ({upd(other) / upd(row):.2f}x)")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    if args.json:
        out = [r.__dict__ | {"sps": r.sps, "options": options} for r in rows]
        out += [o.__dict__ | {"sps": o.sps, "options": {**options, **(versus or {})}}
                for _, o in ratios]
        Path(args.json).write_text(json.dumps(out, indent=1))
    if args.write:
        if args.protocol != "paper":
            raise SystemExit("--write records the paper protocol's figures; run with "
                             "--protocol paper")
        write_speeds(rows)


if __name__ == "__main__":
    main()
