"""Env-steps per second: native NumPy vector envs and policylab's VecEnv vs Gymnasium.

For every task and number of copies N it times, with random actions generated beforehand and a
fixed wall-time budget per cell:

- ``gym sync``   gymnasium.vector.SyncVectorEnv of N ``gym.make(id)`` (the baseline);
- ``native``     policylab's NumPy vector env (``policylab/<id>``) stepped directly;
- ``VecEnv``     policylab's ``make_vec(id, N)`` (what algorithms use: action rescaling, NaN
                 checks, same-step autoreset, episode statistics on top of ``native``).

Usage: ``python benchmarks/vector_envs.py [--seconds 2] [--sizes 1 8 64 1024] [--envs ...]
[--clock wall|cpu]``
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from policylab.envs import make_vec

ENVS = ["Pendulum-v1", "MountainCar-v0", "MountainCarContinuous-v0", "Acrobot-v1", "CartPole-v1"]
POOL = 64  # pre-generated action batches, cycled


def _actions(space: gym.Space, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    if isinstance(space, gym.spaces.Discrete):
        return [rng.integers(0, space.n, size=n) for _ in range(POOL)]
    lo, hi = space.low, space.high
    return [rng.uniform(lo, hi, size=(n, *space.shape)).astype(space.dtype) for _ in range(POOL)]


def _rate(
    step: Callable[[np.ndarray], object],
    pool: list[np.ndarray],
    n: int,
    seconds: float,
    clock: Callable[[], float] = time.perf_counter,
) -> float:
    """Env-steps per second of ``step`` over ``pool`` actions, run for ``seconds`` of wall time.

    The rate divides by ``clock`` time: wall time by default, or this process's CPU time
    (``time.process_time``), which is steadier on a loaded shared machine.
    """
    for a in pool[:4]:  # warm-up
        step(a)
    calls, t0, c0 = 0, time.perf_counter(), clock()
    while True:
        for k in range(16):
            step(pool[(calls + k) % POOL])
        calls += 16
        if time.perf_counter() - t0 >= seconds:
            return calls * n / (clock() - c0)


def bench_cell(
    env_id: str,
    n: int,
    seconds: float,
    rng: np.random.Generator,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, float]:
    """Rates of the three implementations for one (task, N) cell."""
    out: dict[str, float] = {}
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(env_id) for _ in range(n)])
    sync.reset(seed=0)
    out["gym sync"] = _rate(
        sync.step, _actions(sync.single_action_space, n, rng), n, seconds, clock
    )
    sync.close()

    native = gym.make_vec(
        f"policylab/{env_id}", num_envs=n, vectorization_mode="vector_entry_point"
    )
    native.reset(seed=0)
    step = native.step_arrays if hasattr(native, "step_arrays") else native.step
    out["native"] = _rate(step, _actions(native.single_action_space, n, rng), n, seconds, clock)
    native.close()

    venv = make_vec(env_id, num_envs=n, seed=0)
    venv.reset()
    out["VecEnv"] = _rate(venv.step, _actions(venv.single_action_space, n, rng), n, seconds, clock)
    venv.close()
    return out


def _fmt(x: float) -> str:
    return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.1f}k"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seconds", type=float, default=2.0, help="wall-time budget per cell")
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64, 1024])
    p.add_argument("--envs", nargs="+", default=ENVS, choices=ENVS)
    p.add_argument(
        "--clock",
        choices=["wall", "cpu"],
        default="wall",
        help="divide by wall time or by this process's CPU time (steadier on a busy machine)",
    )
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    clock = time.perf_counter if args.clock == "wall" else time.process_time

    header = f"{'env':<26}{'N':>6}{'gym sync':>11}{'native':>11}{'VecEnv':>11}"
    header += f"{'native/sync':>13}{'VecEnv/sync':>13}{'VecEnv/native':>15}"
    print(f"env-steps per {args.clock}-clock second, {args.seconds:g} s per cell")
    print(header)
    print("-" * len(header))
    for env_id in args.envs:
        for n in args.sizes:
            r = bench_cell(env_id, n, args.seconds, rng, clock)
            print(
                f"{env_id:<26}{n:>6}{_fmt(r['gym sync']):>11}{_fmt(r['native']):>11}"
                f"{_fmt(r['VecEnv']):>11}{r['native'] / r['gym sync']:>12.1f}x"
                f"{r['VecEnv'] / r['gym sync']:>12.1f}x{r['VecEnv'] / r['native']:>14.2f}x",
                flush=True,
            )


if __name__ == "__main__":
    main()
