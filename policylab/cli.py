"""The ``policylab`` command line.

    policylab algorithms
    policylab train ppo CartPole-v1 --total-timesteps 100000 --seed 0 --run-dir runs/x
    policylab train ppo --help                  # the algorithm's own options, with their docs
    policylab eval runs/x --episodes 20
    policylab eval runs/x --gif agent.gif      # and an animation of one episode
    policylab plot runs/a runs/b --out curve.png
    policylab presets [NAME]                    # published settings, each number with its source
    policylab plan maze --gamma 0.95 --out maze.png
    policylab tabular q-learning --env FrozenLake-v1 --episodes 20000

Bad input ends with ``error: <one sentence>`` on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from typing import Any

from policylab.errors import PolicylabError


def _algo_flags(parser: argparse.ArgumentParser, algo: str) -> None:
    """Add ``--field-name`` for every field of ``algo``'s Config, help from its docstring."""
    from policylab import registry
    from policylab.config import field_docs

    try:
        spec = registry.get(algo)
    except PolicylabError:
        return  # reported with one sentence when the command runs
    docs = field_docs(spec.config_cls)
    group = parser.add_argument_group(f"{spec.name} options ({spec.paper})")
    taken = {a.dest for a in parser._actions}
    for f in dataclasses.fields(spec.config_cls):
        if f.name in taken:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        is_bool = isinstance(default, bool)
        group.add_argument(
            "--" + f.name.replace("_", "-"), dest=f.name, default=None,
            metavar="BOOL" if is_bool else "V", nargs="?" if is_bool else None,
            const="true" if is_bool else None,
            help=f"{docs.get(f.name, '')} (default: {default})".replace("%", "%%"))


def _leftover_overrides(rest: Sequence[str]) -> dict[str, Any]:
    """``--key value`` / ``--key=value`` / ``--flag`` pairs that argparse did not know."""
    out: dict[str, Any] = {}
    i = 0
    while i < len(rest):
        tok = rest[i]
        if not tok.startswith("--"):
            raise PolicylabError(
                f"unexpected argument {tok!r}; options look like --name value."
            )
        key = tok[2:]
        if "=" in key:
            key, val = key.split("=", 1)
        elif i + 1 < len(rest) and not rest[i + 1].startswith("--"):
            val = rest[i + 1]
            i += 1
        else:
            val = "true"
        out[key.replace("-", "_")] = val
        i += 1
    return out


