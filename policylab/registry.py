"""The algorithm registry: names → (Config, build_policy, train).

Algorithms register themselves when :mod:`policylab.algos` is imported; :func:`get` imports it
lazily so ``import policylab`` stays fast.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from policylab.errors import ConfigError


@dataclass(frozen=True)
class AlgoSpec:
    """What :func:`policylab.train` needs to know about one algorithm."""

    name: str
    config_cls: type
    build_policy: Callable[..., Any]
    train: Callable[..., Any]
    action_spaces: tuple[str, ...]
    paper: str
    summary: str = ""


_REGISTRY: dict[str, AlgoSpec] = {}


def register(name: str, config_cls: type, build_policy: Callable[..., Any],
             train: Callable[..., Any], *, action_spaces: tuple[str, ...] = ("discrete", "box"),
             paper: str = "", summary: str = "") -> None:
    """Make an algorithm available to :func:`policylab.train` and the CLI under ``name``."""
    config_cls.algo_name = name
    _REGISTRY[name] = AlgoSpec(name, config_cls, build_policy, train, tuple(action_spaces),
                               paper, summary)


def _load() -> None:
    importlib.import_module("policylab.algos")


def algorithms() -> list[str]:
    """Registered algorithm names, sorted."""
    _load()
    return sorted(_REGISTRY)


def get(name: str) -> AlgoSpec:
    """The spec of ``name``; an unknown name gives one sentence with the closest names."""
    _load()
    key = str(name).lower().replace("-", "_")
    if key not in _REGISTRY:
        close = difflib.get_close_matches(key, sorted(_REGISTRY), n=3)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise ConfigError(
            f"unknown algorithm {name!r}; {hint}choose one of: {', '.join(sorted(_REGISTRY))}."
        )
    return _REGISTRY[key]


def config_classes() -> dict[str, type]:
    """Every registered algorithm's config class, to tell which algorithm owns an option."""
    _load()
    return {n: s.config_cls for n, s in _REGISTRY.items()}
