"""Hyper-parameter schedules as functions of training progress p ∈ [0, 1].

p = 0 at the start of training and 1 at ``total_timesteps`` (``run.progress``).  A config field
that may be scheduled accepts a float, a :data:`Schedule`, or a string parsed by :func:`parse`:

- ``"3e-4"`` → ``constant(3e-4)``;
- ``"lin_3e-4"`` → ``linear(3e-4, 0.0)`` (anneal to zero, as in CleanRL's ``anneal_lr``);
- ``"lin_3e-4_1e-5"`` → ``linear(3e-4, 1e-5)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from policylab.errors import ConfigError

Schedule = Callable[[float], float]
"""progress p ∈ [0, 1] → value."""


def _clip(p: float) -> float:
    return min(max(float(p), 0.0), 1.0)


@dataclass(frozen=True)
class _Constant:
    v: float

    def __call__(self, p: float) -> float:
        return self.v


@dataclass(frozen=True)
class _Linear:
    start: float
    end: float

    def __call__(self, p: float) -> float:
        return self.start + (self.end - self.start) * _clip(p)


def constant(v: float) -> Schedule:
    """p ↦ v (a picklable callable)."""
    return _Constant(float(v))


def linear(start: float, end: float) -> Schedule:
    """p ↦ start + (end − start)·p, with p clipped to [0, 1] (a picklable callable)."""
    return _Linear(float(start), float(end))


def _number(text: str, value: object, name: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not math.isfinite(x):
        raise ConfigError(_bad(value, name)) from None
    return x


def _bad(value: object, name: str) -> str:
    return (
        f"{name} must be a number, 'lin_<start>' or 'lin_<start>_<end>', got {value!r}; "
        "write e.g. 3e-4 or 'lin_3e-4'."
    )


def parse(value: float | str | Schedule, name: str = "schedule") -> Schedule:
    """A :data:`Schedule` from a number, a string (see the module docstring) or a schedule.

    Args:
        value: a finite number, ``"<float>"``, ``"lin_<start>"``, ``"lin_<start>_<end>"``, or a
            callable (returned unchanged).
        name: the config field, used in the error message.

    Raises:
        ConfigError: for anything else (booleans, NaN/inf, malformed strings).
    """
    if isinstance(value, bool):
        raise ConfigError(_bad(value, name))
    if isinstance(value, int | float):
        if not math.isfinite(value):
            raise ConfigError(_bad(value, name))
        return constant(value)
    if isinstance(value, str):
        text = value.strip().lower()
        if text.startswith("lin_"):
            parts = text[4:].split("_")
            if len(parts) not in (1, 2):
                raise ConfigError(_bad(value, name))
            start = _number(parts[0], value, name)
            end = _number(parts[1], value, name) if len(parts) == 2 else 0.0
            return linear(start, end)
        return constant(_number(text, value, name))
    if callable(value):
        return value
    raise ConfigError(_bad(value, name))
