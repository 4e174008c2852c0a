"""Env-steps per second: native NumPy vector envs and policylab's VecEnv vs Gymnasium.

For every task and number of copies N it times, with random actions generated beforehand and a
fixed wall-time budget per cell:

- ``gym sync``   gymnasium.vector.SyncVectorEnv of N ``gym.make(id)`` (the baseline);
- ``native``     policylab's NumPy vector env (``policylab/<id>``) stepped directly;
- ``VecEnv``     policylab's ``make_vec(id, N)`` (what algorithms use: action rescaling, NaN
                 checks, same-step autoreset, episode statistics on top of ``native``).

Usage: ``python benchmarks/vector_envs.py [--seconds 2] [--sizes 1 8 64 1024] [--envs ...]
[--clock wall|cpu]``; ``--mujoco [TASK ...]`` times the rllab MuJoCo tasks instead: the
per-copy cost of one step at 64 copies against the raw physics (frame skip × ``mj_step``),
next to Gymnasium's v5 env of the same model and its own raw physics. ``--box2d [TASK ...]``
times the rllab Box2D-style basic tasks (``rllab/CartPoleBalancing-v0`` …) at ``--sizes``: a
Python loop over N single copies (``gym sync`` of ``gym.make(id)``), the same model in the
``Box2D`` package stepped copy by copy (the floor of rllab's own per-step cost), the native env
on its NumPy path and on its Numba path (``backend="numpy"`` / ``"numba"``, side by side in the
same run; ``-`` where a task has no kernel or numba is missing) and the VecEnv over the default
backend. ``--pin CPU`` pins the process to one core first (as ``taskset -c CPU`` does).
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


def _affinity() -> str:
    import os

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return f"pinned to CPU {cpus[0]}" if len(cpus) == 1 else f"{len(cpus) or '?'} CPUs, not pinned"


# --- rllab MuJoCo tasks: per-copy step cost against the raw physics ---------------------------
# task -> Gymnasium's v5 env of the same model
MUJOCO_ENVS = {
    "DoubleInvertedPendulum": "InvertedDoublePendulum-v5",
    "Swimmer": "Swimmer-v5",
    "Hopper": "Hopper-v5",
    "Walker2d": "Walker2d-v5",
    "HalfCheetah": "HalfCheetah-v5",
    "Ant": "Ant-v5",
    "SimpleHumanoid": "Humanoid-v5",
    "Humanoid": "Humanoid-v5",
    "SwimmerGather": "Swimmer-v5",
    "AntGather": "Ant-v5",
    "SwimmerMaze": "Swimmer-v5",
    "AntMaze": "Ant-v5",
}


def _side_by_side(step, datas, model, frame_skip, pool, seconds, clock) -> tuple[float, float]:
    """Per-copy µs of ``step(a)`` and of the raw physics on the same states, interleaved.

    Chunks of 16 steps alternate: the env steps from where it is, and copies of its ``MjData``
    taken just before (untimed) replay the same 16 actions with only ``ctrl`` set and
    ``frame_skip`` × ``mj_step`` (nothing read, no reset); which of the two runs first
    alternates. Interleaving keeps a busy machine's drift out of the ratio.
    """
    import copy

    import mujoco

    n, chunk = len(datas), 16
    env_t = raw_t = 0.0
    calls = k = 0
    shadow = [copy.copy(d) for d in datas]

    def run_env(acts: list) -> float:
        c0 = clock()
        for a in acts:
            step(a)
        return clock() - c0

    def run_raw(acts: list) -> float:
        c0 = clock()
        for a in acts:
            ctrl = a[1]
            for i, d in enumerate(shadow):
                d.ctrl[:] = ctrl[i]
                mujoco.mj_step(model, d, frame_skip)
        return clock() - c0

    t_end = time.perf_counter() + 2 * seconds
    while time.perf_counter() < t_end or calls == 0:
        acts = [pool[(k + j) % POOL] for j in range(chunk)]
        for s, d in zip(shadow, datas):
            mujoco.mj_copyData(s, model, d)
        if (k // chunk) % 2:  # alternate who runs first (and finds the caches warm)
            raw_t += run_raw(acts)
            env_t += run_env(acts)
        else:
            env_t += run_env(acts)
            raw_t += run_raw(acts)
        k += chunk
        calls += chunk
    return env_t / (calls * n) * 1e6, raw_t / (calls * n) * 1e6


def bench_mujoco_cell(task: str, n: int, seconds: float, rng: np.random.Generator, clock) -> dict:
    """Per-copy µs of one step: policylab's env, its raw physics, Gymnasium v5, v5's raw physics."""
    import copy

    import mujoco
    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(f"rllab/{task}-v0")
    env = load_env_creator(spec.vector_entry_point)(num_envs=n, **spec.kwargs)
    env.reset_arrays(seed=0)
    nu = env.model.nu
    # (agent action in [-1, 1], the control it becomes) pairs
    acts = [rng.uniform(-1, 1, (n, nu)) for _ in range(POOL)]
    pool = [(a, env.ctrl_low + (a + 1) * env.ctrl_half) for a in acts]
    for a, _ in pool[:4]:  # warm-up
        env.step_arrays(a)
    # the raw physics of the task's model: without the read-out sensors the env adds to it
    raw_model = copy.copy(env.model)
    raw_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    ours, raw = _side_by_side(
        lambda p: env.step_arrays(p[0]),
        env.datas,
        raw_model,
        env.frame_skip,
        pool,
        seconds,
        clock,
    )

    # Gymnasium's v5 env of the same model: N single envs stepped in a loop
    genvs = [gym.make(MUJOCO_ENVS[task]).unwrapped for _ in range(n)]
    for i, g in enumerate(genvs):
        g.reset(seed=i)
    glo, ghi = genvs[0].action_space.low, genvs[0].action_space.high
    gacts = [rng.uniform(-1, 1, (n, glo.shape[0])) for _ in range(POOL)]
    gpool = [(None, glo + (a + 1) * (ghi - glo) / 2) for a in gacts]

    def gstep(p: tuple) -> None:
        for i, g in enumerate(genvs):
            _, _, term, _, _ = g.step(p[1][i])
            if term:
                g.reset()

    g0 = genvs[0]
    gym_us, graw = _side_by_side(
        gstep, [g.data for g in genvs], g0.model, g0.frame_skip, gpool, seconds, clock
    )
    return {"ours": ours, "raw": raw, "gym": gym_us, "gym raw": graw}


def main_mujoco(tasks: list[str], n: int, seconds: float, clock_name: str) -> None:
    import contextlib
    import tempfile

    # Gymnasium's half_cheetah.xml makes MuJoCo log a deprecation warning to ./MUJOCO_LOG.TXT
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        _main_mujoco(tasks, n, seconds, clock_name)


def _main_mujoco(tasks: list[str], n: int, seconds: float, clock_name: str) -> None:
    rng = np.random.default_rng(0)
    clock = time.perf_counter if clock_name == "wall" else time.process_time
    print(
        f"µs per copy-step ({clock_name} clock), N={n}, ~{2 * seconds:g} s per cell; raw = "
        "frame skip x mj_step alone on the same states, interleaved"
    )
    header = f"{'task':<24}{'policylab':>10}{'raw':>9}{'ratio':>8}   {'Gymnasium v5':<26}"
    header += f"{'v5':>9}{'v5 raw':>9}{'ratio':>8}"
    print(header)
    print("-" * len(header))
    for task in tasks:
        r = bench_mujoco_cell(task, n, seconds, rng, clock)
        print(
            f"{task:<24}{r['ours']:>10.1f}{r['raw']:>9.1f}{r['ours'] / r['raw']:>7.2f}x   "
            f"{MUJOCO_ENVS[task]:<26}{r['gym']:>9.1f}{r['gym raw']:>9.1f}"
            f"{r['gym'] / r['gym raw']:>7.2f}x",
            flush=True,
        )


# --- rllab Box2D-style basic tasks: native NumPy ports vs loops over single copies -------------
BOX2D_TASKS = ["CartPoleBalancing", "CartPoleSwingUp", "MountainCar", "AcrobotSwingUp"]


def _box2d_loop(task: str, n: int) -> tuple[Callable[[np.ndarray], object], float]:
    """A step over N Box2D worlds of ``task`` (actions in [−1, 1]) and the action scale."""
    from policylab.envs.rllab import box2d_models as bm

    make = {
        "CartPoleBalancing": bm.cartpole,
        "CartPoleSwingUp": bm.cartpole,
        "MountainCar": bm.mountain_car,
        "AcrobotSwingUp": bm.double_pendulum,
    }[task]
    models = [make() for _ in range(n)]
    scale = {"MountainCar": 1.0, "AcrobotSwingUp": 50.0}.get(task, 10.0)

    def step(a: np.ndarray) -> list[tuple]:
        obs = []
        for m, ai in zip(models, a.reshape(n).tolist(), strict=True):
            for _ in range(m.frame_skip):
                if task == "AcrobotSwingUp":
                    bm.motor(m, "link_joint_2", scale * ai)
                else:
                    bm.push(m, "cart", scale * ai)
                bm.step(m)
            b = m.bodies["link2" if task == "AcrobotSwingUp" else "cart"]
            obs.append((*b.position, b.angle, *b.linearVelocity, b.angularVelocity))
        return obs

    return step, scale


def bench_box2d_cell(
    task: str, n: int, seconds: float, rng: np.random.Generator, clock: Callable[[], float]
) -> dict[str, float]:
    """Rates for one (rllab basic task, N) cell (``numba`` NaN where there is no kernel)."""
    from policylab.envs.rllab.base import numba_kernels
    from policylab.envs.rllab.basic import native_class
    from policylab.envs.vector import NativeBackend, VecEnv

    env_id = f"rllab/{task}-v0"
    out: dict[str, float] = {}
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(env_id) for _ in range(n)])
    sync.reset(seed=0)
    out["loop"] = _rate(sync.step, _actions(sync.single_action_space, n, rng), n, seconds, clock)
    sync.close()
    step, _ = _box2d_loop(task, n)
    unit = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    out["box2d"] = _rate(step, _actions(unit, n, rng), n, seconds, clock)
    cls = native_class(env_id)
    # Mountain Car's numpy backend is its contact code run as plain Python, copy by copy
    # (~3 ms per copy-step): timed up to 8 copies
    slow_reference = task == "MountainCar" and n > 8
    backends = ([] if slow_reference else ["numpy"]) + (
        ["numba"] if cls.has_kernels and numba_kernels() else [])
    out["numba"] = out["numpy"] = float("nan")
    for backend in backends:
        native = cls(num_envs=n, max_episode_steps=500, backend=backend)
        native.reset_arrays(seed=0)
        pool = _actions(native.single_action_space, n, rng)
        out[backend] = _rate(native.step_arrays, pool, n, seconds, clock)
    venv = VecEnv(NativeBackend(cls(num_envs=n, max_episode_steps=500)), env_id, seed=0)
    venv.reset()
    out["VecEnv"] = _rate(venv.step, _actions(unit, n, rng), n, seconds, clock)
    return out


def main_box2d(tasks: list[str], sizes: list[int], seconds: float, clock_name: str) -> None:
    import policylab.envs  # noqa: F401  (registers the rllab ids)

    rng = np.random.default_rng(0)
    clock = time.perf_counter if clock_name == "wall" else time.process_time
    header = f"{'env':<28}{'N':>6}{'loop':>10}{'box2d':>10}{'numpy':>10}{'numba':>10}"
    header += f"{'VecEnv':>10}{'numba/numpy':>13}{'best/loop':>11}{'best/box2d':>12}"
    print(f"env-steps per {clock_name}-clock second, {seconds:g} s per cell, {_affinity()}; "
          "numpy / numba: the native env's two backends, best: the faster of them")
    print(header)
    print("-" * len(header))
    for task in tasks:
        for n in sizes:
            r = bench_box2d_cell(task, n, seconds, rng, clock)
            fast = r["numba"] == r["numba"]  # not NaN
            ref = r["numpy"] == r["numpy"]  # not NaN (Mountain Car: up to 8 copies)
            best = max(x for x in (r["numpy"], r["numba"]) if x == x)
            ratio = f"{r['numba'] / r['numpy']:>12.2f}x" if fast and ref else f"{'-':>13}"
            print(
                f"{'rllab/' + task + '-v0':<28}{n:>6}{_fmt(r['loop']):>10}{_fmt(r['box2d']):>10}"
                f"{_fmt(r['numpy']) if ref else '-':>10}{_fmt(r['numba']) if fast else '-':>10}"
                f"{_fmt(r['VecEnv']):>10}{ratio}"
                f"{best / r['loop']:>10.1f}x{best / r['box2d']:>11.2f}x",
                flush=True,
            )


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
    p.add_argument(
        "--mujoco",
        nargs="*",
        metavar="TASK",
        help="time the rllab MuJoCo tasks instead (all of them when no TASK is named): "
        "per-copy step cost at N = --copies against the raw physics, and Gymnasium's v5 "
        "env of the same model",
    )
    p.add_argument("--copies", type=int, default=64, help="N for --mujoco")
    p.add_argument(
        "--box2d",
        nargs="*",
        metavar="TASK",
        choices=BOX2D_TASKS,
        help="time the rllab Box2D-style basic tasks instead (all four when no TASK is named) "
        "at --sizes: loop over single copies, Box2D world per copy, native NumPy and Numba "
        "paths, VecEnv",
    )
    p.add_argument("--pin", type=int, metavar="CPU",
                   help="pin this process to one CPU first (like taskset -c CPU)")
    args = p.parse_args(argv)
    if args.pin is not None:
        import os

        os.sched_setaffinity(0, {args.pin})
    if args.box2d is not None:
        main_box2d(args.box2d or BOX2D_TASKS, args.sizes, args.seconds, args.clock)
        return
    if args.mujoco is not None:
        import policylab.envs  # noqa: F401  (registers the rllab ids)

        tasks = args.mujoco or [t for t in MUJOCO_ENVS if f"rllab/{t}-v0" in gym.registry]
        main_mujoco(tasks, args.copies, args.seconds, args.clock)
        return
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
