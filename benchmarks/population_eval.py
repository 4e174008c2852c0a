"""Candidate-steps per second: batched population evaluation vs a plain loop over members.

A black-box method evaluates P parameter vectors per iteration. For each task, population
size P and population centre this times, on the same P candidates θ = θ_c + σ·N(0, I) of a
:class:`~policylab.blackbox.population.DeterministicPolicy`:

- ``batched``  :func:`~policylab.blackbox.population.evaluate_population`: one vector env of P
               copies, one batched forward per step for all members, loop until every
               copy's episode has ended;
- ``loop``     :func:`~policylab.blackbox.population.evaluate_members`: member after member,
               a 1-copy env and an unbatched forward per step (the way a naive ES evaluates).

Centres (``--centers``): ``init`` is a freshly initialised policy (σ = 0.5: mostly short,
unequal CartPole episodes — the batched loop runs until its longest member ends (``max len``
steps of all P copies), the worst case for batching); ``trained`` is the mean of a short CEM
run on the task (σ = 0.1: what a population looks like once learning works; on CartPole most
members then play the full 500 steps).

``lockstep`` is P · mean len / max len, the ratio if one batched step cost what one step of the
plain loop costs. The batched loop takes ``max len`` sequential steps, and its late, nearly
empty ones still cost about one member's step each, so where episode lengths are very unequal
(fresh CartPole policies) its ratio stays near this figure however the steps are trimmed.

A candidate-step is one step of one member's episode (Σ episode lengths; the batched run's
extra steps of copies that already finished are not counted — they are its overhead). The loop
rate does not depend on P, so for large P only the first ``--loop-members`` members are timed.

Usage: ``python benchmarks/population_eval.py [--sizes 10 100 1000] [--envs CartPole-v1
Pendulum-v1] [--centers init trained] [--hidden 32 32] [--repeats 3] [--loop-members 200]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import policylab as pl
from policylab.blackbox.params import ParamView
from policylab.blackbox.population import (
    DeterministicPolicy,
    evaluate_members,
    evaluate_population,
    make_population_env,
)
from policylab.envs import make_vec

SIGMA = {"init": 0.5, "trained": 0.1}
"""Spread of the candidates around each centre."""


def _time(fn, repeats: int) -> tuple[float, int]:
    """Best wall time of ``repeats`` calls of ``fn() -> steps`` and the steps of one call."""
    best, steps = float("inf"), 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps = fn()
        best = min(best, time.perf_counter() - t0)
    return best, steps


def centre(env_id: str, kind: str, hidden: tuple[int, ...], train_steps: int,
           seed: int = 0) -> tuple[DeterministicPolicy, np.ndarray]:
    """The policy architecture and θ_c: its initial weights, or a short CEM run's mean."""
    if kind == "trained":
        agent = pl.train("cem", env_id, total_timesteps=train_steps, seed=seed, hidden=hidden)
        policy = agent.policy
    else:
        probe = make_vec(env_id, num_envs=1)
        torch.manual_seed(seed)
        policy = DeterministicPolicy(probe.single_observation_space,
                                     probe.single_action_space, hidden)
        probe.close()
    return policy, ParamView(policy).get()


def bench(env_id: str, P: int, policy: DeterministicPolicy, theta_c: np.ndarray, sigma: float,
          repeats: int, loop_members: int, seed: int = 0) -> dict[str, float]:
    view = ParamView(policy)
    rng = np.random.default_rng(seed)
    thetas = theta_c + sigma * rng.standard_normal((P, view.dim))
    venv = make_population_env(env_id, P, seed)

    lengths: list[int] = []

    def batched() -> int:
        res = evaluate_population(venv, policy, thetas, 1, seed=seed)
        lengths[:] = [int(res.episode_lengths.max())]
        return res.steps

    m = min(P, loop_members)

    def loop() -> int:
        return evaluate_members(env_id, policy, thetas[:m], 1, seed=seed).steps

    tb, sb = _time(batched, repeats)
    tl, sl = _time(loop, max(1, repeats if m <= 100 else 1))
    venv.close()
    rb, rl = sb / tb, sl / tl
    return {"batched": rb, "loop": rl, "ratio": rb / rl, "steps": sb, "seconds": tb,
            "mean_len": sb / P, "max_len": lengths[0]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--envs", nargs="+", default=["CartPole-v1", "Pendulum-v1"])
    ap.add_argument("--centers", nargs="+", default=["init", "trained"],
                    choices=["init", "trained"])
    ap.add_argument("--hidden", type=int, nargs="*", default=[32, 32])
    ap.add_argument("--train-steps", type=int, default=300_000,
                    help="CEM budget of the 'trained' centre")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many timings")
    ap.add_argument("--loop-members", type=int, default=200,
                    help="members the plain loop times (its rate does not depend on P)")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    hidden = tuple(args.hidden)
    print(f"policy: MLP {hidden} tanh; one episode per member; torch threads {args.threads}")
    print(f"{'env':12s} {'centre':8s} {'P':>5s} {'mean len':>8s} {'max len':>7s} "
          f"{'batched steps/s':>16s} "
          f"{'loop steps/s':>13s} {'ratio':>7s} {'lockstep':>8s}")
    for env_id in args.envs:
        for kind in args.centers:
            policy, theta_c = centre(env_id, kind, hidden, args.train_steps)
            sigma = SIGMA[kind]
            for P in args.sizes:
                r = bench(env_id, P, policy, theta_c, sigma, args.repeats, args.loop_members)
                print(f"{env_id:12s} {kind:8s} {P:5d} {r['mean_len']:8.1f} {r['max_len']:7d} "
                      f"{r['batched']:16,.0f} {r['loop']:13,.0f} {r['ratio']:6.1f}× "
                      f"{P * r['mean_len'] / r['max_len']:7.1f}×",
                      flush=True)


if __name__ == "__main__":
    main()
