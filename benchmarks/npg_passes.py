"""TNPG's and TRPO's full-batch passes in torch and in NumPy (``passes='torch' | 'numpy'``,
policylab/fast/npg.py) at the paper's setting, side by side in one process run:

    taskset -c 0 python benchmarks/npg_passes.py [--tasks ...] [--algos tnpg,trpo] [--rounds 2]

1. env steps per CPU-second of whole training iterations, both paths alternated ``--rounds``
   times per cell (benchmarks/paper_costs.py's measurement: one warm-up iteration, then
   ``--iterations`` timed, with its split), and the ratio of the best of each;
2. the passes themselves on one paper batch (50,000 samples of the 100-50-25 tanh policy, F on
   a 10% draw): the surrogate's gradient at θ_old, one Fisher-vector product, one surrogate + KL
   evaluation, a whole TNPG step — best of 5, CPU time.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import paper_costs  # noqa: E402  (the measurement this compares with)

PATHS = ("torch", "numpy")


def _with_passes(passes: str):
    """paper_costs._config with ``passes`` added to the options (measure() keeps only the
    options a protocol already sets)."""
    base = paper_costs.__dict__.get("_orig_config") or paper_costs._config
    paper_costs._orig_config = base

    def config(*a, **k):
        opts, env, full = base(*a, **k)
        return {**opts, "passes": passes}, env, full

    return config


def whole_iterations(protocol, tasks, algos, iterations: int, rounds: int) -> None:
    print(f"{'task':30s} {'algo':5s} {'torch':>9s} {'numpy':>9s} {'ratio':>6s}   "
          "update share torch -> numpy")
    for task in tasks:
        for algo in algos:
            best: dict[str, paper_costs.Row] = {}
            for _ in range(rounds):
                for passes in PATHS:
                    paper_costs._config = _with_passes(passes)
                    row = paper_costs.measure(protocol, task, algo, iterations)
                    if passes not in best or row.sps > best[passes].sps:
                        best[passes] = row
            t, n = best["torch"], best["numpy"]
            share = [100 * r.parts["update"] / r.cpu for r in (t, n)]
            print(f"{task:30s} {algo:5s} {t.sps:9.0f} {n.sps:9.0f} {n.sps / t.sps:6.2f}   "
                  f"{share[0]:.0f}% -> {share[1]:.0f}%", flush=True)
    paper_costs._config = paper_costs._orig_config


def _best(fn, n: int = 5) -> float:
    times = []
    for _ in range(n):
        t = time.process_time()
        fn()
        times.append(time.process_time() - t)
    return min(times)


def passes_alone(protocol, task: str) -> None:
    """Each pass on one batch collected by the paper's TNPG at its initial policy."""
    import policylab as pl
    from policylab.algos import tnpg, trpo
    from policylab.config import build_config
    from policylab.fast.npg import NumpyPasses
    from policylab.nn.fisher import closed_form_fvp
    from policylab.optim.trust_region import flat_grad, flat_params, set_flat_params

    opts, env, _ = paper_costs._config(protocol, task, "tnpg", 1)
    cap = {}
    step = tnpg.policy_step

    def spy(cfg, policy, obs, act, adv):
        cap.update(cfg=cfg, policy=copy.deepcopy(policy), obs=obs, act=act, adv=adv)
        return step(cfg, policy, obs, act, adv)

    tnpg.policy_step = spy
    try:
        pl.train("tnpg", env, seed=0, config=opts, num_threads=1)
    finally:
        tnpg.policy_step = step
    policy, obs, act, adv = cap["policy"], cap["obs"], cap["act"], cap["adv"]
    params = policy.actor_parameters()
    theta0 = flat_params(params)
    torch.manual_seed(0)
    obs_f = trpo.fisher_rows(obs, 0.1)
    v = torch.randn_like(theta0)

    def torch_grad():
        with torch.no_grad():
            old = trpo.frozen(policy.dist(obs))
        flat_grad(trpo.surrogate(policy.dist(obs).log_prob(act), old.log_prob(act), adv),
                  params)

    fast = NumpyPasses.build(policy, obs, act, adv)
    fast.set_fisher_rows(obs_f)
    cf = closed_form_fvp(policy, obs_f, params, 1e-5)
    with torch.no_grad():
        old = trpo.frozen(policy.dist(obs))
        logp_old = old.log_prob(act)

    def torch_eval():
        with torch.no_grad():
            d = policy.dist(obs)
            float(trpo.surrogate(d.log_prob(act), logp_old, adv))
            float(trpo.mean_kl(old, d))

    def numpy_grad():
        f = NumpyPasses.build(policy, obs, act, adv)
        f.gradient()

    def whole(passes: str):
        cfg = build_config(tnpg.Config, {**{k: v for k, v in opts.items()
                                            if k in tnpg.Config.__dataclass_fields__},
                                         "passes": passes})

        def run():
            set_flat_params(params, theta0)
            tnpg.policy_step(cfg, policy, obs, act, adv)
        return run

    rows = [("gradient of L at θ_old (50,000 rows)", torch_grad, numpy_grad),
            ("one Fisher-vector product (5,000 rows)", lambda: cf(v), lambda: fast.fvp(v, 1e-5)),
            ("L and KL of one candidate (50,000 rows)", torch_eval, fast.evaluate),
            ("a whole TNPG step", whole("torch"), whole("numpy"))]
    print(f"\npasses on one paper batch ({task}, {obs.shape[0]} rows, F on {obs_f.shape[0]}), "
          "CPU ms, best of 5")
    print(f"{'pass':42s} {'torch':>8s} {'numpy':>8s} {'ratio':>6s}")
    for name, t_fn, n_fn in rows:
        t, n = _best(t_fn), _best(n_fn)
        print(f"{name:42s} {1e3 * t:8.1f} {1e3 * n:8.1f} {t / n:6.2f}")
    set_flat_params(params, theta0)


def main() -> None:
    from policylab.bench.protocol import load_protocol

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="rllab/CartPoleBalancing-v0,rllab/MountainCar-v0")
    ap.add_argument("--algos", default="tnpg,trpo")
    ap.add_argument("--iterations", type=int, default=2, help="timed iterations per cell")
    ap.add_argument("--rounds", type=int, default=2, help="alternations of the two paths")
    ap.add_argument("--no-passes", action="store_true", help="skip the per-pass timings")
    args = ap.parse_args()
    torch.set_num_threads(1)
    protocol = load_protocol("paper")
    print(f"paper protocol, {args.iterations} timed iterations per cell, best of "
          f"{args.rounds} alternated rounds per path, one torch thread, CPU affinity "
          f"{sorted(os.sched_getaffinity(0))}, load average {os.getloadavg()[0]:.1f}")
    tasks = [t for t in args.tasks.split(",") if t]
    whole_iterations(protocol, tasks, [a for a in args.algos.split(",") if a],
                     args.iterations, args.rounds)
    if not args.no_passes:
        passes_alone(protocol, tasks[0])
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
