"""Table 1 of Duan et al. 2016 ("Benchmarking Deep Reinforcement Learning for Continuous Control",
ICML 2016) as data: mean ± std of the paper's metric over 5 seeds per cell.

The metric is the mean over training iterations of each iteration's average undiscounted return
(the caption's "average return over all training iterations"; rllab's per-iteration AverageReturn).
Rows keep the paper's order and labels (``*`` marks the tasks the hyper-parameters were tuned
on); cells are keyed by policylab's task ids and algorithm names. The paper prints "N/A" (CMA-ES
on the largest tasks) and "–" (no DDPG on the partially observable tasks); both are missing
cells here (``None``) with the reason in :data:`MISSING_REASON`.

Signs: the text the table was transcribed from lost most minus signs. Every Mountain Car and
Acrobot entry is negative (their per-step rewards are negative) and Random on the swing-up task
is −153.4; the other entries are as printed. In the three "Inverted Pendulum (LS/NO/SI)" rows
some signs are certainly lost: the per-step reward is cos θ ≤ 1 over a 100-step horizon, so a
return of 122.1 is impossible. In "Ant + Gathering" the robot is paid −10 when it falls (and
the episode ends) and ±1 per object, so an ant that falls about once a run scores near −6: the
printed Random 5.8 ± 5.0 and the ≈ 5 of RWR, REPS and CEM are almost certainly negative (our
random ant: −4.7), while the near-zero entries may be either. Those four rows carry
``sign_doubtful`` and the report says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ALGOS: tuple[str, ...] = ("random", "reinforce", "tnpg", "rwr", "reps", "trpo", "cem", "cmaes",
                          "ddpg")
"""The table's columns, in its order, as policylab's algorithm names."""

ALGO_LABELS: dict[str, str] = {
    "random": "Random", "reinforce": "REINFORCE", "tnpg": "TNPG", "rwr": "RWR", "reps": "REPS",
    "trpo": "TRPO", "cem": "CEM", "cmaes": "CMA-ES", "ddpg": "DDPG",
}

N_SEEDS = 5
"""Seeds behind every cell of the table."""

PRINTED_PRECISION = 0.05
"""Half a unit of the printed last digit: every mean and std is rounded to one decimal."""

SOURCE = ("Duan, Chen, Houthooft, Schulman, Abbeel. Benchmarking Deep Reinforcement Learning "
          "for Continuous Control. ICML 2016, Table 1.")


@dataclass(frozen=True)
class PaperCell:
    """One printed entry: mean ± std over ``n`` seeds."""

    mean: float
    std: float
    n: int = N_SEEDS


@dataclass(frozen=True)
class PaperRow:
    """One row of Table 1."""

    task: str
    """policylab task id, e.g. ``rllab/CartPoleBalancing-v0``."""
    label: str
    """The paper's row label (``*``: a task the hyper-parameters were tuned on)."""
    category: str
    """``basic``, ``locomotion``, ``partially-observable`` or ``hierarchical``."""
    cells: dict[str, PaperCell | None]
    """Algorithm name → printed entry, ``None`` where the paper has none."""
    missing: dict[str, str]
    """Algorithm name → why the paper has no entry (``N/A`` or ``–`` as printed)."""
    sign_doubtful: bool = False
    """True where some printed signs are known to be lost (see the module docstring)."""

    @property
    def tuned(self) -> bool:
        return self.label.endswith("*")


MISSING_REASON = {"N/A": "N/A in the paper", "–": "not in the paper (–)"}


def _parse(task: str, label: str, category: str, text: str, *,
           sign_doubtful: bool = False) -> PaperRow:
    """``text``: the row's entries in column order, ``mean±std`` or ``N/A`` / ``–``; a row of
    8 entries has no DDPG column (the partially observable rows)."""
    entries = text.split()
    if len(entries) == len(ALGOS) - 1:
        entries.append("–")
    if len(entries) != len(ALGOS):
        raise ValueError(f"row {label!r} has {len(entries)} entries, expected {len(ALGOS)}")
    cells: dict[str, PaperCell | None] = {}
    missing: dict[str, str] = {}
    for algo, entry in zip(ALGOS, entries):
        if entry in MISSING_REASON:
            cells[algo] = None
            missing[algo] = entry
            continue
        mean, std = entry.split("±")
        cells[algo] = PaperCell(float(mean), float(std))
    return PaperRow(task, label, category, cells, missing, sign_doubtful)


_B, _L, _P, _H = "basic", "locomotion", "partially-observable", "hierarchical"

