"""``policylab plan`` and ``policylab tabular``: exact planning and tabular TD from the shell.

    policylab plan maze --gamma 0.95 --out maze.png
    policylab plan my_map.txt --algo policy-iteration --slip 0.1
    policylab tabular q-learning --env FrozenLake-v1 --episodes 20000 --seed 0
    policylab tabular sarsa --env cliff --episodes 500

:func:`register` adds both subcommands to the main parser; handlers raise
:class:`~policylab.errors.PolicylabError` with a one-sentence message on bad input (the main
CLI prints ``error: <message>`` and exits 2).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from policylab.errors import EnvError, MDPError

PLANNERS = ("value-iteration", "policy-iteration", "modified-policy-iteration",
            "q-value-iteration")
LEARNERS = ("q-learning", "sarsa", "expected-sarsa")
MAP_NAMES = ("cliff", "gridworld4x4", "maze")
"""The keys of gridworld.BUILTIN_MAPS (a test keeps them equal); named here so that building
the parser imports nothing heavy."""
MAX_TABLE_STATES = 64
"""``policylab tabular`` prints a per-state table for envs with at most this many states."""


def register(subparsers: Any) -> None:
    """Add the ``plan`` and ``tabular`` subcommands to an argparse subparsers object."""
    maps = ", ".join(MAP_NAMES)
    p = subparsers.add_parser(
        "plan", help="solve a gridworld exactly (value or policy iteration) and draw it",
        description="Solve a gridworld MDP exactly and print its values and greedy policy. "
                    f"MAP is a builtin map ({maps}) or a path to an ASCII map file "
                    "('#' wall, '.' free, 'S' start, 'G' goal, '~' sand, 'X' trap).")
    p.add_argument("map", help=f"builtin map ({maps}) or ASCII map file")
    p.add_argument("--algo", choices=PLANNERS, default="value-iteration",
                   help="planner (default: value-iteration)")
    p.add_argument("--gamma", type=float, default=1.0,
                   help="discount factor in [0, 1] (default: 1, episodic)")
    p.add_argument("--slip", type=float, default=0.0,
                   help="probability of slipping to a perpendicular move (default: 0)")
    p.add_argument("--step-reward", type=float, default=-1.0,
                   help="reward for entering an ordinary cell (default: -1)")
    p.add_argument("--tol", type=float, default=1e-8,
                   help="value iteration: the greedy policy is tol-optimal (default: 1e-8)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.png",
                   help="also write a heat map with policy arrows")
    p.set_defaults(func=cmd_plan)

    t = subparsers.add_parser(
        "tabular", help="tabular TD control (Q-learning, SARSA) against the exact optimum",
        description="Learn Q with a tabular TD method on a Gymnasium toy-text env or a builtin "
                    "map, then compare it with the optimal values from value iteration on the "
                    "exact MDP (for toy-text envs built from env.unwrapped.P).")
    t.add_argument("algo", choices=LEARNERS, help="TD method")
    t.add_argument("--env", default="FrozenLake-v1",
                   help=f"Gymnasium id with Discrete spaces or a builtin map ({maps}) "
                        "(default: FrozenLake-v1)")
    t.add_argument("--episodes", type=int, default=5000, help="episodes (default: 5000)")
    t.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    t.add_argument("--gamma", type=float, default=0.99, help="discount factor (default: 0.99)")
    t.add_argument("--alpha", type=float, default=0.1, help="step size (default: 0.1)")
    t.add_argument("--epsilon", type=float, default=0.1,
                   help="ε of the ε-greedy behaviour policy (default: 0.1)")
    t.add_argument("--slip", type=float, default=0.0, help="slip probability for builtin maps")
    t.add_argument("--horizon", type=int, default=None,
                   help="truncate episodes after this many steps (default: env's own limit; "
                        "1000 for builtin maps)")
    t.set_defaults(func=cmd_tabular)


def _load_world(spec: str, **kwargs: Any) -> Any:
    from policylab.tabular.gridworld import BUILTIN_MAPS, GridWorld

    if spec in BUILTIN_MAPS:
        return GridWorld.builtin(spec, **kwargs)
    path = Path(spec)
    if not path.exists():
        raise MDPError(f"map {spec!r} is neither a builtin map ({', '.join(sorted(BUILTIN_MAPS))}) "
                       "nor an existing file; pass a builtin name or the path of an ASCII map.")
    if path.is_dir():
        raise MDPError(f"map {spec!r} is a directory; pass the path of an ASCII map file.")
    try:
        return GridWorld.from_file(path, **kwargs)
    except UnicodeDecodeError:
        raise MDPError(f"map file {spec!r} is not UTF-8 text; write the map as plain text.") \
            from None


def cmd_plan(args: argparse.Namespace) -> int:
    """Solve the map, print the picture, iterations and wall time; write --out if given."""
    from policylab.tabular import dp

    world = _load_world(args.map, step_reward=args.step_reward, slip=args.slip, gamma=args.gamma)
    solve = {
        "value-iteration": lambda m: dp.value_iteration(m, tol=args.tol),
        "policy-iteration": dp.policy_iteration,
        "modified-policy-iteration": lambda m: dp.modified_policy_iteration(m, tol=args.tol),
        "q-value-iteration": lambda m: dp.q_value_iteration(m, tol=args.tol),
    }[args.algo]
    t0 = time.perf_counter()
    res = solve(world.mdp)
    wall = time.perf_counter() - t0
    rows, cols = world.shape
    print(f"{args.map}: {rows}x{cols} grid, {world.mdp.num_states} states, gamma={args.gamma}, "
          f"slip={args.slip}")
    print(world.render(res.V, res.policy))
    unit = "evaluations" if args.algo == "policy-iteration" else "iterations"
    print(f"{args.algo}: {res.iterations} {unit}, {wall * 1e3:.2f} ms, final residual "
          f"{res.residuals[-1]:.3g}")
    if world.start is not None:
        print(f"V(start) = {res.V[world.start]:.4f}")
    if args.out is not None:
        out = world.plot(res.V, res.policy, args.out,
                         title=f"{args.map}: {args.algo}, γ={args.gamma}, slip={args.slip}")
        print(f"wrote {out}")
    return 0


def cmd_tabular(args: argparse.Namespace) -> int:
    """Run a TD learner and print learned against optimal values."""
    from policylab.tabular import dp, exact, td
    from policylab.tabular.gridworld import BUILTIN_MAPS
    from policylab.tabular.mdp import TabularMDP, _make_env

    learner = {"q-learning": td.q_learning, "sarsa": td.sarsa,
               "expected-sarsa": td.expected_sarsa}[args.algo]
    world = None
    if args.env in BUILTIN_MAPS:
        world = _load_world(args.env, slip=args.slip, gamma=args.gamma)
        mdp = world.mdp
        target: Any = mdp
    else:
        target = _make_env(args.env)
        try:
            mdp = TabularMDP.from_gymnasium(target, gamma=args.gamma)
        except EnvError:
            # Learn anyway if the spaces are Discrete; the learner raises the clear error if not.
            mdp = None
    t0 = time.perf_counter()
    res = learner(target, args.episodes, gamma=args.gamma, alpha=args.alpha,
                  epsilon=args.epsilon, horizon=args.horizon, seed=args.seed)
    wall = time.perf_counter() - t0
    last = res.episode_returns[-min(100, len(res.episode_returns)):]
    print(f"{args.algo} on {args.env}: {args.episodes} episodes, seed {args.seed}, "
          f"gamma={args.gamma}, alpha={args.alpha}, epsilon={args.epsilon}, {wall:.2f} s")
    print(f"mean return of the last {len(last)} episodes: {last.mean():.3f}")
    if mdp is None:
        print("(no transition table env.unwrapped.P, so no exact optimum to compare with)")
        return 0
    opt = dp.value_iteration(mdp, strict=False)
    S = res.Q.shape[0]                                   # the env's own states (no terminal)
    policy = np.zeros(mdp.num_states, dtype=np.int64)
    policy[:S] = res.policy
    learned_eta = exact.objective(mdp, policy) if mdp.gamma < 1.0 or _proper(mdp, policy) \
        else float("nan")
    optimal_eta = float(mdp.initial @ opt.V)
    gap = np.abs(res.V - opt.V[:S])
    print(f"greedy policy value from ρ0: learned {learned_eta:.4f}, optimal {optimal_eta:.4f}")
    print(f"max |V_learned − V*| over states: {gap.max():.4f} (mean {gap.mean():.4f})")
    if world is not None:
        print("learned (max_a Q, greedy policy):")
        print(world.render(res.V, res.policy))
        print("optimal (value iteration):")
        print(world.render(opt.V, opt.policy))
    elif S <= MAX_TABLE_STATES:
        print(f"{'state':>5} {'V_learned':>10} {'V*':>10} {'a_learned':>9} {'a*':>3}")
        for s in range(S):
            print(f"{s:>5} {res.V[s]:>10.4f} {opt.V[s]:>10.4f} {res.policy[s]:>9} "
                  f"{opt.policy[s]:>3}")
    return 0


def _proper(mdp: Any, policy: np.ndarray) -> bool:
    """Whether a policy reaches an absorbing state from every state (finite γ = 1 value)."""
    from policylab.tabular.dp import _cannot_reach, policy_matrices

    P_pi, _ = policy_matrices(mdp, policy)
    return not _cannot_reach(P_pi, mdp.absorbing).any()
