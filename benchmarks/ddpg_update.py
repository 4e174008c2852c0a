"""DDPG at the paper's setting: the autograd update against policylab.fast.ddpg's, one process.

    taskset -c 0 python benchmarks/ddpg_update.py [--steps 2000] [--rounds 2] [--profile]

Trains DDPG as ``policylab bench --protocol paper`` runs it on rllab Cart-Pole Balancing (the
duan2016-ddpg preset under the paper protocol: 400-300 ReLU actor and critic, batch 32, one
update per env step, τ 0.001, Adam 1e-3 for both, rewards × 0.1, OU noise), with updates from
the first step (``learning_starts=0``), ``--steps`` env steps per measurement after one
uncounted warm-up run, alternating ``update='autograd'``, ``'auto'`` (the written-out torch
step, bit for bit) and ``'numpy'`` (the same passes in NumPy) for ``--rounds`` rounds; prints
env steps per CPU-second, the ratios, and the floor: the step's ten 32 × 400 × 300 matrix
products (five forwards, five backward products) timed alone, through torch (MKL, the
reproducible branch policylab.numerics selects) and through NumPy (OpenBLAS). ``--profile``
prints a cProfile split of one run of each path instead.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

TASK = "rllab/CartPoleBalancing-v0"


def paper_config() -> tuple[dict, object]:
    from paper_costs import _config

    from policylab.bench.protocol import load_protocol

    opts, env, _ = _config(load_protocol("paper"), TASK, "ddpg", 200)
    return {**opts, "learning_starts": 0}, env


def floor_seconds(n: int = 500, numpy: bool = False) -> float:
    """One step's ten 400 × 300 products at batch 32 (the arithmetic no path avoids)."""
    x, w, d = torch.randn(32, 400), torch.randn(300, 400), torch.randn(32, 300)
    ops = [lambda: torch.mm(x, w.t()), lambda: torch.mm(d.t(), x), lambda: torch.mm(d, w)]
    if numpy:
        xn, wn, dn = x.numpy(), w.numpy(), d.numpy()
        ops = [lambda: xn @ wn.T, lambda: dn.T @ xn, lambda: dn @ wn]
    counts = (5, 2, 3)  # forwards; weight gradients (critic, actor); input gradients
    total = 0.0
    for op, c in zip(ops, counts):
        for _ in range(50):
            op()
        t0 = time.process_time()
        for _ in range(n):
            op()
        total += c * (time.process_time() - t0) / n
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    import policylab as pl

    torch.set_num_threads(1)
    opts, env = paper_config()
    cfg = {**opts, "total_timesteps": args.steps, "log_interval": 1000}
    pl.train("ddpg", env, seed=1, config={**cfg, "total_timesteps": 1000}, num_threads=1)
    if args.profile:
        for mode in ("autograd", "auto", "numpy"):
            pr = cProfile.Profile()
            pr.enable()
            pl.train("ddpg", env, seed=0, config={**cfg, "update": mode}, num_threads=1)
            pr.disable()
            print(f"--- update={mode}")
            pstats.Stats(pr).sort_stats("tottime").print_stats(18)
        return
    sps: dict[str, list[float]] = {"autograd": [], "auto": [], "numpy": []}
    for _ in range(args.rounds):
        for mode in sps:
            t0 = time.process_time()
            pl.train("ddpg", env, seed=0, config={**cfg, "update": mode}, num_threads=1)
            sps[mode].append(args.steps / (time.process_time() - t0))
    print(f"DDPG, paper setting, {TASK}, {args.steps} steps per run, env steps per CPU-second")
    for mode, v in sps.items():
        print(f"  update={mode:9s} " + ", ".join(f"{s:,.0f}" for s in v))
    mean = {k: sum(v) / len(v) for k, v in sps.items()}
    print(f"  ratio auto / autograd: {mean['auto'] / mean['autograd']:.2f}x, "
          f"numpy / autograd: {mean['numpy'] / mean['autograd']:.2f}x")
    for name, np_ in (("torch/MKL", False), ("NumPy/OpenBLAS", True)):
        fl = floor_seconds(numpy=np_)
        print(f"  floor, {name} (ten 32x400x300 products alone): {fl * 1e3:.2f} ms a step = "
              f"{1 / fl:,.0f} steps/s ({10 * 2 * 32 * 400 * 300 / fl / 1e9:.0f} GFLOP/s)")


if __name__ == "__main__":
    main()
