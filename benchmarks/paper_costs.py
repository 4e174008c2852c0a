"""What each column of Table 1 costs at the paper's setting, measured here: a few iterations of
every algorithm on each basic task, one process, one torch thread (pin it to one core).

    taskset -c 0 python benchmarks/paper_costs.py [--tasks rllab/CartPoleBalancing-v0,...]
        [--algos random,reinforce,...] [--iterations 2] [--seeds 5] [--workers 2] [--write]

For each (task, column) it prints env steps per CPU-second including updates (the first
iteration of each column is a warm-up that is not counted: Numba compiles the env kernels
there), where the time goes — env (inside the vector env's ``step``), sampling (acting and
rollout storage around it), baseline fit (the linear baseline's ridge fits), bookkeeping
(``run.log``, checkpoints) and update (everything else: the algorithm's own loss, optimizer,
ask/tell) — and what one run and the suite cost at that speed (``--seeds`` runs per cell, on
``--workers`` cores).

CEM's steps/s is its floor at full-length episodes — one generation of ask, the batched
population rollout of every member for the horizon (episodes kept going past their end) and
tell, timed — since a run spends nearly all of its 25 M steps there once its candidates
balance; the timed first iterations (episodes of a few dozen steps, where a generation's ask
and env reset outweigh its steps) are printed beside it. The sampling split counts
``collect`` wherever it is called from (``collect_gae`` imports it at call time).

DDPG is timed with updates from its first step (``learning_starts=0``), so its figure is the
cost of the 190,000 of its 200,000 steps that update. CMA-ES at the paper's 100-50-25 policy
(6,852 parameters on Cart-Pole) also gets its own split — ``ask`` (drawing the candidates:
O(N²) each), ``tell`` (the rank-μ update of C: O(μN²)) and one eigendecomposition of C, which
``cma`` repeats lazily every ``1 / ((c1 + cμ) N 10)`` iterations (≈ 43 here) — and its
steps/s includes that eigendecomposition spread over its gap.

``--write`` puts the measured figures into policylab/bench/speeds.yaml (``steps_per_second:
paper:``), which ``policylab bench --dry-run`` uses where a store has no finished runs.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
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
            cma_generations: int = 3, options: dict[str, Any] | None = None) -> Row:
    """Train ``algo`` for ``iterations`` iterations of the protocol's budget on ``task``
    after one warm-up iteration (not counted), and split its CPU time. CMA-ES stops after
    ``cma_generations`` generations instead (50,000 steps are dozens of its generations while
    episodes are short, each of them seconds at N = 6,852)."""
    import policylab as pl

    opts, env, full = _config(protocol, task, algo, iterations)
    opts.update({k: v for k, v in (options or {}).items() if k in opts})
    row = Row(task, algo, run_steps=int(full["options"]["total_timesteps"]))
    per_iter = int(opts["total_timesteps"]) // iterations
    if algo != "cmaes":  # CMA-ES's iteration is minutes; the env warm-up is Random's
        pl.train(algo, env, seed=1, config={**opts, "total_timesteps": per_iter}, num_threads=1)
    split = Split()
    split.install()
    cma_parts: dict[str, float] = {}
    if algo == "cmaes":
        cma_parts = _instrument_cma()
    stop = None
    if algo == "cmaes":
        def stop(run: Any) -> bool:
            return run.iteration < cma_generations
    try:
        t0 = time.process_time()
        agent = pl.train(algo, env, seed=0, config=opts, num_threads=1, callback=stop)
        row.cpu = time.process_time() - t0
    finally:
        split.uninstall()
        if algo == "cmaes":
            _uninstrument_cma()
    row.steps = int(agent.iteration_stats[-1][0])
    row.parts = dict(split.total)
    row.parts["update"] = row.cpu - sum(v for k, v in split.total.items() if k != "update")
    if algo == "cmaes":
        row.extra = _cma_eigh(agent, cma_parts, row, int(opts.get("max_episode_steps") or 500))
    if algo == "cem":
        row.extra = _cem_floor(agent, opts, row, int(opts.get("max_episode_steps") or 500))
    return row


def _cem_floor(agent: Any, opts: dict[str, Any], row: Row, horizon: int) -> dict[str, float]:
    """CEM at full-length episodes, where a run spends nearly all of its steps once its
    candidates balance (the timed first iterations play episodes of a few dozen steps, each
    generation then costs its ask and env reset more than its steps): one generation — ask,
    one batched population rollout of every member for ``horizon`` steps (episodes are kept
    going past their end: only the cost is wanted), tell — timed."""
    from policylab.blackbox.cem import CEM
    from policylab.blackbox.params import ParamView
    from policylab.blackbox.population import evaluate_population, make_population_env

    policy = agent.policy
    popsize, k = int(opts["popsize"]), int(opts.get("episodes_per_member", 1))
    es = CEM(ParamView(policy).get(), init_std=float(opts["init_std"]), popsize=popsize,
             elite_frac=float(opts["elite_frac"]), extra_std=float(opts["extra_std"]),
             extra_decay_time=float(opts["extra_decay_time"]), rng=np.random.default_rng(0))
    venv = make_population_env(agent.env_id or agent.env_factory, popsize * k, 0)
    step, env_s = venv.step, [0.0]

    def endless(actions: np.ndarray) -> Any:
        t = time.process_time()
        tr = step(actions)
        env_s[0] += time.process_time() - t
        return tr._replace(terminated=np.zeros_like(tr.terminated),
                           truncated=np.zeros_like(tr.truncated))

    venv.step = endless
    gamma = float(opts["gamma"]) if opts.get("fitness") == "discounted" else None
    evaluate_population(venv, policy, es.ask(), k, 0, horizon, gamma)  # warm-up
    gens, t_update, t_eval = 3, 0.0, 0.0
    env_s[0] = 0.0
    steps = 0
    for g in range(gens):
        t = time.process_time()
        thetas = es.ask()
        t_update += time.process_time() - t
        t = time.process_time()
        res = evaluate_population(venv, policy, thetas, k, g + 1, horizon, gamma)
        t_eval += time.process_time() - t
        steps += res.steps
        t = time.process_time()
        es.tell(thetas, res.fitness("discounted" if gamma is not None else "undiscounted"))
        t_update += time.process_time() - t
    venv.close()
    measured = row.sps
    row.cpu, row.steps = t_update + t_eval, steps
    row.parts = {"env": env_s[0], "sampling": t_eval - env_s[0], "update": t_update,
                 "baseline": 0.0, "bookkeeping": 0.0}
    row.note = "at full-length episodes (a run's floor)"
    return {"measured_sps": measured, "popsize": popsize, "generations": gens}


_CMA_PATCH: list[tuple[Any, str, Any]] = []


def _instrument_cma() -> dict[str, float]:
    from policylab.blackbox.cmaes import CMAES

    parts = {"ask": 0.0, "tell": 0.0, "iterations": 0, "popsize": 0}
    for name in ("ask", "tell"):
        fn = CMAES.__dict__[name]

        def timed(self: Any, *a: Any, _fn: Any = fn, _name: str = name, **k: Any) -> Any:
            t = time.process_time()
            parts["popsize"] = self.popsize
            try:
                return _fn(self, *a, **k)
            finally:
                parts[_name] += time.process_time() - t
                if _name == "tell":
                    parts["iterations"] += 1

        _CMA_PATCH.append((CMAES, name, fn))
        setattr(CMAES, name, timed)
    return parts


def _uninstrument_cma() -> None:
    for owner, name, fn in _CMA_PATCH:
        setattr(owner, name, fn)
    _CMA_PATCH.clear()


def _cma_eigh(agent: Any, parts: dict[str, float], row: Row, horizon: int) -> dict[str, float]:
    """One eigendecomposition of a dense N×N covariance like cma's (np.linalg.eigh on a
    symmetric positive-definite matrix near the identity), timed, and cma's lazy gap."""
    from policylab.blackbox.params import ParamView

    n = ParamView(agent.policy).dim
    rng = np.random.default_rng(0)
    g = rng.standard_normal((n, n))
    C = np.eye(n) + (0.01 / np.sqrt(n)) * (g + g.T)
    del g
    t = time.process_time()
    np.linalg.eigh(C)
    eigh_s = time.process_time() - t
    del C
    import cma

    probe = cma.CMAEvolutionStrategy(np.zeros(n), 1.0, {"verbose": -9, "seed": 1,
                                                       "CMA_diagonal": False})
    gap = float(probe.sm.lazy_update_gap)
    del probe
    row_steps = row.steps
    its = max(int(parts["iterations"]), 1)
    gen_s = (parts["ask"] + parts["tell"]) / its  # the strategy's own cost per generation
    # a run's floor: every episode its full horizon, popsize x horizon steps a generation. The
    # timed generations' episodes were short (random policies fail fast), so the env and the
    # batched forward are timed here over full-length steps of the population env
    popsize = int(parts["popsize"])
    env_s, act_s = _population_step_cost(agent, popsize, horizon)
    full = popsize * horizon
    per_gen = gen_s + eigh_s / gap + horizon * (env_s + act_s)
    row.cpu, row.steps = per_gen, full  # steps/s at that floor
    row.parts = {"env": horizon * env_s, "sampling": horizon * act_s,
                 "update": gen_s + eigh_s / gap, "baseline": 0.0, "bookkeeping": 0.0}
    row.note = "at full-length episodes (a run's floor)"
    return {"dim": n, "ask_s": parts["ask"] / its, "tell_s": parts["tell"] / its,
            "eigh_s": eigh_s, "eigh_gap": gap, "popsize": popsize,
            "measured_steps_per_generation": row_steps / its, "generations": its}


