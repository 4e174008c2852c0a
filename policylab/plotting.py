"""Learning-curve pictures (PNG through matplotlib's Agg backend)."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from policylab.checkpoint import atomic_write_bytes
from policylab.errors import PolicylabError
from policylab.logging import CSV_NAME, read_csv


def _run_label(run_dir: Path, group_by: str) -> str:
    meta = {}
    for cand in (run_dir / "checkpoint" / "config.json", run_dir / "config.json"):
        if cand.is_file():
            try:
                meta = json.loads(cand.read_text())
            except ValueError:
                meta = {}
            break
    algo, env = meta.get("algo", "?"), meta.get("env_id") or "custom env"
    if group_by == "algo":
        return str(algo)
    if group_by == "env":
        return str(env)
    if group_by == "algo-env":
        return f"{algo} · {env}"
    return run_dir.name


def load_curve(run_dir: str | Path, x: str = "timesteps",
               y: str = "episode_return_mean") -> tuple[np.ndarray, np.ndarray]:
    """``(x, y)`` arrays from a run's ``progress.csv``, rows without a value of ``y`` dropped."""
    path = Path(run_dir) / CSV_NAME
    if not path.is_file():
        raise PolicylabError(
            f"{str(run_dir)!r} has no {CSV_NAME}; pass run directories written by "
            "`policylab train --run-dir`."
        )
    rows = read_csv(path)
    if rows and (x not in rows[0] or y not in rows[0]):
        missing = x if x not in rows[0] else y
        raise PolicylabError(
            f"{str(path)!r} has no column {missing!r}; choose one of: {', '.join(rows[0])}."
        )
    xs = np.array([r[x] for r in rows if not math.isnan(r[y])], dtype=float)
    ys = np.array([r[y] for r in rows if not math.isnan(r[y])], dtype=float)
    return xs, ys


def plot_learning_curves(run_dirs: Sequence[str | Path], out: str | Path, *,
                         x: str = "timesteps", y: str = "episode_return_mean",
                         group_by: str = "algo-env", title: str | None = None) -> Path:
    """Write a PNG with one curve per group of runs: the mean over runs (seeds) and a ±1 std
    band, each run linearly interpolated onto a common grid over their shared x range."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not run_dirs:
        raise PolicylabError("no run directories given; pass at least one to plot.")
    groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for d in run_dirs:
        xs, ys = load_curve(d, x, y)
        if len(xs):
            groups.setdefault(_run_label(Path(d), group_by), []).append((xs, ys))
    if not groups:
        raise PolicylabError(
            f"none of the runs has a value of {y!r} yet (no episode finished); train longer."
        )
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for label, curves in groups.items():
        if len(curves) == 1:
            ax.plot(curves[0][0], curves[0][1], label=label, lw=1.6)
            continue
        lo = max(c[0][0] for c in curves)
        hi = min(c[0][-1] for c in curves)
        grid = np.linspace(lo, hi, 200) if hi > lo else np.array([lo])
        stack = np.stack([np.interp(grid, cx, cy) for cx, cy in curves])
        mean, std = stack.mean(0), stack.std(0)
        (line,) = ax.plot(grid, mean, label=f"{label} (n={len(curves)})", lw=1.8)
        ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    ax.set_xlabel(x.replace("_", " "))
    ax.set_ylabel(y.replace("_", " "))
    several = any(len(c) > 1 for c in groups.values())
    ax.set_title(title or ("learning curve (mean ± std over runs)" if several
                           else "learning curve"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue())
    return out