def cmd_algorithms(args: argparse.Namespace) -> int:
    from policylab import registry

    for name in registry.algorithms():
        spec = registry.get(name)
        spaces = "/".join("Discrete" if s == "discrete" else "Box" for s in spec.action_spaces)
        print(f"{name:10s} {spaces:13s} {spec.paper}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    import numpy as np

    from policylab.api import train

    overrides = {k: v for k, v in vars(args).items()
                 if k in args.algo_fields and v is not None}
    overrides.update(args.leftover)
    if args.total_timesteps is not None:
        overrides["total_timesteps"] = args.total_timesteps
    run_dir = args.run_dir
    if run_dir is None and args.resume is None:
        env_name = str(args.env or "env").replace("/", "_")
        run_dir = f"runs/{args.algo}-{env_name}-s{args.seed}"
    agent = train(args.algo, args.env, seed=args.seed, config=args.config, preset=args.preset,
                  run_dir=run_dir,
                  resume=args.resume, checkpoint_every=args.checkpoint_every,
                  progress=args.progress, num_threads=args.threads, **overrides)
    where = run_dir or args.resume
    print(f"trained {agent.algo} on {agent.env_id}; run directory: {where}")
    if args.eval_episodes > 0:
        rets = agent.evaluate(n_episodes=args.eval_episodes, seed=args.seed + 10_000)
        print(f"evaluation over {len(rets)} episodes (deterministic): "
              f"{np.mean(rets):.2f} ± {np.std(rets):.2f}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    import numpy as np

    from policylab.agent import load

    agent = load(args.run)
    if args.episodes > 0 or args.gif is None:  # --episodes 0 --gif F: only the animation
        rets = agent.evaluate(n_episodes=args.episodes, seed=args.seed,
                              deterministic=not args.stochastic, env=args.env)
        print(f"{agent.algo} on {args.env or agent.env_id}: {len(rets)} episodes, return "
              f"{np.mean(rets):.2f} ± {np.std(rets):.2f} (min {np.min(rets):.2f}, "
              f"max {np.max(rets):.2f})")
    if args.gif is not None:
        from policylab.recording import write_episode_gif

        rec = write_episode_gif(agent, args.gif, env=args.env, seed=args.seed,
                                deterministic=not args.stochastic, max_steps=args.gif_steps)
        ended = f"return {rec.episode_return:.2f}" if np.isfinite(rec.episode_return) else (
            f"cut at {rec.steps} steps")
        print(f"wrote {args.gif}: {len(rec.frames)} frames at {rec.fps:g} fps (one episode, "
              f"seed {args.seed}, {ended})")
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    from policylab import presets

    if args.name is None:
        for name in presets.names():
            print(f"{name:20s} {presets.preset(name)['description']}")
        return 0
    for key, row in presets.describe(args.name).items():
        print(f"{key} = {row}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from policylab.plotting import plot_learning_curves

    out = plot_learning_curves(args.runs, args.out, x=args.x, y=args.y, group_by=args.group_by,
                               smooth=args.smooth, raw=args.raw)
    print(f"wrote {out}")
    return 0


def build_parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    from policylab import __version__

    p = argparse.ArgumentParser(
        prog="policylab", allow_abbrev=False,
        description="Reinforcement learning: plan, train, evaluate, plot.")
    p.add_argument("--version", action="version", version=f"policylab {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    a = sub.add_parser("algorithms", help="list the algorithms with their action spaces and papers")
    a.set_defaults(func=cmd_algorithms)

    t = sub.add_parser(
        "train", allow_abbrev=False,
        help="train an agent (policylab train ALGO --help lists its options)",
        description="Train ALGO on ENV. Options of the algorithm's config are flags too; "
                    "`policylab train ALGO --help` lists them with their defaults.")
    t.add_argument("algo", help="algorithm name (see `policylab algorithms`)")
    t.add_argument("env", nargs="?", default=None,
                   help="Gymnasium id, e.g. CartPole-v1 (optional with --resume or --config)")
    t.add_argument("--total-timesteps", type=float, default=None, metavar="N",
                   help="environment steps to train for")
    t.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    t.add_argument("--run-dir", default=None,
                   help="directory for progress.csv and checkpoint/ (default: runs/ALGO-ENV-sSEED)")
    t.add_argument("--config", default=None, metavar="FILE.yaml",
                   help="YAML mapping of options; flags override it")
    t.add_argument("--preset", default=None, metavar="NAME",
                   help="published settings applied first, e.g. duan2016-batch (see "
                        "docs/presets.md); --config and flags override them")
    t.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue an interrupted run from its last checkpoint")
    t.add_argument("--checkpoint-every", type=int, default=10, metavar="K",
                   help="iterations between checkpoints (default: 10)")
    t.add_argument("--progress", action=argparse.BooleanOptionalAction,
                   default=sys.stderr.isatty(), help="show a progress bar (default: on a TTY)")
    t.add_argument("--threads", type=int, default=1,
                   help="PyTorch CPU threads (default: 1, fastest for small networks)")
    t.add_argument("--eval-episodes", type=int, default=10, metavar="N",
                   help="deterministic evaluation episodes after training (default: 10; 0: none)")
    algo = argv[1] if len(argv) > 1 and argv[0] == "train" and not argv[1].startswith("-") else None
    before = {act.dest for act in t._actions}
    if algo:
        _algo_flags(t, algo)
    t.set_defaults(func=cmd_train,
                   algo_fields={act.dest for act in t._actions} - before)

    e = sub.add_parser("eval", help="evaluate a saved agent or run directory")
    e.add_argument("run", help="run directory or saved agent directory")
    e.add_argument("--episodes", type=int, default=20, help="episodes (default: 20)")
    e.add_argument("--seed", type=int, default=123, help="evaluation seed (default: 123)")
    e.add_argument("--env", default=None, help="evaluate on another env id")
    e.add_argument("--stochastic", action="store_true", help="sample actions instead of the mode")
    e.add_argument("--gif", default=None, metavar="FILE.gif",
                   help="also write an animation of one episode (seed --seed) to FILE.gif")
    e.add_argument("--gif-steps", type=int, default=1000, metavar="N",
                   help="cap the animated episode at N steps (default: 1000)")
    e.set_defaults(func=cmd_eval)

    pl = sub.add_parser("plot", help="learning curves of run directories (last-100-episode "
                                     "mean, ± std over seeds)")
    pl.add_argument("runs", nargs="+", help="run directories")
    pl.add_argument("--out", default="learning_curve.png", help="PNG path")
    pl.add_argument("--x", default="timesteps", help="x column of progress.csv")
    pl.add_argument("--y", default="episode_return_mean", help="y column of progress.csv")
    pl.add_argument("--group-by", default="algo-env", choices=["algo", "env", "algo-env", "run"],
                    help="runs with the same label form one mean ± std curve")
    pl.add_argument("--smooth", type=int, default=100, metavar="N",
                    help="draw the mean return of the last N episodes, raw values faint behind "
                         "(default: 100, as SB3's ep_rew_mean; 0: raw values only)")
    pl.add_argument("--raw", action="store_true", help="draw the raw per-iteration values only")
    pl.set_defaults(func=cmd_plot)

    pr = sub.add_parser("presets", help="published settings (e.g. duan2016-batch) and sources")
    pr.add_argument("name", nargs="?", default=None,
                    help="a preset: print each field, its value and its source")
    pr.set_defaults(func=cmd_presets)

    from policylab.bench import cli_bench, cli_report
    from policylab.tabular import cli as tabular_cli

    tabular_cli.register(sub)
    cli_bench.register(sub)
    cli_report.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    try:
        if argv[:1] == ["train"]:
            args, rest = parser.parse_known_args(argv)
            args.leftover = _leftover_overrides(rest)
        else:
            args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        return int(args.func(args) or 0)
    except PolicylabError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"error: {e.filename or e} does not exist; check the path.", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader went away (`policylab bench --status db | head`): stop quietly; point
        # stdout at devnull so the interpreter's final flush does not complain either
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print("interrupted; continue with `policylab train ALGO --resume RUN_DIR`.",
              file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