def _population_step_cost(agent: Any, popsize: int, steps: int) -> tuple[float, float]:
    """CPU seconds of one step of the ``popsize``-copy population env (autoresetting) and of
    one batched forward of ``popsize`` members, averaged over ``steps`` steps."""
    from policylab.blackbox.params import ParamView
    from policylab.blackbox.population import make_population_env
    from policylab.blackbox.recurrent_population import make_population

    policy = agent.policy
    theta = ParamView(policy).get()
    rng = np.random.default_rng(0)
    pop = make_population(policy, theta + rng.standard_normal((popsize, len(theta))))
    venv = make_population_env(agent.env_id or agent.env_factory, popsize, 0)
    obs = venv.reset(seed=0)
    act = pop.act(obs)
    t = time.process_time()
    for _ in range(steps):
        act = pop.act(obs)
    act_s = (time.process_time() - t) / steps
    t = time.process_time()
    for _ in range(steps):
        obs = venv.step(act).obs
    env_s = (time.process_time() - t) / steps
    venv.close()
    return env_s, act_s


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
        if r.extra and r.algo == "cem":
            print(f"    cem popsize {r.extra['popsize']:.0f}: steps/s and per run {r.note}; "
                  f"the timed first iterations (short episodes): "
                  f"{r.extra['measured_sps']:.0f} steps/s")
        elif r.extra:
            e = r.extra
            print(f"    cmaes N={e['dim']:.0f}, popsize {e['popsize']:.0f}: a generation's ask "
                  f"{e['ask_s']:.2f} s + tell {e['tell_s']:.2f} s; one eigh {e['eigh_s']:.1f} s "
                  f"every {e['eigh_gap']:.1f} generations; steps/s and per run {r.note} "
                  f"(the {e['generations']:.0f} timed generations played "
                  f"{e['measured_steps_per_generation']:.0f} steps each)")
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
    from policylab.bench.suites import suite

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default=",".join(t.id for t in suite("basic")),
                    help="comma-separated task ids (default: the basic suite)")
    ap.add_argument("--algos", default=",".join(COLUMNS), help="comma-separated columns")
    ap.add_argument("--iterations", type=int, default=2, help="timed iterations per cell")
    ap.add_argument("--cma-generations", type=int, default=3,
                    help="timed CMA-ES generations (its iterations are seconds each)")
    ap.add_argument("--protocol", default="paper")
    ap.add_argument("--seeds", type=int, default=5, help="runs per cell in the projection")
    ap.add_argument("--workers", type=int, default=2, help="cores the projection divides by")
    ap.add_argument("--write", action="store_true", help="rewrite speeds.yaml's paper block")
    ap.add_argument("--options", default="{}",
                    help='JSON overrides for the algorithms that have them, e.g. '
                         '\'{"gradient": "autograd"}\' to time the reference path')
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args()
    torch.set_num_threads(1)
    protocol = load_protocol(args.protocol)
    tasks = [t for t in args.tasks.split(",") if t]
    algos = [a for a in args.algos.split(",") if a]
    print(f"{args.protocol} protocol, {args.iterations} timed iteration(s) per cell "
          f"({args.cma_generations} generations for CMA-ES), one torch "
          f"thread, CPU affinity {sorted(os.sched_getaffinity(0))}, "
          f"load average {os.getloadavg()[0]:.1f}")
    rows = []
    for task in tasks:
        for algo in algos:
            if not protocol.applies(__import__("policylab.bench.suites", fromlist=["x"])
                                    .task_info(task).category, algo):
                continue
            row = measure(protocol, task, algo, args.iterations, args.cma_generations,
                          json.loads(args.options))
            rows.append(row)
            print(f"  {task} {algo}: {row.sps:.0f} steps/s ({row.steps} steps, "
                  f"{row.cpu:.1f} CPU s)", flush=True)
    print()
    report(rows, args.seeds, args.workers)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps([r.__dict__ | {"sps": r.sps} for r in rows],
                                              indent=1))
    if args.write:
        if args.protocol != "paper":
            raise SystemExit("--write records the paper protocol's figures; run with "
                             "--protocol paper")
        write_speeds(rows)


if __name__ == "__main__":
    main()
