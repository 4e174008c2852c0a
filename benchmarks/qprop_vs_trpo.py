"""Q-Prop against TRPO on Pendulum-v1: training episodes (env steps, seconds) to reach −300.

    python benchmarks/qprop_vs_trpo.py --seeds 0-4
    python benchmarks/qprop_vs_trpo.py --seeds 0-4 --setting ipg --trpo-steps 250,125
    python benchmarks/qprop_vs_trpo.py --seeds 1 --set eta=fixed --out rows.json

Per seed, in this process one after the other: Q-Prop with its defaults (``--setting ipg``:
plus ``SETTINGS["ipg"]``, IPG's off-policy form), then TRPO with the same settings — every
field the two configs share (batch, γ, GAE λ, δ, policy, observation and reward normalization,
budget) is taken from Q-Prop's, so the only difference is the off-policy critic and what it
feeds the step. ``--trpo-steps 250,125`` runs TRPO once per ``num_steps`` (batch 4 × that)
with everything else shared, and the ratio is taken against TRPO's best of them: the batch with
the fewest episodes over all seeds (and, printed too, the per-seed fewest). ``--set KEY=VALUE``
(YAML) overrides both, ``--qprop-set`` Q-Prop only. After every ``--eval-every`` env steps (at
the end of an iteration) the policy's mean over 20 deterministic episodes
(``evaluate(20, seed=123)``) is compared with the target; the run stops at the first evaluation
that reaches it (``--full``: trains on). The episodes counted are the training episodes finished
by then, the seconds the training time without the evaluations. Prints a row per seed and the
ratio TRPO / Q-Prop (> 1: Q-Prop needed fewer); ``--out`` writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import yaml

# Q-Prop overrides on top of its defaults. "ipg": IPG's off-policy form (Gu et al. 2017b,
# Algorithm 1) — the ν term on replay states — with half of the step from it, 4 × 125-step
# batches (twice the trust-region steps per sample), one critic step per sample (rllab++'s
# ratio) and the critic of clipped actions. The shared field (num_steps) goes to TRPO too.
SETTINGS: dict[str, dict] = {
    "defaults": {},
    "ipg": dict(nu=0.5, ipg_states="replay", num_steps=125, qf_updates_ratio=1.0,
                qf_clip_actions=True),
}


def shared_settings(overrides: dict) -> tuple[dict, dict]:
    """(Q-Prop's keyword arguments, TRPO's): TRPO gets every Q-Prop default it also has."""
    import dataclasses

    from policylab.algos import qprop, trpo

    cfg = qprop.Config()
    q = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    t_fields = {f.name for f in dataclasses.fields(trpo.Config)}
    t = {k: v for k, v in q.items() if k in t_fields}
    t.update({k: v for k, v in overrides.items() if k in t_fields})
    return dict(overrides), t


def reach(algo: str, seed: int, kw: dict, target: float, eval_every: int, full: bool) -> dict:
    """Train ``algo`` on Pendulum-v1; the first evaluation ≥ target and the curve."""
    import numpy as np

    import policylab as pl

    curve: list[tuple[int, float]] = []
    hit: dict = {}

    def cb(run) -> bool:
        if run.timesteps - (curve[-1][0] if curve else 0) < eval_every and not run.done:
            return True
        m = float(np.mean(run.make_agent().evaluate(n_episodes=20, seed=123)))
        curve.append((run.timesteps, m))
        if m >= target and not hit:
            stats = run.iteration_stats  # [timesteps, Σ returns, episodes, training seconds]
            hit.update(steps=run.timesteps, episodes=int(sum(s[2] for s in stats)),
                       seconds=float(stats[-1][3]))
        return full or not hit

    pl.train(algo, "Pendulum-v1", seed=seed, num_threads=1, callback=cb, **kw)
    return {"algo": algo, "seed": seed, "episodes": hit.get("episodes"),
            "steps": hit.get("steps"), "seconds": hit.get("seconds"),
            "best": max((m for _, m in curve), default=math.nan), "curve": curve}


def fmt(r: dict) -> str:
    if r["episodes"] is None:
        return f"not reached (best {r['best']:.1f})"
    return f"{r['episodes']:4d} episodes {r['steps']:7,d} steps {r['seconds']:6.1f} s"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,2")
    p.add_argument("--target", type=float, default=-300.0)
    p.add_argument("--eval-every", type=int, default=4_000,
                   help="env steps between evaluations (rounded up to an iteration)")
    p.add_argument("--full", action="store_true", help="train the whole budget")
    p.add_argument("--setting", choices=sorted(SETTINGS), default="defaults",
                   help="Q-Prop's overrides (shared fields go to TRPO too)")
    p.add_argument("--trpo-steps", default="",
                   help="TRPO's num_steps values, e.g. 250,125 (default: Q-Prop's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override both (YAML value)")
    p.add_argument("--qprop-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override Q-Prop only")
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    parse = lambda kvs: {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in kvs)}  # noqa: E731
    both = {**SETTINGS[args.setting], **parse(args.set)}
    q_kw, t_kw = shared_settings(both)
    q_kw.update(parse(args.qprop_set))
    t_steps = [int(x) for x in args.trpo_steps.split(",") if x] or [t_kw["num_steps"]]
    if "-" in args.seeds:
        lo, hi = (int(x) for x in args.seeds.split("-"))
        seeds = list(range(lo, hi + 1))
    else:
        seeds = [int(x) for x in args.seeds.split(",")]
    rows = []
    print(f"Pendulum-v1, target {args.target:g}; Q-Prop {q_kw}; TRPO num_steps {t_steps}, "
          f"shared settings {t_kw}", flush=True)
    for seed in seeds:
        q = reach("qprop", seed, q_kw, args.target, args.eval_every, args.full)
        ts = {n: reach("trpo", seed, {**t_kw, "num_steps": n}, args.target, args.eval_every,
                       args.full) for n in t_steps}
        rows.append({"seed": seed, "qprop": q, "trpo": {str(n): t for n, t in ts.items()}})
        print(f"seed {seed}: Q-Prop {fmt(q)} | " + " | ".join(
            f"TRPO 4×{n} {fmt(t)}" for n, t in ts.items()), flush=True)
        if args.full:
            for r in (q, *ts.values()):
                print(f"  {r['algo']:5s} " + " ".join(f"{s // 1000}k:{m:.0f}" for s, m in
                                                      r["curve"]), flush=True)
    inf = float("inf")
    eps = lambda r: r["episodes"] if r["episodes"] is not None else inf  # noqa: E731
    totals = {n: sum(eps(r["trpo"][str(n)]) for r in rows) for n in t_steps}
    best = min(t_steps, key=lambda n: totals[n])
    print("TRPO episodes over the seeds: " + ", ".join(
        f"4×{n}: {totals[n]:g}" for n in t_steps) + f"; best batch 4×{best}", flush=True)
    for label, pick in (("best batch", lambda r: eps(r["trpo"][str(best)])),
                        ("per-seed best", lambda r: min(eps(t) for t in r["trpo"].values()))):
        ratios = [pick(r) / eps(r["qprop"]) if eps(r["qprop"]) > 0 else math.nan
                  for r in rows]
        fewer = sum(eps(r["qprop"]) < pick(r) for r in rows)
        done = sorted(x for x in ratios if math.isfinite(x) and x > 0)
        print(f"against TRPO's {label}: Q-Prop needed fewer episodes on {fewer}/{len(rows)} "
              f"seeds; TRPO/Q-Prop episodes " + ", ".join(f"{x:.2f}" for x in ratios)
              + (f"; median {done[len(done) // 2]:.2f}" if done else ""), flush=True)
        for r, x in zip(rows, ratios):
            key = "ratio_episodes_" + label.replace(" ", "_").replace("-", "_")
            r[key] = x if math.isfinite(x) else None
    if args.out:
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps(rows, indent=1))
        os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
