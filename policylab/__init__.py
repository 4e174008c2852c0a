"""policylab: the reinforcement-learning canon in one readable codebase.

>>> import policylab as pl
>>> agent = pl.train("ppo", "CartPole-v1", total_timesteps=100_000, seed=0)
>>> returns = agent.evaluate(n_episodes=20, seed=123)
"""

from __future__ import annotations

from typing import Any

# Before anything loads torch's or NumPy's math libraries: pin their code paths so the same seed
# gives the same numbers on any machine of our kind (policylab/numerics.py).
from policylab import numerics as _numerics

_numerics.configure()

__version__ = "0.1.0"

# Register the native and Duan et al. (2016) task ids (``policylab/…``, ``rllab/…``) with
# Gymnasium, so ``import policylab`` is enough before ``gymnasium.make("rllab/Hopper-v0")``.
# This imports Gymnasium and NumPy (not torch, MuJoCo or Box2D, which load on first use).
import policylab.envs  # noqa: E402, F401

__all__ = ["Agent", "algorithms", "load", "tabular", "train", "__version__"]


def __getattr__(name: str) -> Any:
    # Lazy imports keep `import policylab` (and `policylab --help`) fast: torch loads on first use.
    if name == "train":
        from policylab.api import train

        return train
    if name == "load":
        from policylab.agent import load

        return load
    if name == "Agent":
        from policylab.agent import Agent

        return Agent
    if name == "algorithms":
        from policylab.registry import algorithms

        return algorithms
    if name in ("tabular", "envs", "nn", "data", "optim", "algos", "blackbox", "bench", "presets"):
        import importlib

        return importlib.import_module(f"policylab.{name}")
    raise AttributeError(f"module 'policylab' has no attribute {name!r}")
