"""The report's pictures as PNG bytes (matplotlib, Agg): a task's learning curves, the
aggregates with their intervals, the performance profiles."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from policylab.bench import paper
from policylab.bench.report.model import Curve, Row, StoreData
from policylab.plotting import rolling_mean


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    _plt().close(fig)
    return buf.getvalue()


def _color(algo: str, algos: Sequence[str]) -> Any:
    cmap = _plt().get_cmap("tab10" if len(algos) <= 10 else "tab20")
    return cmap(list(algos).index(algo) % cmap.N)


def _band(curves: list[Curve], window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray]:
    """x, raw mean, smoothed mean, smoothed std (ddof 1) over seeds on a common grid."""
    if all(c.x.shape == curves[0].x.shape and np.array_equal(c.x, curves[0].x) for c in curves):
        grid = curves[0].x
        raw = np.stack([c.y for c in curves])
        smooth = np.stack([rolling_mean(c.y, window) for c in curves])
    else:  # different iteration sizes: interpolate onto the range all seeds cover
        lo, hi = max(c.x[0] for c in curves), min(c.x[-1] for c in curves)
        grid = np.linspace(lo, hi, 200) if hi > lo else np.array([lo])
        raw = np.stack([np.interp(grid, c.x, c.y) for c in curves])
        smooth = np.stack([np.interp(grid, c.x, rolling_mean(c.y, window)) for c in curves])
    std = smooth.std(0, ddof=1) if len(curves) > 1 else np.zeros(grid.shape)
    return grid, raw.mean(0), smooth.mean(0), std


def curve_png(row: Row, stores: Sequence[StoreData], algos: Sequence[str], window: int
              ) -> bytes | None:
    """The learning curves of one task; None if no done run has a curve."""
    lines = []
    for si, s in enumerate(stores):
        for a in algos:
            curves = [s.curves[r.id] for r in s.group(row.task, a)
                      if r.id in s.curves and s.curves[r.id].x.size]
            if curves:
                lines.append((si, s, a, curves))
    if not lines:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.6 if len(stores) == 1 else 8.2, 3.8), dpi=110)
    styles = ["-", "--"]
    for si, s, a, curves in lines:
        x, raw, smooth, std = _band(curves, window)
        color = _color(a, algos)
        name = paper.ALGO_LABELS.get(a, a)
        label = f"{name} (n={len(curves)})" + (f" [{s.label}]" if len(stores) > 1 else "")
        ax.plot(x, raw, color=color, lw=0.7, alpha=0.25, ls=styles[si % 2])
        ax.plot(x, smooth, color=color, lw=1.7, ls=styles[si % 2], label=label)
        if len(curves) > 1:
            ax.fill_between(x, smooth - std, smooth + std, color=color, alpha=0.15, lw=0)
    ax.set_title(f"{row.label} ({row.task})", fontsize=10)
    ax.set_xlabel("timesteps")
    ax.set_ylabel("average return per iteration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.text(0.99, 0.01, f"rolling mean over {window} iterations (raw: faint); band: ± std over "
             "seeds", ha="right", va="bottom", fontsize=6, color="0.4")
    fig.tight_layout()
    return _png(fig)


def aggregate_png(agg: dict[str, Any], stores: Sequence[StoreData], algos: Sequence[str],
                  confidence: float) -> bytes:
    """IQM and mean of normalized scores with their intervals, one line per algorithm."""
    plt = _plt()
    names = [a for a in algos if any(a in s["aggregate"] for s in agg["stores"])]
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 0.45 * max(len(names), 3) + 1.2), dpi=110,
                             sharey=True)
    offsets = [0.0] if len(stores) == 1 else [-0.15, 0.15]
    for ax, stat in zip(axes, ("iqm", "mean")):
        for si, s in enumerate(agg["stores"]):
            for i, a in enumerate(names):
                if a not in s["aggregate"]:
                    continue
                v = s["aggregate"][a][stat]
                y = i + offsets[si]
                color = _color(a, algos)
                ax.plot([v["lo"], v["hi"]], [y, y], color=color, lw=5 if si == 0 else 3,
                        alpha=0.45, solid_capstyle="butt")
                ax.plot([v["value"]], [y], marker="o" if si == 0 else "D", color=color, ms=5)
        ax.axvline(0.0, color="0.6", lw=0.8, ls=":")
        ax.axvline(1.0, color="0.6", lw=0.8, ls="--")
        ax.set_title("IQM" if stat == "iqm" else "mean", fontsize=10)
        ax.set_xlabel("normalized score (0 = Random, 1 = paper's best)", fontsize=8)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(names)), [paper.ALGO_LABELS.get(a, a) for a in names])
    axes[0].invert_yaxis()
    if len(stores) > 1:
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color="0.3", marker=m, ls="", label=s.label)
                   for m, s in zip("oD", stores)]
        axes[1].legend(handles=handles, fontsize=8, loc="lower right")
    fig.suptitle(f"Aggregates over tasks, {confidence:.0%} stratified-bootstrap intervals",
                 fontsize=10)
    fig.tight_layout()
    return _png(fig)


def profiles_png(agg: dict[str, Any], stores: Sequence[StoreData], algos: Sequence[str]
                 ) -> bytes:
    """Performance profiles (fraction of runs above τ) with their bands."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.4, 3.8), dpi=110)
    taus = agg["taus"]
    for si, s in enumerate(agg["stores"]):
        for a in algos:
            if a not in s["profiles"]:
                continue
            p = s["profiles"][a]
            color = _color(a, algos)
            label = paper.ALGO_LABELS.get(a, a) + (f" [{stores[si].label}]"
                                                   if len(stores) > 1 else "")
            ax.plot(taus, p["value"], color=color, lw=1.6, ls="-" if si == 0 else "--",
                    label=label)
            ax.fill_between(taus, p["lo"], p["hi"], color=color, alpha=0.12, lw=0)
    ax.axvline(1.0, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("normalized score τ (0 = Random, 1 = paper's best)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title("Performance profiles", fontsize=10)
    fig.tight_layout()
    return _png(fig)
