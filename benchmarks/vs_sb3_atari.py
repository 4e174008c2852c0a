"""policylab against Stable-Baselines3 on Atari, side by side in one process run.

Three measurements, each printed with its ratio (policylab / peer):

1. **PPO training fps** at the zoo / CleanRL Atari settings (8 envs × 128 steps, 4 epochs of 4
   minibatches, Nature CNN): policylab's ``zoo-atari-ppo`` preset on ale-py's ``AtariVectorEnv``
   against SB3's ``PPO("CnnPolicy")`` on ``make_atari_env`` (its ``AtariWrapper``) in a
   ``SubprocVecEnv`` with ``VecFrameStack(4)``.
2. **DQN training fps** at the zoo Atari settings (one env, replay 100,000, an update every 4
   steps, minibatch 32) except ``learning_starts`` (``--dqn-starts``, so a short run trains):
   policylab's ``zoo-atari-dqn`` preset against SB3's ``DQN("CnnPolicy")``.
3. **Env stepping** with random actions at 8 and 32 copies: ``AtariVectorEnv`` (through
   ``policylab.envs.make_vec``) against Gymnasium's ``AsyncVectorEnv`` of
   ``AtariPreprocessing`` + ``FrameStackObservation`` (the same frames), and envpool where it
   is installed.

Both libraries train on ``PongNoFrameskip-v4`` (no sticky actions: what SB3's AtariWrapper is
meant for), with ``--threads`` torch threads each. Three rates per training run:

- **steady**: env steps / wall seconds after the warm-up (PPO: from the end of the first
  iteration; DQN: from ``learning_starts`` + 1,000 steps) to the end, taken from each library's
  own callback (policylab's ``callback``, SB3's ``_on_rollout_start``): the same iterations on
  both sides, no set-up — what a long run gets;
- **run**: env steps / wall seconds of the whole call (SB3's env and model creation excluded,
  policylab's included);
- **per CPU s**: env steps per CPU second of the whole call (this process's threads plus SB3's
  joined worker processes).

Before timing, one throwaway optimizer imports ``torch._dynamo`` (~2.4 s here), which every
``torch.optim`` optimizer loads when it is first built — inside policylab's ``train`` but before
SB3's ``learn``. ``--nchw`` adds a policylab row with the Nature CNN's channels_last layout off
(the layout before it was added), ``--f32-rollout`` one with PPO's rollout stored as float32
copies (the storage before uint8 / NHWC rollouts; it also prints both rollouts' bytes),
``--full-next-pass`` one with V(final_obs) computed over every row of the rollout (the value
pass before the next step's values were reused), each in the same process run. Needs the
``bench`` and ``atari`` extras (envpool: ``pip install envpool``). The numbers depend on what
else the machine runs: run it pinned and alone where you can, e.g.

    taskset -c 0 python benchmarks/vs_sb3_atari.py --threads 1 --skip envs --nchw
    taskset -c 0 python benchmarks/vs_sb3_atari.py --threads 1 --skip envs dqn --f32-rollout
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch

GAME = "PongNoFrameskip-v4"


def _cpu() -> float:
    """CPU seconds of this process (all its threads) and of its joined child processes (SB3's
    SubprocVecEnv workers, counted once the env is closed)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class Clock:
    """Wall and CPU seconds of a block: ``fps`` and ``cpu_fps`` for ``steps`` env steps."""

    def __enter__(self) -> Clock:
        self.t, self.c = time.perf_counter(), _cpu()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall, self.cpu = time.perf_counter() - self.t, _cpu() - self.c

    def rates(self, steps: int) -> tuple[float, float]:
        return steps / self.wall, steps / self.cpu


def _game(**kwargs):
    """The raw game for SB3's make_atari_env (ale-py's ids registered in each worker)."""
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    return gym.make(GAME, **kwargs)


class Rates:
    """Whole-call wall and CPU clocks plus (time, env steps) marks from a training callback."""

    def __init__(self, steps: int, warm: int) -> None:
        self.steps, self.warm = steps, warm
        self.marks: list[tuple[float, int]] = []

    def mark(self, timesteps: int) -> None:
        self.marks.append((time.perf_counter(), int(timesteps)))

    def result(self, clock: Clock) -> tuple[float, float, float]:
        """(steady fps, whole-run fps, per CPU second)."""
        end = clock.t + clock.wall
        t0, s0 = next((t, n) for t, n in self.marks if n >= self.warm)
        fps, cpu_fps = clock.rates(self.steps)
        return (self.steps - s0) / (end - t0), fps, cpu_fps


def ppo_policylab(steps: int, seed: int) -> tuple[float, float, float]:
    import policylab as pl

    r = Rates(steps, warm=8 * 128)
    with Clock() as c:
        pl.train("ppo", GAME, preset="zoo-atari-ppo", total_timesteps=steps, seed=seed,
                 num_threads=None, callback=lambda run: r.mark(run.timesteps))
    return r.result(c)


