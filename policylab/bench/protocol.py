"""Benchmark protocols as data: ``policylab/bench/protocols/<name>.yaml`` (or any YAML file).

A protocol gives, per task category, the samples per iteration (``batch_size``), ``iterations``,
``horizon`` and ``discount``, per algorithm its kind and preset, and per task the variant it runs
(``tasks``: constructor options such as a cart-pole's ``reset_mode``, written into the run's env
id as ``ID?key=value``, :mod:`policylab.envs.options`); every number is written
``{value: ..., source: "..."}``. ``extends`` starts from another protocol, ``scale`` multiplies
every category's ``batch_size`` / ``iterations`` (``quick`` is ``paper`` scaled down).

:meth:`Protocol.run_config` turns (task, algorithm, overrides) into the full, validated run
configuration stored with each run: the env id, the horizon, the budget and the algorithm's
complete Config as JSON. The budget of an algorithm kind:

- ``batch`` (REINFORCE, TNPG, RWR, REPS, TRPO, Random): ``num_envs · num_steps = batch_size``
  with one horizon-long segment per copy, ``total_timesteps = iterations · batch_size``;
- ``blackbox`` (CEM, CMA-ES): the same step budget, episodes cut at the horizon; an entry
  ``iteration: samples`` makes an iteration ``batch_size`` samples (populations asked until
  their episodes reach it, rllab's ``batch_size`` criterion) instead of one population;
- ``ddpg``: ``iterations`` epochs of ``batch_size`` env steps, one gradient step per env step.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from policylab.envs.options import split_options, with_options
from policylab.errors import ConfigError, EnvError

__all__ = ["Protocol", "load_protocol", "protocol_names"]

_KINDS = ("batch", "blackbox", "ddpg")
_CATEGORY_NUMBERS = ("batch_size", "iterations", "horizon", "discount")


def protocol_names() -> list[str]:
    """The protocols shipped with policylab."""
    root = resources.files("policylab.bench").joinpath("protocols")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def _read_yaml(name_or_path: str) -> tuple[str, dict[str, Any]]:
    p = Path(name_or_path)
    if name_or_path in protocol_names():
        text = resources.files("policylab.bench").joinpath(
            "protocols", f"{name_or_path}.yaml").read_text(encoding="utf-8")
        name = name_or_path
    elif p.suffix in (".yaml", ".yml") and p.is_file():
        text, name = p.read_text(), p.stem
    else:
        close = difflib.get_close_matches(str(name_or_path), protocol_names(), n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ConfigError(f"unknown protocol {name_or_path!r}; {hint}pass one of "
                          f"{', '.join(protocol_names())} or a protocol YAML file.")
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError:
        raise ConfigError(f"protocol {name_or_path!r} is not valid YAML; fix its syntax.") from None
    if not isinstance(data, dict):
        raise ConfigError(f"protocol {name_or_path!r} must be a YAML mapping.")
    return name, data


def _value(entry: Any, where: str) -> Any:
    """``{value, source}`` → value; a bare number is refused (every number needs a source)."""
    if isinstance(entry, dict) and "value" in entry:
        if not entry.get("source"):
            raise ConfigError(f"protocol entry {where} has no source; write "
                              "{value: ..., source: \"...\"}.")
        return entry["value"]
    raise ConfigError(f"protocol entry {where} must be {{value: ..., source: \"...\"}}, "
                      f"not {entry!r}.")


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and "value" not in v:
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


@dataclass(frozen=True)
class CategoryBudget:
    """The numbers a protocol gives one task category."""

    batch_size: int
    iterations: int
    horizon: int | None
    discount: float
    presets: dict[str, str | None]
    skip: tuple[str, ...]


@cache
def _env_limit(task_id: str) -> int | None:
    """The registered time limit of a Gymnasium id; an unknown id gives one sentence."""
    import gymnasium as gym

    import policylab.envs  # noqa: F401 - registers the rllab/... ids
    from policylab.envs.classic import register_native_envs

    register_native_envs()
    try:
        spec = gym.spec(task_id)
    except Exception:  # gymnasium raises several error types for unknown ids
        ids = list(gym.registry)
        close = difflib.get_close_matches(task_id, ids, n=2)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise EnvError(f"unknown task {task_id!r}; {hint}pass a registered Gymnasium id or a "
                       "suite (`policylab bench --help`).") from None
    return spec.max_episode_steps


class Protocol:
    """A loaded protocol (see the module docstring)."""

    def __init__(self, name: str, data: dict[str, Any]) -> None:
        self.name = name
        self.data = data
        self.description = str(data.get("description", "")).strip()
        self.eval_episodes = int(_value(data["eval_episodes"], "eval_episodes"))
        self.checkpoint_every = int(_value(data["checkpoint_every"], "checkpoint_every"))
        scale = dict(data.get("scale") or {})
        scaled = scale.pop("categories", None)  # which categories the factors apply to (all)
        self._scale = {k: float(_value(v, f"scale.{k}")) for k, v in scale.items()}
        bad = set(self._scale) - {"batch_size", "iterations"}
        if bad:
            raise ConfigError(f"protocol {name!r} scales {sorted(bad)}; only batch_size and "
                              "iterations can be scaled.")
        self.categories: dict[str, CategoryBudget] = {}
        for cat, entry in (data.get("categories") or {}).items():
            nums = {k: _value(entry[k], f"categories.{cat}.{k}") for k in _CATEGORY_NUMBERS}
            if scaled is None or cat in scaled:
                for k in ("batch_size", "iterations"):
                    nums[k] = max(1, int(round(nums[k] * self._scale.get(k, 1.0))))
            self.categories[cat] = CategoryBudget(
                batch_size=nums["batch_size"], iterations=nums["iterations"],
                horizon=None if nums["horizon"] is None else int(nums["horizon"]),
                discount=float(nums["discount"]), presets=dict(entry.get("presets") or {}),
                skip=tuple(entry.get("skip") or ()))
        # task variants: constructor options of a task (a cart-pole's reset, the acrobot's
        # torque range), each {value, source}; written into the run's env id
        self.tasks: dict[str, dict[str, Any]] = {
            str(task): {k: _value(v, f"tasks.{task}.{k}") for k, v in (opts or {}).items()}
            for task, opts in (data.get("tasks") or {}).items()}
        self.algorithms: dict[str, dict[str, Any]] = {}
        for algo, entry in (data.get("algorithms") or {}).items():
            entry = dict(entry or {})
            if entry.get("kind") not in _KINDS:
                raise ConfigError(f"protocol {name!r}: algorithm {algo} needs kind: one of "
                                  f"{', '.join(_KINDS)}.")
            self.algorithms[algo] = entry

    # ------------------------------------------------------------------ queries
    def category(self, name: str) -> CategoryBudget:
        if name not in self.categories:
            raise ConfigError(f"protocol {self.name!r} has no settings for task category "
                              f"{name!r}; add it under categories:.")
        return self.categories[name]

    def applies(self, category: str, algo: str) -> bool:
        """False where the protocol drops ``algo`` from ``category`` (Table 1 prints none)."""
        return algo not in self.category(category).skip

    def algo_entry(self, algo: str) -> dict[str, Any]:
        if algo not in self.algorithms:
            raise ConfigError(f"protocol {self.name!r} has no entry for algorithm {algo!r}; "
                              f"it covers {', '.join(self.algorithms)}.")
        return self.algorithms[algo]

    def budget(self, category: str, algo: str, *, iterations: int | None = None,
               batch_size: int | None = None) -> tuple[int, int]:
        """(iterations, env steps per iteration) of ``algo`` on a task of ``category``."""
        cat = self.category(category)
        entry = self.algo_entry(algo)
        it, bs = cat.iterations, cat.batch_size
        if "iterations" in entry:  # DDPG's own budget: epochs x epoch length
            it = int(_value(entry["iterations"], f"algorithms.{algo}.iterations"))
        if "batch_size" in entry:
            bs = int(_value(entry["batch_size"], f"algorithms.{algo}.batch_size"))
        return int(iterations or it), int(batch_size or bs)

    def run_config(self, task_id: str, category: str, algo: str, *,
                   iterations: int | None = None, batch_size: int | None = None,
                   options: dict[str, Any] | None = None) -> dict[str, Any]:
        """The full configuration of one run (JSON types), its algorithm Config validated."""
        from policylab import presets, registry
        from policylab.config import build_config, to_jsonable

        spec = registry.get(algo)
        cat = self.category(category)
        entry = self.algo_entry(spec.name)
        kind = entry["kind"]
        its, bs = self.budget(category, spec.name, iterations=iterations, batch_size=batch_size)
        base, given = split_options(task_id)
        env_id = with_options(base, {**self.tasks.get(base, {}), **given})  # given ones win
        limit = _env_limit(base)
        horizon = cat.horizon if cat.horizon is not None else limit
        preset = (entry.get("presets") or {}).get(category, entry.get("preset",
                                                                     cat.presets.get(kind)))
        preset = None if preset is False else preset
        fields = {f for f in spec.config_cls.__dataclass_fields__}
        opts: dict[str, Any] = {}
        if preset:
            opts.update(presets.for_algorithm(preset, spec.name, spec.config_cls))
        if "gamma" in fields:
            opts["gamma"] = cat.discount
        if kind == "batch":
            seg = horizon or 500
            num_envs = max(1, bs // seg)
            num_steps = math.ceil(bs / num_envs)
            opts.update(num_envs=num_envs, num_steps=num_steps)
            total = its * num_envs * num_steps
        elif kind == "blackbox":
            if horizon is not None and "max_episode_steps" in fields:
                opts["max_episode_steps"] = horizon
            total = its * bs
            by = "population"
            if "iteration" in entry:
                by = _value(entry["iteration"], f"algorithms.{algo}.iteration")
            if by not in ("population", "samples"):
                raise ConfigError(f"protocol entry algorithms.{algo}.iteration is {by!r}; write "
                                  "'population' (one population an iteration) or 'samples' "
                                  "(populations until batch_size steps).")
            if by == "samples":  # rllab's batch_size criterion: an iteration is bs samples
                opts["samples_per_iteration"] = bs
        else:
            opts["log_interval"] = bs
            total = its * bs
        for k, v in (entry.get("options") or {}).items():
            opts[k] = _value(v, f"algorithms.{algo}.options.{k}")
        opts.update(options or {})
        opts["total_timesteps"] = int(opts.get("total_timesteps", total))
        cfg = build_config(spec.config_cls, opts, algo=spec.name,
                           other_algos=registry.config_classes())
        return {"protocol": self.name, "env": env_id, "category": category, "algo": spec.name,
                "kind": kind, "preset": preset, "horizon": horizon,
                "env_time_limit": limit, "iterations": its, "batch_size": bs,
                "eval_episodes": self.eval_episodes, "checkpoint_every": self.checkpoint_every,
                "options": to_jsonable(cfg)}


def load_protocol(name_or_path: str) -> Protocol:
    """A shipped protocol by name (``paper``, ``quick``) or a YAML file, ``extends`` resolved."""
    name, data = _read_yaml(name_or_path)
    seen = {name}
    while data.get("extends"):
        parent_name, parent = _read_yaml(str(data["extends"]))
        if parent_name in seen:
            raise ConfigError(f"protocol {name!r} extends itself through {parent_name!r}.")
        seen.add(parent_name)
        child = {k: v for k, v in data.items() if k != "extends"}
        if "scale" in parent and "scale" in child:
            raise ConfigError(f"protocol {name!r} and its parent both scale; scale once.")
        data = _merge(parent, child)  # the parent's own `extends`, if any, is followed next
        if "tasks" in child:  # a child names its task variants whole (`tasks: {}`: none)
            data["tasks"] = child["tasks"]
    return Protocol(name, data)
