"""Ray workers for the population methods' evaluations (CEM, CMA-ES, PGPE with ``num_workers``).

The population loop (:func:`policylab.blackbox.population.run_search`) evaluates through a
:class:`RayPopulation`: the P members split into contiguous shares, one Ray actor each; every
worker evaluates its rows with :func:`~policylab.blackbox.population.evaluate_population` on
its own env copies, seeded as the local env's copies would be, so the numbers are the local
ones. The worker pool (start, gather, replacing a lost worker) is the rollout sampler's
(:mod:`policylab.data.ray_sampler`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from policylab.blackbox.population import (
    PopulationResult,
    evaluate_population,
    make_population_env,
)
from policylab.data.ray_sampler import _shares, _WorkerPool, check_num_workers, require_ray
from policylab.errors import ConfigError

__all__ = ["PopulationWorker", "RayPopulation"]


class PopulationWorker:
    """A Ray actor: the env copies of its share of a population's members."""

    def __init__(self, env: Any, num_copies: int, seed: int) -> None:
        torch.set_num_threads(1)
        self.venv = make_population_env(env, num_copies, seed)
        self.policy: torch.nn.Module | None = None

    def pid(self) -> int:
        return os.getpid()

    def evaluate(self, thetas: np.ndarray, lo: int, hi: int, policy_box: list,
                 episodes_per_member: int, seed: int, max_episode_steps: int | None
                 ) -> dict[str, Any]:
        """One episode per copy for members ``lo … hi − 1`` of ``thetas (P, dim)``, the
        copies reset with ``seed`` (copy ``i`` of this share: ``seed + i``)."""
        import ray

        t0 = time.perf_counter()
        if self.policy is None:
            (self.policy,) = ray.get(policy_box[0])
        res = evaluate_population(self.venv, self.policy, np.array(thetas[lo:hi]),
                                  episodes_per_member, seed, max_episode_steps)
        return {"episode_returns": res.episode_returns, "episode_lengths": res.episode_lengths,
                "pid": os.getpid(), "eval_time": time.perf_counter() - t0}


class RayPopulation(_WorkerPool):
    """Evaluate populations of ``popsize`` members on ``num_workers`` Ray actors (module
    docstring): :meth:`evaluate` is
    :func:`~policylab.blackbox.population.evaluate_population` on a ``popsize · e``-copy env,
    number for number."""

    label = "Ray population worker"
    redo = "its members' episodes were played again with the same seeds"

    def __init__(self, env: Any, policy: torch.nn.Module, popsize: int,
                 episodes_per_member: int, num_workers: int, *, seed: int,
                 note: Callable[[str], None] | None = None) -> None:
        check_num_workers(num_workers, int(popsize), "popsize")
        self._ray = ray = require_ray(num_workers)
        self.popsize, self.k = int(popsize), int(episodes_per_member)
        self.slices = _shares(self.popsize, num_workers)  # members of each worker
        self._start(PopulationWorker, [(env, (s.stop - s.start) * self.k,
                                        int(seed) + s.start * self.k)
                                       for s in self.slices], note)
        self._box = [ray.put((policy,))]
        self.last_timing: dict[str, float] = {}

    def evaluate(self, thetas: np.ndarray, seed: int, max_episode_steps: int | None = None
                 ) -> PopulationResult:
        """Every member's ``e`` episodes; copy ``i`` of the whole population is reset with
        ``seed + i`` as in the local env. Returns a ``PopulationResult``."""
        t0 = time.perf_counter()
        thetas = np.asarray(thetas)
        if len(thetas) != self.popsize:
            raise ConfigError(f"{len(thetas)} members were asked for but the Ray population "
                              f"workers were built for popsize={self.popsize}; keep popsize "
                              "fixed during a run.")
        ref = self._ray.put(thetas)  # once, for all workers
        k, s = self.k, self.slices
        results = self._gather(
            lambda j: self.workers[j].evaluate.remote(
                ref, s[j].start, s[j].stop, self._box, k, seed + s[j].start * k,
                max_episode_steps),
            "an evaluation")
        ep_ret = np.concatenate([r["episode_returns"] for r in results])  # (P, k)
        ep_len = np.concatenate([r["episode_lengths"] for r in results])  # (P, k)
        self.last_timing = {"total": time.perf_counter() - t0,
                            "eval_max": max(r["eval_time"] for r in results)}
        return PopulationResult(ep_ret.mean(axis=1), ep_ret, ep_len, int(ep_len.sum()))

    def close(self) -> None:
        self._kill_workers()