def _sb3_marks(r: Rates):
    from stable_baselines3.common.callbacks import BaseCallback

    class Marks(BaseCallback):
        def _on_rollout_start(self) -> None:
            r.mark(self.num_timesteps)

        def _on_step(self) -> bool:
            return True

    return Marks()


def ppo_sb3(steps: int, seed: int) -> tuple[float, float, float]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_atari_env
    from stable_baselines3.common.vec_env import SubprocVecEnv, VecFrameStack

    env = VecFrameStack(make_atari_env(_game, n_envs=8, seed=seed, vec_env_cls=SubprocVecEnv),
                        n_stack=4)
    model = PPO("CnnPolicy", env, n_steps=128, batch_size=256, n_epochs=4, learning_rate=2.5e-4,
                clip_range=0.1, ent_coef=0.01, vf_coef=0.5, seed=seed, verbose=0)
    r = Rates(steps, warm=8 * 128)
    with Clock() as c:
        model.learn(steps, callback=_sb3_marks(r))
        r.mark(steps)
        env.close()  # joins the workers, so their CPU time is counted
    return r.result(c)


def dqn_policylab(steps: int, starts: int, seed: int) -> tuple[float, float, float]:
    import policylab as pl

    r = Rates(steps, warm=starts + 1000)
    with Clock() as c:
        pl.train("dqn", GAME, preset="zoo-atari-dqn", total_timesteps=steps, seed=seed,
                 learning_starts=starts, num_threads=None,
                 callback=lambda run: r.mark(run.timesteps))
    return r.result(c)


def dqn_sb3(steps: int, starts: int, seed: int) -> tuple[float, float, float]:
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_atari_env
    from stable_baselines3.common.vec_env import VecFrameStack

    env = VecFrameStack(make_atari_env(_game, n_envs=1, seed=seed), n_stack=4)
    model = DQN("CnnPolicy", env, buffer_size=100_000, learning_rate=1e-4, batch_size=32,
                learning_starts=starts, target_update_interval=1000, train_freq=4,
                gradient_steps=1, exploration_fraction=0.1, exploration_final_eps=0.01,
                optimize_memory_usage=False, seed=seed, verbose=0)
    r = Rates(steps, warm=starts + 1000)
    with Clock() as c:
        model.learn(steps, callback=_sb3_marks(r))
        env.close()
    return r.result(c)


def nchw(fn, *args):
    """``fn(*args)`` with the Nature CNN in its default NCHW layout (channels_last off)."""
    from policylab.nn.cnn import NatureCNN

    NatureCNN.channels_last = False
    try:
        return fn(*args)
    finally:
        NatureCNN.channels_last = True


def f32_rollout(fn, *args):
    """``fn(*args)`` with PPO's rollouts stored as float32 copies in NCHW order (the storage
    before :func:`policylab.nn.cnn.rollout_storage`: the same training numbers,
    tests/unit/test_rollout_images.py)."""
    from policylab.algos import ppo

    real = ppo.rollout_storage
    ppo.rollout_storage = lambda policy, space: {}
    try:
        return fn(*args)
    finally:
        ppo.rollout_storage = real


def full_next_pass(fn, *args):
    """``fn(*args)`` with every rollout's V(final_obs) from one pass over all T·N final
    observations (``collect(..., full_next_pass=True)``, the definition; the same values up to
    rounding, tests/unit/test_rollout_images.py). PPO's ``collect_gae`` imports ``collect``
    when called, so replacing the module's attribute reaches it."""
    import functools

    from policylab.data import rollout

    real = rollout.collect
    rollout.collect = functools.partial(real, full_next_pass=True)
    try:
        return fn(*args)
    finally:
        rollout.collect = real


def rollout_bytes() -> tuple[int, int]:
    """Bytes of PPO's rollout at the zoo Atari settings (8 envs × 128 steps of (4, 84, 84)
    frames, Discrete actions): float32 copies, and the uint8 / NHWC storage it uses."""
    import gymnasium as gym

    from policylab.data import RolloutBuffer
    from policylab.nn.cnn import CNNActorCritic, rollout_storage

    space, act = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8), gym.spaces.Discrete(6)
    kw = rollout_storage(CNNActorCritic(space, act), space)
    return (RolloutBuffer.for_spaces(128, 8, space, act).nbytes,
            RolloutBuffer.for_spaces(128, 8, space, act, **kw).nbytes)


def step_rate(make, n: int, steps: int) -> tuple[float, float]:
    """Env steps (vector steps × copies) per wall and per CPU second of random actions, after
    one reset (the CPU includes the AsyncVectorEnv workers', counted once ``close`` joins
    them)."""
    env, act, close = make(n)
    rng = np.random.default_rng(0)
    with Clock() as c:
        for _ in range(steps):
            env(rng.integers(0, act, n))
        close()
    return c.rates(n * steps)


def ale_vector(n: int):
    import policylab as pl

    venv = pl.envs.make_vec(GAME, num_envs=n, seed=0)
    venv.reset()
    return venv.step, int(venv.single_action_space.n), venv.close


