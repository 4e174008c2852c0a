"""The benchmark suites, in the row order of Duan et al. (2016), Table 1.

Each :class:`Task` carries its Table-1 row label, its protocol category (which decides the
samples per iteration, iterations, horizon and presets; see ``protocols/*.yaml``), its tuning
group (the paper tunes each group on its two starred tasks) and whether it is starred.

``classic`` is Gymnasium's classic control, for quick checks; it is not in the paper.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from policylab.errors import ConfigError

__all__ = ["ALGORITHMS", "SUITES", "Task", "suite", "suite_names", "task_info"]

ALGORITHMS = ("random", "reinforce", "tnpg", "rwr", "reps", "trpo", "cem", "cmaes", "ddpg")
"""Table 1's columns, in its order (registry names)."""


@dataclass(frozen=True)
class Task:
    """One benchmark task."""

    id: str
    """Gymnasium id, e.g. ``rllab/CartPoleBalancing-v0``."""
    label: str
    """Table-1 row label (``""`` when the paper prints no row for the task)."""
    category: str
    """Protocol category: basic, partially-observable, locomotion, hierarchical or classic."""
    group: str
    """Tuning group: the tasks whose two starred members choose the group's settings."""
    starred: bool = False
    """Marked ``*`` in Table 1: a tuning task of its group."""


_BASIC = [
    # (name, Table-1 label, starred)
    ("CartPoleBalancing", "Cart-Pole Balancing", False),
    ("CartPoleSwingUp", "Inverted Pendulum", True),
    ("MountainCar", "Mountain Car", False),
    ("AcrobotSwingUp", "Acrobot", False),
    ("DoubleInvertedPendulum", "Double Inverted Pendulum", True),
]
_LOCOMOTION = [
    ("Swimmer", "Swimmer", True),
    ("Hopper", "Hopper", False),
    ("Walker2d", "2D Walker", False),
    ("HalfCheetah", "Half-Cheetah", False),
    ("Ant", "Ant", True),
    ("SimpleHumanoid", "Simple Humanoid", False),
    ("Humanoid", "Full Humanoid", False),
]
# Table 1 prints four tasks per variant (no Double Inverted Pendulum row); the starred ones are
# Cart-Pole Balancing and Acrobot in every variant.
_PO_ROWS = {"CartPoleBalancing": ("Cart-Pole Balancing", True),
            "CartPoleSwingUp": ("Inverted Pendulum", False),
            "MountainCar": ("Mountain Car", False),
            "AcrobotSwingUp": ("Acrobot", True),
            "DoubleInvertedPendulum": ("", False)}
_HIERARCHICAL = [
    ("SwimmerGather", "Swimmer + Gathering"),
    ("AntGather", "Ant + Gathering"),
    ("SwimmerMaze", "Swimmer + Maze"),
    ("AntMaze", "Ant + Maze"),
]
_CLASSIC = [
    ("CartPole-v1", "CartPole", True),
    ("Pendulum-v1", "Pendulum", True),
    ("MountainCarContinuous-v0", "Mountain Car (continuous)", False),
    ("Acrobot-v1", "Acrobot (discrete)", False),
    ("MountainCar-v0", "Mountain Car (discrete)", False),
]


def _build() -> dict[str, tuple[Task, ...]]:
    basic = tuple(Task(f"rllab/{n}-v0", label, "basic", "basic", star)
                  for n, label, star in _BASIC)
    loco = tuple(Task(f"rllab/{n}-v0", label, "locomotion", "locomotion", star)
                 for n, label, star in _LOCOMOTION)
    po = []
    for variant in ("LS", "NO", "SI"):
        for n, _, _ in _BASIC:
            label, star = _PO_ROWS[n]
            po.append(Task(f"rllab/{n}-{variant}-v0", f"{label} ({variant})" if label else "",
                           "partially-observable", f"po-{variant}", star))
    hier = tuple(Task(f"rllab/{n}-v0", label, "hierarchical", "hierarchical")
                 for n, label in _HIERARCHICAL)
    classic = tuple(Task(i, label, "classic", "classic", star) for i, label, star in _CLASSIC)
    # Table 1's row order: basic, locomotion, partially observable, hierarchical
    return {"basic": basic, "locomotion": loco, "po": tuple(po), "hierarchical": hier,
            "classic": classic, "all": basic + loco + tuple(po) + hier}


SUITES: dict[str, tuple[Task, ...]] = _build()
_BY_ID = {t.id: t for tasks in SUITES.values() for t in tasks}


def suite_names() -> list[str]:
    return list(SUITES)


def suite(name: str) -> tuple[Task, ...]:
    """The tasks of suite ``name`` in Table-1 order; an unknown name gives one sentence."""
    key = str(name).lower()
    if key not in SUITES:
        close = difflib.get_close_matches(key, list(SUITES), n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ConfigError(
            f"unknown suite {name!r}; {hint}choose one of: {', '.join(SUITES)}.")
    return SUITES[key]


def task_info(task_id: str) -> Task:
    """The suite entry of ``task_id``, or a ``classic``-category entry for any other id. A
    variant ``ID?key=value`` (:mod:`policylab.envs.options`) is a row of its own in ID's
    category and tuning group."""
    from policylab.envs.options import split_options

    base = split_options(task_id)[0]
    info = _BY_ID.get(base)
    if info is None:
        return Task(task_id, "", "classic", task_id, False)
    if base == task_id:
        return info
    return Task(task_id, f"{info.label} [{task_id.partition('?')[2]}]" if info.label else "",
                info.category, info.group, False)
