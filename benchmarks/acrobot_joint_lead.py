"""A lead of the paper reproduction (issue 25): which joint did the paper's acrobot drive?

    python benchmarks/acrobot_joint_lead.py [--episodes 32] [--horizon 500]

rllab's released double pendulum drives the elbow (``link_joint_2``) at ±50 N·m; its model file
keeps a commented-out ±3 N·m control on the *shoulder* (``link_joint_1``). The paper's Random
row (−1,904.5) matches ±3 N·m, and a TRPO run on a ±3 N·m *elbow* stays at ≈ −1,020 where the
paper's TRPO averages −326.0. This runs the uniform random policy on rllab's model rebuilt in
the Box2D package (:mod:`policylab.envs.rllab.box2d_models`, the oracle of the native port),
with rllab's reset (angles and rates only, N(0, 0.1²) and N(0, 0.01²)), for each driven joint
and torque range, and prints the mean undiscounted return of the episodes (rllab's reward
−‖tip − (0, 2ℓ)‖, its mirrored tip). The paper: −1,904.5 ± 1.0 (horizon 500), −393.2 (100).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from policylab.envs.rllab import box2d_models as bm

RESET_STD = np.array([0.1, 0.1, 0.01, 0.01])  # θ₁, θ₂, θ̇₁, θ̇₂ (rllab DoublePendulumEnv.reset)


def episode_return(joint: str, limit: float, horizon: int, rng: np.random.Generator) -> float:
    m = bm.double_pendulum()
    l1, l2 = m.bodies["link1"], m.bodies["link2"]
    th1, th2, w1, w2 = rng.standard_normal(4) * RESET_STD
    l1.angle, l2.angle = float(th1), float(th2)
    l1.angularVelocity, l2.angularVelocity = float(w1), float(w2)
    total = 0.0
    for _ in range(horizon):
        u = float(rng.uniform(-limit, limit))
        for _ in range(m.frame_skip):
            bm.motor(m, joint, u)
            bm.step(m)
        (px, py), a = l2.position, l2.angle
        total -= math.hypot(px - math.sin(a), py - math.cos(a) - 2.0)
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--horizon", type=int, default=500)
    args = ap.parse_args()
    print(f"uniform random torques, {args.episodes} episodes of {args.horizon} steps, seed 0")
    for joint, name in (("link_joint_2", "elbow"), ("link_joint_1", "shoulder")):
        for limit in (3.0, 50.0):
            rng = np.random.default_rng(0)
            r = [episode_return(joint, limit, args.horizon, rng) for _ in range(args.episodes)]
            print(f"  {name:8s} ±{limit:4.0f} N·m: {np.mean(r):8.1f} ± {np.std(r):6.1f}")


if __name__ == "__main__":
    main()