def gym_async(n: int):
    import gymnasium as gym

    from policylab.envs.atari import make_atari_env

    env = gym.vector.AsyncVectorEnv([lambda: make_atari_env(GAME) for _ in range(n)])
    env.reset(seed=0)
    return env.step, int(env.single_action_space.n), env.close


def envpool_vector(n: int):
    import envpool

    env = envpool.make_gymnasium(GAME.replace("NoFrameskip-v4", "-v5"), num_envs=n, seed=0)
    env.reset()
    return env.step, int(env.action_space.n), env.close


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch threads for each library")
    ap.add_argument("--ppo-steps", type=int, default=8 * 128 * 4, help="PPO env steps")
    ap.add_argument("--dqn-steps", type=int, default=4_000, help="DQN env steps")
    ap.add_argument("--nchw", action="store_true",
                    help="also time policylab with the Nature CNN's channels_last layout off")
    ap.add_argument("--f32-rollout", action="store_true",
                    help="also time policylab's PPO with its rollout stored as float32 copies")
    ap.add_argument("--full-next-pass", action="store_true",
                    help="also time policylab's PPO with V(final_obs) over every rollout row")
    ap.add_argument("--dqn-starts", type=int, default=1_000, help="DQN learning_starts")
    ap.add_argument("--env-steps", type=int, default=300, help="vector steps per env timing")
    ap.add_argument("--copies", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--skip", nargs="*", default=[], choices=["ppo", "dqn", "envs"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # imports torch._dynamo: see above
    train_rows: list[tuple[str, tuple[float, float, float], tuple[float, float, float]]] = []
    if "ppo" not in args.skip:
        peer = ppo_sb3(args.ppo_steps, args.seed)
        if args.nchw:
            train_rows.append(("PPO (8 envs), policylab NCHW",
                               nchw(ppo_policylab, args.ppo_steps, args.seed), peer))
        if args.f32_rollout:
            f32, u8 = rollout_bytes()
            print(f"PPO rollout (8 envs x 128 steps of (4, 84, 84)): float32 {f32 / 1e6:.1f} MB, "
                  f"uint8 {u8 / 1e6:.1f} MB ({f32 / u8:.2f}x less)")
            train_rows.append(("PPO (8 envs), float32 rollout",
                               f32_rollout(ppo_policylab, args.ppo_steps, args.seed), peer))
        if args.full_next_pass:
            train_rows.append(("PPO (8 envs), full V(s') pass",
                               full_next_pass(ppo_policylab, args.ppo_steps, args.seed), peer))
        train_rows.append(("PPO (8 envs)", ppo_policylab(args.ppo_steps, args.seed), peer))
    if "dqn" not in args.skip:
        peer = dqn_sb3(args.dqn_steps, args.dqn_starts, args.seed)
        if args.nchw:
            train_rows.append(("DQN (1 env), policylab NCHW",
                               nchw(dqn_policylab, args.dqn_steps, args.dqn_starts, args.seed),
                               peer))
        train_rows.append(("DQN (1 env)",
                           dqn_policylab(args.dqn_steps, args.dqn_starts, args.seed), peer))
    if train_rows:
        print(f"\n{'training fps':<30} {'steady pl':>9} {'SB3':>7} {'ratio':>6} {'run pl':>7} "
              f"{'SB3':>7} {'ratio':>6} {'/CPU pl':>7} {'SB3':>7} {'ratio':>6}")
        for name, ours, peer in train_rows:
            cells = "".join(f" {a:>9.1f} {b:>7.1f} {a / b:>5.2f}x" if i == 0 else
                            f" {a:>7.1f} {b:>7.1f} {a / b:>5.2f}x"
                            for i, (a, b) in enumerate(zip(ours, peer, strict=True)))
            print(f"{name:<30}{cells}")
    rows: list[tuple[str, tuple[float, float], tuple[float, float]]] = []
    if "envs" not in args.skip:
        for n in args.copies:
            ale = step_rate(ale_vector, n, args.env_steps)
            rows.append((f"env steps/s, {n} copies: AtariVectorEnv vs AsyncVectorEnv", ale,
                         step_rate(gym_async, n, max(20, args.env_steps // 4))))
            try:
                rows.append((f"env steps/s, {n} copies: AtariVectorEnv vs envpool", ale,
                             step_rate(envpool_vector, n, args.env_steps)))
            except ImportError:
                print(f"envpool is not installed: no envpool row at {n} copies")
    if rows:
        print(f"\n{'measurement (steps/s; per CPU s)':<60} {'policylab':>9} {'peer':>9} "
              f"{'ratio':>6} {'/CPU pl':>9} {'/CPU peer':>9} {'ratio':>6}")
    for name, (ours, ours_c), (peer, peer_c) in rows:
        print(f"{name:<60} {ours:>9.1f} {peer:>9.1f} {ours / peer:>5.2f}x {ours_c:>9.1f} "
              f"{peer_c:>9.1f} {ours_c / peer_c:>5.2f}x")


if __name__ == "__main__":
    main()