TABLE1: tuple[PaperRow, ...] = (
    _parse("rllab/CartPoleBalancing-v0", "Cart-Pole Balancing", _B,
           "77.1±0.0 4693.7±14.0 3986.4±748.9 4861.5±12.3 565.6±137.6 4869.8±37.6 4815.4±4.8 "
           "2440.4±568.3 4634.4±87.8"),
    _parse("rllab/CartPoleSwingUp-v0", "Inverted Pendulum*", _B,
           "-153.4±0.2 13.4±18.0 209.7±55.5 84.7±13.8 113.3±4.6 247.2±76.1 38.2±25.7 40.1±5.7 "
           "40.0±244.6"),
    _parse("rllab/MountainCar-v0", "Mountain Car", _B,
           "-415.4±0.0 -67.1±1.0 -66.5±4.5 -79.4±1.1 -275.6±166.3 -61.7±0.9 -66.0±2.4 -85.0±7.7 "
           "-288.4±170.3"),
    _parse("rllab/AcrobotSwingUp-v0", "Acrobot", _B,
           "-1904.5±1.0 -508.1±91.0 -395.8±121.2 -352.7±35.9 -1001.5±10.8 -326.0±24.4 "
           "-436.8±14.7 -785.6±13.1 -223.6±5.8"),
    _parse("rllab/DoubleInvertedPendulum-v0", "Double Inverted Pendulum*", _B,
           "149.7±0.1 4116.5±65.2 4455.4±37.6 3614.8±368.1 446.7±114.8 4412.4±50.4 2566.2±178.9 "
           "1576.1±51.3 2863.4±154.0"),
    _parse("rllab/Swimmer-v0", "Swimmer*", _L,
           "1.7±0.1 92.3±0.1 96.0±0.2 60.7±5.5 3.8±3.3 96.0±0.2 68.8±2.4 64.9±1.4 85.8±1.8"),
    _parse("rllab/Hopper-v0", "Hopper", _L,
           "8.4±0.0 714.0±29.3 1155.1±57.9 553.2±71.0 86.7±17.6 1183.3±150.0 63.1±7.8 20.3±14.3 "
           "267.1±43.5"),
    _parse("rllab/Walker2d-v0", "2D Walker", _L,
           "1.7±0.0 506.5±78.8 1382.6±108.2 136.0±15.9 37.0±38.1 1353.8±85.0 84.5±19.2 77.1±24.3 "
           "318.4±181.6"),
    _parse("rllab/HalfCheetah-v0", "Half-Cheetah", _L,
           "90.8±0.3 1183.1±69.2 1729.5±184.6 376.1±28.2 34.5±38.0 1914.0±120.1 330.4±274.8 "
           "441.3±107.6 2148.6±702.7"),
    _parse("rllab/Ant-v0", "Ant*", _L,
           "13.4±0.7 548.3±55.5 706.0±127.7 37.6±3.1 39.0±9.8 730.2±61.3 49.2±5.9 17.8±15.5 "
           "326.2±20.8"),
    _parse("rllab/SimpleHumanoid-v0", "Simple Humanoid", _L,
           "41.5±0.2 128.1±34.0 255.0±24.5 93.3±17.4 28.3±4.7 269.7±40.3 60.6±12.9 28.7±3.9 "
           "99.4±28.1"),
    _parse("rllab/Humanoid-v0", "Full Humanoid", _L,
           "13.2±0.1 262.2±10.5 288.4±25.2 46.7±5.6 41.7±6.1 287.0±23.4 36.9±2.9 N/A "
           "119.0±31.2"),
    _parse("rllab/CartPoleBalancing-LS-v0", "Cart-Pole Balancing (LS)*", _P,
           "77.1±0.0 420.9±265.5 945.1±27.8 68.9±1.5 898.1±22.1 960.2±46.0 227.0±223.0 68.0±1.6"),
    _parse("rllab/CartPoleSwingUp-LS-v0", "Inverted Pendulum (LS)", _P,
           "122.1±0.1 13.4±3.2 0.7±6.1 107.4±0.2 87.2±8.0 4.5±4.1 81.2±33.2 62.4±3.4",
           sign_doubtful=True),
    _parse("rllab/MountainCar-LS-v0", "Mountain Car (LS)", _P,
           "-83.0±0.0 -81.2±0.6 -65.7±9.0 -81.7±0.1 -82.6±0.4 -64.2±9.5 -68.9±1.3 -73.2±0.6"),
    _parse("rllab/AcrobotSwingUp-LS-v0", "Acrobot (LS)*", _P,
           "-393.2±0.0 -128.9±11.6 -84.6±2.9 -235.9±5.3 -379.5±1.4 -83.3±9.9 -149.5±15.3 "
           "-159.9±7.5"),
    _parse("rllab/CartPoleBalancing-NO-v0", "Cart-Pole Balancing (NO)*", _P,
           "101.4±0.1 616.0±210.8 916.3±23.0 93.8±1.2 99.6±7.2 606.2±122.2 181.4±32.1 "
           "104.4±16.0"),
    _parse("rllab/CartPoleSwingUp-NO-v0", "Inverted Pendulum (NO)", _P,
           "122.2±0.1 6.5±1.1 11.5±0.5 110.0±1.4 119.3±4.2 10.4±2.2 55.6±16.7 80.3±2.8",
           sign_doubtful=True),
    _parse("rllab/MountainCar-NO-v0", "Mountain Car (NO)", _P,
           "-83.0±0.0 -74.7±7.8 -64.5±8.6 -81.7±0.1 -82.9±0.1 -60.2±2.0 -67.4±1.4 -73.5±0.5"),
    _parse("rllab/AcrobotSwingUp-NO-v0", "Acrobot (NO)*", _P,
           "-393.5±0.0 -186.7±31.3 -164.5±13.4 -233.1±0.4 -258.5±14.0 -149.6±8.6 -213.4±6.3 "
           "-236.6±6.2"),
    _parse("rllab/CartPoleBalancing-SI-v0", "Cart-Pole Balancing (SI)*", _P,
           "76.3±0.1 431.7±274.1 980.5±7.3 69.0±2.8 702.4±196.4 980.3±5.1 746.6±93.2 71.6±2.9"),
    _parse("rllab/CartPoleSwingUp-SI-v0", "Inverted Pendulum (SI)", _P,
           "121.8±0.2 5.3±5.6 14.8±1.7 108.7±4.7 92.8±23.9 14.1±0.9 51.8±10.6 63.1±4.8",
           sign_doubtful=True),
    _parse("rllab/MountainCar-SI-v0", "Mountain Car (SI)", _P,
           "-82.7±0.0 -63.9±0.2 -61.8±0.4 -81.4±0.1 -80.7±2.3 -61.6±0.4 -63.9±1.0 -66.9±0.6"),
    _parse("rllab/AcrobotSwingUp-SI-v0", "Acrobot (SI)*", _P,
           "-387.8±1.0 -169.1±32.3 -156.6±38.9 -233.2±2.6 -216.1±7.7 -170.9±40.3 -250.2±13.7 "
           "-245.0±5.5"),
    _parse("rllab/SwimmerGather-v0", "Swimmer + Gathering", _H,
           "0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0"),
    _parse("rllab/AntGather-v0", "Ant + Gathering", _H,
           "5.8±5.0 0.1±0.1 0.4±0.1 5.5±0.5 6.7±0.7 0.4±0.0 4.7±0.7 N/A 0.3±0.3",
           sign_doubtful=True),
    _parse("rllab/SwimmerMaze-v0", "Swimmer + Maze", _H,
           "0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0"),
    _parse("rllab/AntMaze-v0", "Ant + Maze", _H,
           "0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 0.0±0.0 N/A 0.0±0.0"),
)
"""The 28 rows of Table 1 in the paper's order."""

_BY_TASK = {row.task: row for row in TABLE1}


def row(task: str) -> PaperRow | None:
    """The paper's row for ``task``, ``None`` for a task the table does not have."""
    return _BY_TASK.get(task)


def cell(task: str, algo: str) -> PaperCell | None:
    """The paper's entry for (``task``, ``algo``), ``None`` where it has none."""
    r = _BY_TASK.get(task)
    return None if r is None else r.cells.get(algo)


def normalization(task: str) -> tuple[float, float] | None:
    """``(Random's mean, the best mean of the row)`` from the paper, the two reference points
    of the normalized score ``(x − random) / (best − random)``; ``None`` where the row has no
    spread (every entry equal, e.g. the maze rows), whose signs are in doubt (as printed, Random
    is the best of those rows) or the task is not in the table."""
    r = _BY_TASK.get(task)
    if r is None or r.sign_doubtful or r.cells.get("random") is None:
        return None
    lo = r.cells["random"].mean  # type: ignore[union-attr]
    hi = max(c.mean for c in r.cells.values() if c is not None)
    if not math.isfinite(hi - lo) or hi - lo <= 0:
        return None
    return lo, hi
