"""What the reproducible numerics cost: the same workloads under POLICYLAB_NUMERICS=reproducible
(MKL's compatible, strict CNR path; ATen and oneDNN capped at AVX2; policylab/numerics.py) and
=native (every library's own dispatch), in alternating subprocesses pinned to one core.

    python benchmarks/numerics_cost.py                 # all workloads, 3 rounds
    python benchmarks/numerics_cost.py --rounds 5 --only ppo,gemm

A library's code path is fixed when it first runs, so each measurement is its own process; the
rounds alternate the modes so that drift of a shared machine hits both alike, and the table
reports the fastest round of each (seconds) and their ratio.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

WORKLOADS = {
    # name: (what, code run in a fresh process; prints seconds)
    "gemm-small": ("64-64 MLP layer, batch 256 (x2000)", """
import time, torch; torch.set_num_threads(1)
a, b = torch.randn(256, 64), torch.randn(64, 64)
for _ in range(50): a @ b
t = time.perf_counter()
for _ in range(2000): a @ b
print(time.perf_counter() - t)"""),
    "gemm-paper": ("100-50-25 policy forward, batch 50,000 (x20)", """
import time, torch; torch.set_num_threads(1)
net = torch.nn.Sequential(torch.nn.Linear(4, 100), torch.nn.Tanh(), torch.nn.Linear(100, 50),
                          torch.nn.Tanh(), torch.nn.Linear(50, 25), torch.nn.Tanh(),
                          torch.nn.Linear(25, 1))
x = torch.randn(50000, 4)
with torch.no_grad():
    net(x)
    t = time.perf_counter()
    for _ in range(20): net(x)
print(time.perf_counter() - t)"""),
    "ppo": ("PPO on CartPole-v1, defaults, 20,000 steps", """
import time, policylab as pl
t = time.perf_counter()
pl.train("ppo", "CartPole-v1", total_timesteps=20000, seed=0)
print(time.perf_counter() - t)"""),
    "trpo-paper": ("TRPO, paper protocol, Cart-Pole Balancing, 2 iterations of 50,000", """
import time, policylab as pl
from policylab.bench.protocol import load_protocol
cfg = load_protocol("paper").run_config("rllab/CartPoleBalancing-v0", "basic", "trpo")
opts = dict(cfg["options"]); opts["total_timesteps"] = 2 * 50000
t = time.perf_counter()
pl.train("trpo", cfg["env"], seed=0, config=opts)
print(time.perf_counter() - t)"""),
}


def measure(code: str, mode: str, core: str) -> float:
    env = {**os.environ, "POLICYLAB_NUMERICS": mode}
    # policylab's import pins the libraries; the microbenchmarks import it first for the same
    prog = "import policylab\n" + code
    cmd = ["taskset", "-c", core, sys.executable, "-c", prog]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", default=",".join(WORKLOADS))
    ap.add_argument("--core", default="0", help="the core to pin to (taskset -c)")
    args = ap.parse_args()
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    print("| workload | reproducible s | native s | ratio |\n|---|---|---|---|")
    for name in names:
        what, code = WORKLOADS[name]
        best = {"reproducible": float("inf"), "native": float("inf")}
        for _ in range(args.rounds):
            for mode in ("reproducible", "native"):
                best[mode] = min(best[mode], measure(code, mode, args.core))
        r, n = best["reproducible"], best["native"]
        print(f"| {what} | {r:.3f} | {n:.3f} | {r / n:.2f}× |", flush=True)


if __name__ == "__main__":
    main()
