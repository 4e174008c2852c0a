"""policylab DQN and SAC against Stable-Baselines3, side by side in one process.

- DQN on CartPole-v1 with the RL-Zoo hyper-parameters (lr 2.3e-3, batch 64, buffer 100k,
  learning_starts 1000, γ 0.99, target update every 10 steps, train_freq 256, gradient_steps
  128, ε 1 → 0.04 over 16 % of training, net [256, 256], 50k steps).
- SAC on Pendulum-v1 at SB3's settings (lr 1e-3, otherwise SB3 defaults: [256, 256] nets,
  batch 256, buffer 1e6, learning_starts 100, τ 0.005, automatic temperature), 20k steps; then
  policylab's own SAC defaults.

For each library and seed: training fps (env steps / training seconds, evaluation excluded),
training seconds, the env steps and training seconds until an evaluation (``--eval-episodes``
deterministic episodes every ``--eval-every`` steps) first reaches the threshold (475 / −200),
and a final 20-episode evaluation. Medians over seeds and policylab / SB3 ratios are printed.
Needs the ``bench`` extra (``pip install policylab[bench]``).

    python benchmarks/vs_sb3_offpolicy.py --seeds 3
    python benchmarks/vs_sb3_offpolicy.py --seeds 3 --only sac --sac-budget 5000   # fps only
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass

import numpy as np
import torch

DQN_ZOO = dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
               gamma=0.99, target_network_frequency=10, train_frequency=256,
               gradient_steps=128, exploration_fraction=0.16, start_e=1.0, end_e=0.04,
               hidden=(256, 256), n_step=1, anneal_lr=False,
               double=False)  # SB3's one-step DQN targets, constant lr
SAC_SB3 = dict(learning_rate=1e-3, hidden=(256, 256), batch_size=256, buffer_size=1_000_000,
               learning_starts=100, tau=0.005, gamma=0.99)


@dataclass
class Result:
    lib: str
    seed: int
    steps: int
    train_s: float
    solved_at: int | None
    solved_s: float | None
    final: float

    @property
    def fps(self) -> float:
        return self.steps / self.train_s


class _Clock:
    """Training time with evaluation time taken out; records the first threshold crossing."""

    def __init__(self, every: int, threshold: float) -> None:
        self.every, self.threshold = every, threshold
        self.next, self.eval_s = every, 0.0
        self.solved: int | None = None
        self.solved_s: float | None = None
        self.t0 = time.perf_counter()

    def due(self, steps: int) -> bool:
        if steps < self.next:
            return False
        self.next += self.every
        return True

    def record(self, steps: int, mean: float, te: float) -> None:
        self.eval_s += time.perf_counter() - te
        if mean >= self.threshold and self.solved is None:
            self.solved = steps
            self.solved_s = self.train_s()

    def train_s(self) -> float:
        return time.perf_counter() - self.t0 - self.eval_s


def run_policylab(algo: str, env: str, seed: int, budget: int, args, overrides: dict,
                  threshold: float, label: str) -> Result:
    import policylab as pl

    clock = _Clock(args.eval_every_dqn if algo == "dqn" else args.eval_every_sac, threshold)

    def callback(run) -> bool:
        if clock.due(run.timesteps):
            te = time.perf_counter()
            mean = run.make_agent().evaluate(args.eval_episodes, seed=10_000 + seed).mean()
            clock.record(run.timesteps, mean, te)
        return True

    agent = pl.train(algo, env, total_timesteps=budget, seed=seed, callback=callback,
                     **overrides)
    train_s = clock.train_s()
    final = float(agent.evaluate(20, seed=20_000 + seed).mean())
    return Result(label, seed, int(agent.history[-1]["timesteps"]), train_s, clock.solved,
                  clock.solved_s, final)


def run_sb3(algo: str, env_id: str, seed: int, budget: int, args, threshold: float) -> Result:
    from stable_baselines3 import DQN, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    env = make_vec_env(env_id, n_envs=1, seed=seed)
    eval_env = make_vec_env(env_id, n_envs=1, seed=10_000 + seed)
    clock = _Clock(args.eval_every_dqn if algo == "dqn" else args.eval_every_sac, threshold)

    class Cb(BaseCallback):
        def _on_step(self) -> bool:
            if clock.due(self.num_timesteps):
                te = time.perf_counter()
                mean, _ = evaluate_policy(self.model, eval_env, args.eval_episodes,
                                          deterministic=True)
                clock.record(self.num_timesteps, mean, te)
            return True

    if algo == "dqn":
        model = DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                    learning_starts=1000, gamma=0.99, target_update_interval=10,
                    train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                    exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]),
                    seed=seed, device="cpu", verbose=0)
    else:
        model = SAC("MlpPolicy", env, learning_rate=1e-3, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=budget, callback=Cb())
    train_s = clock.train_s()
    final_env = make_vec_env(env_id, n_envs=1, seed=20_000 + seed)
    final, _ = evaluate_policy(model, final_env, 20, deterministic=True)
    return Result("sb3", seed, int(model.num_timesteps), train_s, clock.solved, clock.solved_s,
                  float(final))


def summarize(results: list[Result], label: str) -> dict[str, float]:
    fps = statistics.median(r.fps for r in results)
    wall = statistics.median(r.train_s for r in results)
    solved = [r for r in results if r.solved_at is not None]
    steps = statistics.median(r.solved_at for r in solved) if solved else float("nan")
    secs = statistics.median(r.solved_s for r in solved) if solved else float("nan")
    final = statistics.median(r.final for r in results)
    print(f"  {label:30s} fps {fps:7,.0f} | train s {wall:7.1f} | reached {len(solved)}/"
          f"{len(results)} at median {steps:7,.0f} steps / {secs:6.1f} s | final {final:7.1f}")
    for r in results:
        got = f"{r.solved_at} steps / {r.solved_s:.1f} s" if r.solved_at else "not reached"
        print(f"      seed {r.seed}: {r.fps:7,.0f} fps, {r.train_s:6.1f} s, threshold {got}, "
              f"final {r.final:7.1f}")
    return {"fps": fps, "wall": wall, "steps": steps, "secs": secs, "final": final}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--only", choices=("dqn", "sac"), default=None)
    p.add_argument("--dqn-budget", type=int, default=50_000)
    p.add_argument("--sac-budget", type=int, default=20_000)
    p.add_argument("--eval-every-dqn", type=int, default=2_500)
    p.add_argument("--eval-every-sac", type=int, default=2_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threads", type=int, default=1, help="torch threads for both libraries")
    p.add_argument("--skip-sb3", action="store_true")
    p.add_argument("--dqn-compile", action="store_true",
                   help="also run policylab DQN with compile=True (compilation time included)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    seeds = list(range(args.seeds))
    print(f"seeds {seeds}, torch threads {args.threads}, {args.eval_episodes}-episode "
          "deterministic evaluations (time excluded), final evaluation 20 episodes")
    if args.only in (None, "dqn"):
        print(f"DQN CartPole-v1, RL-Zoo settings, {args.dqn_budget} steps, threshold 475:")
        ours = summarize([run_policylab("dqn", "CartPole-v1", s, args.dqn_budget, args, DQN_ZOO,
                                        475.0, "policylab") for s in seeds], "policylab dqn (zoo)")
        if args.dqn_compile:
            comp = summarize([run_policylab("dqn", "CartPole-v1", s, args.dqn_budget, args,
                                            {**DQN_ZOO, "compile": True}, 475.0, "policylab")
                              for s in seeds], "policylab dqn (zoo, compile)")
        if not args.skip_sb3:
            sb3 = summarize([run_sb3("dqn", "CartPole-v1", s, args.dqn_budget, args, 475.0)
                             for s in seeds], "stable-baselines3 dqn (zoo)")
            print(f"  ratios policylab/sb3: training fps ×{ours['fps'] / sb3['fps']:.2f}, "
                  f"train seconds ×{ours['wall'] / sb3['wall']:.2f}, seconds to threshold "
                  f"×{ours['secs'] / sb3['secs']:.2f}")
            if args.dqn_compile:
                print(f"  compiled policylab/sb3: training fps ×{comp['fps'] / sb3['fps']:.2f}")
    if args.only in (None, "sac"):
        print(f"SAC Pendulum-v1, {args.sac_budget} steps, threshold -200:")
        ours = summarize([run_policylab("sac", "Pendulum-v1", s, args.sac_budget, args,
                                        SAC_SB3, -200.0, "policylab") for s in seeds],
                         "policylab sac (sb3 settings)")
        if not args.skip_sb3:
            sb3 = summarize([run_sb3("sac", "Pendulum-v1", s, args.sac_budget, args, -200.0)
                             for s in seeds], "stable-baselines3 sac")
            print(f"  ratios policylab/sb3: training fps ×{ours['fps'] / sb3['fps']:.2f}, "
                  f"train seconds ×{ours['wall'] / sb3['wall']:.2f}")
        own = summarize([run_policylab("sac", "Pendulum-v1", s, args.sac_budget, args, {},
                                       -200.0, "policylab") for s in seeds],
                        "policylab sac (defaults)")
        if not args.skip_sb3:
            print(f"  policylab defaults vs sb3: seconds to -200 ×{own['secs'] / sb3['secs']:.2f}"
                  f", total train seconds ×{own['wall'] / sb3['wall']:.2f}")
    np.set_printoptions(precision=3)


if __name__ == "__main__":
    main()
