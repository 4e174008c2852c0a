"""A lead of the paper reproduction (issue 25): does rllab's policy initialisation explain
Mountain Car's TRPO cell sitting a little below the paper's?

    python benchmarks/paper_init_lead.py [--task ID] [--seeds 0-3] [--iterations 14]

Our TRPO at the paper protocol plateaus on Mountain Car at ≈ −57 from iteration ~15 on; the
run's metric (the mean of the iterations' average returns) is then decided by how fast the
first iterations leave the random policy's ≈ −414. rllab's GaussianMLPPolicy (450f0f7) builds
its mean network with Lasagne's GlorotUniform weights (hidden and output) and zero biases;
policylab's MLPs are orthogonal (gain √2 hidden, 0.01 output). This trains the paper protocol's
TRPO for the first ``--iterations`` iterations of each seed under both initialisations (the
orthogonal one is exactly the bench run's) and prints the sum and the mean of the iterations'
average returns, per seed and overall.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch
from torch import nn


def glorot_(policy: nn.Module) -> None:
    """rllab's GaussianMLPPolicy mean network: GlorotUniform weights U(±√(6/(fan_in+fan_out)))
    on every linear layer of the actor, zero biases (the log-std parameter is left alone)."""
    with torch.no_grad():
        for name, m in policy.named_modules():
            if isinstance(m, nn.Linear) and "critic" not in name:
                bound = math.sqrt(6.0 / (m.in_features + m.out_features))
                m.weight.uniform_(-bound, bound)
                m.bias.zero_()


def first_iterations(task: str, seed: int, iterations: int, init: str) -> list[float]:
    """The average return of each of the first ``iterations`` iterations of the paper
    protocol's TRPO on ``task`` with ``seed``."""
    import policylab as pl
    from policylab.algos import trpo
    from policylab.bench.protocol import load_protocol
    from policylab.bench.runner import _make_env
    from policylab.bench.suites import task_info

    cfg = load_protocol("paper").run_config(task, task_info(task).category, "trpo")
    opts = dict(cfg["options"])
    per_iter = int(opts["num_envs"]) * int(opts["num_steps"])
    real = trpo.build_policy

    def build(*a, **kw):  # type: ignore[no-untyped-def]
        policy = real(*a, **kw)
        if init == "glorot":
            glorot_(policy)
        return policy

    trpo.build_policy = build
    try:
        agent = pl.train("trpo", _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"]),
                         seed=seed, config={**opts, "total_timesteps": per_iter * iterations},
                         num_threads=1)
    finally:
        trpo.build_policy = real
    return [s / n for _, s, n, *_ in agent.iteration_stats if n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="rllab/MountainCar-v0")
    ap.add_argument("--seeds", default="0-3")
    ap.add_argument("--iterations", type=int, default=14)
    args = ap.parse_args()
    from policylab.bench.runner import parse_seeds

    seeds = parse_seeds(args.seeds)
    print(f"TRPO, paper protocol, {args.task}, first {args.iterations} iterations: "
          "sum (mean) of the iterations' average returns")
    for init in ("orthogonal", "glorot"):
        sums = []
        for s in seeds:
            r = first_iterations(args.task, s, args.iterations, init)
            sums.append(sum(r))
            print(f"  {init:10s} seed {s}: {sum(r):9.1f} ({np.mean(r):7.1f}); "
                  f"first {r[0]:.1f}, last {r[-1]:.1f}", flush=True)
        print(f"  {init:10s} mean of the seeds' sums {np.mean(sums):9.1f} ± {np.std(sums):.1f}")


if __name__ == "__main__":
    main()
