"""A training run: everything an algorithm needs outside its update.

``pl.train`` builds a :class:`Run` and hands it to the algorithm's ``train(cfg, run)``. The run
owns the vector env (normalized if the config asks), the RNGs, the step counters, the CSV /
TensorBoard / progress-bar logging and the checkpoints, so an algorithm file holds only its
maths and its loop::

    policy = build_policy(cfg, run.observation_space, run.action_space)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    run.track(policy=policy, optimizer=opt)      # resuming: their saved state is loaded here
    obs = run.env.reset()
    while not run.done:
        ...collect, update...
        run.log(loss=..., entropy=...)           # one CSV row; checkpoint every k iterations
    return policy

Resuming restores modules, optimizers, counters, RNG states, normalization statistics and — where
the environment can export it — the exact simulator state, so a resumed run ends with the same
parameters as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policylab import checkpoint as ckpt
from policylab.config import BaseConfig
from policylab.envs import NormalizeVec, VecEnv, make_vec
from policylab.envs.spaces import action_kind
from policylab.errors import EnvError
from policylab.logging import RunLogger
from policylab.registry import AlgoSpec

__all__ = ["Run"]


def _split_state(obj: Any, arrays: dict[str, np.ndarray], prefix: str = "a") -> Any:
    """Replace NumPy arrays inside a nested structure by references into ``arrays``."""
    if isinstance(obj, np.ndarray):
        key = f"{prefix}{len(arrays)}"
        arrays[key] = obj
        return {"__array__": key}
    if isinstance(obj, dict):
        return {str(k): _split_state(v, arrays, prefix) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_split_state(v, arrays, prefix) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _join_state(obj: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__array__"}:
            return arrays[obj["__array__"]]
        return {k: _join_state(v, arrays) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_join_state(v, arrays) for v in obj]
    return obj


class _RecordingEnv:
    """The run's view of the vector env: counts steps, gathers episode statistics, and remembers
    the last observation so a checkpoint can resume mid-rollout-stream."""

    def __init__(self, venv: VecEnv, run: Run) -> None:
        self._venv = venv
        self._run = run
        self.last_obs: np.ndarray | None = None
        self._resume_obs: np.ndarray | None = None
        self._first_reset = True

    def __getattr__(self, name: str) -> Any:
        return getattr(self._venv, name)

    def reset(self, seed: int | None = None) -> np.ndarray:
        if self._resume_obs is not None:
            obs, self._resume_obs = self._resume_obs, None
        else:
            if seed is None and self._first_reset:
                seed = self._run.seed
            obs = self._venv.reset(seed=seed)
        self._first_reset = False
        self.last_obs = obs
        return obs

    def step(self, actions: Any) -> Any:
        tr = self._venv.step(actions)
        self.last_obs = tr.obs
        self._run._record(tr)
        return tr

    def _record_rollout(self, ep_return: np.ndarray, ep_length: np.ndarray,
                        last_obs: np.ndarray) -> None:
        """Count a remote rollout's steps and episodes at once (what ``step`` records one
        step at a time)."""
        self.last_obs = last_obs
        self._run.timesteps += ep_length.size
        ended = ep_length > 0  # (T, N), in step order as ``_record`` gathers them
        self._run._episodes_ret.extend(ep_return[ended].tolist())
        self._run._episodes_len.extend(ep_length[ended].tolist())

    def collect_remote(self, buffer: Any, act_fn: Any, value_fn: Any = None,
                       on_transition: Callable[[Any], None] | None = None) -> np.ndarray:
        """``collect`` through remote rollout workers (``RaySampler``), counted."""
        return self._venv.collect_remote(buffer, act_fn, value_fn, on_transition,
                                         on_rollout=self._record_rollout)

    def collect_sequences_remote(self, buffer: Any, policy: Any, state: Any, value: bool = True,
                                 on_transition: Callable[[Any], None] | None = None
                                 ) -> np.ndarray:
        """``collect_sequences`` (a recurrent policy) through remote rollout workers, counted."""
        return self._venv.collect_sequences_remote(buffer, policy, state, value, on_transition,
                                                   on_rollout=self._record_rollout)


class Run:
    """One training run of one algorithm on one environment (see the module docstring)."""

    def __init__(self, spec: AlgoSpec, cfg: BaseConfig, env: Any, *, seed: int,
                 run_dir: str | Path | None = None, checkpoint_every: int = 10,
                 progress: bool = False, device: str = "cpu",
                 resume: ckpt.CheckpointReader | None = None,
                 callback: Callable[[Run], bool | None] | None = None) -> None:
        self.spec, self.cfg, self.seed = spec, cfg, int(seed)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.checkpoint_every = int(checkpoint_every)
        self.device = torch.device(device)
        self.callback = callback
        self.num_envs = int(getattr(cfg, "num_envs", 1))
        self.env_spec = env

        venv = make_vec(env, num_envs=self.num_envs, seed=self.seed, rescale_actions=True)
        kind = action_kind(venv.single_action_space)
        if kind not in spec.action_spaces:
            need = " or ".join("Discrete" if k == "discrete" else "Box" for k in spec.action_spaces)
            name = venv.env_id or "this environment"
            raise EnvError(
                f"{spec.name} needs a {need} action space but {name} has "
                f"{venv.raw_action_space}; pick an algorithm that supports it "
                f"(see `policylab algorithms`) or wrap the environment."
            )
        workers = 0 if getattr(cfg, "own_workers", False) else getattr(cfg, "num_workers", 0)
        if workers != 0:  # Ray actors step the env copies (policylab.data.ray_sampler)
            from policylab.data.ray_sampler import RaySampler

            venv = RaySampler(env, venv, workers, seed=self.seed, note=self.note,
                              normalized=cfg.normalize_obs or cfg.normalize_reward)
        self.normalizer: NormalizeVec | None = None
        if cfg.normalize_obs or cfg.normalize_reward:
            venv = self.normalizer = NormalizeVec(
                venv, obs=cfg.normalize_obs, reward=cfg.normalize_reward,
                gamma=float(getattr(cfg, "gamma", 0.99)))
        self.env = _RecordingEnv(venv, self)
        self.observation_space = venv.single_observation_space
        self.action_space = venv.single_action_space

        torch.manual_seed(self.seed)
        self.np_rng = np.random.default_rng(self.seed)
        self.timesteps = 0
        self.iteration = 0
        self.extra: dict[str, Any] = {}
        """JSON-able scalars an algorithm wants checkpointed (e.g. an adaptive KL coefficient)."""
        self.iteration_stats: list[list[float]] = []
        """Per iteration ``[timesteps, Σ returns of the episodes it ended, their number, training
        seconds so far]``, exact and checkpointed (the benchmark's all-iterations metric)."""
        self.events: list[str] = []
        """Messages of :meth:`note` (lost and restarted workers), also in ``events.log``."""
        self.worker_pool: Any = None
        """The Ray workers of a loop that runs its own (a population's ``RayPopulation``)."""
        self._tracked: dict[str, Any] = {}
        self._stopped = False
        self._episodes_ret: list[float] = []
        self._episodes_len: list[int] = []
        self._resume = resume
        resume_iter = None
        if resume is not None:
            self._state = resume.json("run_state.json")
            resume_iter = int(self._state["iteration"])
        self.logger = RunLogger(self.run_dir, total_timesteps=cfg.total_timesteps,
                                progress=progress, description=f"{spec.name}",
                                resume_iteration=resume_iter)
        self._t_start = time.perf_counter()
        self._t_iter = self._t_start
        self._steps_iter = 0

    # ------------------------------------------------------------------ counters and stats
    def _record(self, tr: Any) -> None:
        self.timesteps += self.num_envs
        ended = tr.episode_length > 0
        if ended.any():
            self._episodes_ret.extend(np.asarray(tr.episode_return)[ended].tolist())
            self._episodes_len.extend(np.asarray(tr.episode_length)[ended].tolist())

    def add_timesteps(self, n: int) -> None:
        """Count env steps taken outside ``run.env`` (e.g. a population's batched rollout)."""
        self.timesteps += int(n)

    def add_episodes(self, returns: np.ndarray, lengths: np.ndarray) -> None:
        """Report episodes finished outside ``run.env``."""
        self._episodes_ret.extend(np.asarray(returns, dtype=float).tolist())
        self._episodes_len.extend(np.asarray(lengths, dtype=int).tolist())

    def take_episodes(self) -> tuple[np.ndarray, np.ndarray]:
        """The returns and lengths of the episodes ended so far this iteration, removed from its
        record: an algorithm that reports other episodes in their place (DDPG's
        ``report='evaluation'``) adds those with :meth:`add_episodes` before :meth:`log`."""
        rets = np.asarray(self._episodes_ret, dtype=float)
        lens = np.asarray(self._episodes_len, dtype=int)
        self._episodes_ret.clear()
        self._episodes_len.clear()
        return rets, lens

    def note(self, message: str) -> None:
        """Record an event (e.g. a lost worker): warned, and a line in ``run_dir/events.log``."""
        line = f"iteration {self.iteration}, timesteps {self.timesteps}: {message}"
        self.events.append(line)
        warnings.warn(line, stacklevel=2)
        if self.run_dir is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            with open(self.run_dir / "events.log", "a") as f:
                f.write(line + "\n")

    @property
    def done(self) -> bool:
        """True once ``total_timesteps`` are reached or a callback asked to stop."""
        return self._stopped or self.timesteps >= self.cfg.total_timesteps

    @property
    def progress(self) -> float:
        """Fraction of the step budget used, in [0, 1] (for schedules)."""
        return min(1.0, self.timesteps / max(1, self.cfg.total_timesteps))

    # ------------------------------------------------------------------ tracking and resume
    def track(self, **objects: Any) -> None:
        """Register modules, optimizers and stateful objects for checkpoints (``policy`` is the
        one the agent acts with); when resuming, load their saved state now."""
        self._tracked.update(objects)
        if self._resume is None:
            return
        r = self._resume
        for name, obj in objects.items():
            if isinstance(obj, torch.nn.Module):
                obj.load_state_dict(r.tensors(f"{name}.safetensors"))
            elif isinstance(obj, torch.optim.Optimizer):
                obj.load_state_dict(r.torch("optimizers.pt")[name])
            elif hasattr(obj, "load_state_dict"):
                meta = r.json(f"{name}.json")
                arrays = r.arrays(f"{name}.npz") if r.has(f"{name}.npz") else {}
                obj.load_state_dict(_join_state(meta, arrays))
        self._restore_run_state()

    def _restore_run_state(self) -> None:
        r, st = self._resume, self._state
        assert r is not None
        self.timesteps, self.iteration = int(st["timesteps"]), int(st["iteration"])
        self.extra = dict(st.get("extra", {}))
        self.iteration_stats = [list(x) for x in st.get("iteration_stats", [])]
        torch.set_rng_state(r.tensors("rng.safetensors")["torch"])
        self.np_rng.bit_generator.state = st["np_rng"]
        if self.normalizer is not None and r.has("normalizer.npz"):
            self.normalizer.load_state_dict(r.arrays("normalizer.npz"))
        arrays = r.arrays("env_state.npz") if r.has("env_state.npz") else {}
        self.env._first_reset = False
        if st.get("env_state") is not None:
            # the outermost env restores its own statistics too and returns the obs to act on
            self.env._resume_obs = self.env._venv.set_state(_join_state(st["env_state"], arrays))
        else:
            warnings.warn("the environment could not export its state, so the resumed run "
                          "starts fresh episodes; results will differ from an uninterrupted run",
                          stacklevel=3)
            self.env.reset(seed=self.seed + 1_000_003 * self.iteration)
        self._resume = None

    # ------------------------------------------------------------------ logging
    def log(self, **metrics: Any) -> None:
        """End an iteration: write its row (episode statistics added), advance the progress bar,
        checkpoint every ``checkpoint_every`` iterations, and ask the callback whether to go on.
        """
        self.iteration += 1
        now = time.perf_counter()
        steps = self.timesteps - self._steps_iter
        fps = steps / max(now - self._t_iter, 1e-9)
        rets = np.asarray(self._episodes_ret, dtype=float)
        lens = np.asarray(self._episodes_len, dtype=float)
        row: dict[str, Any] = {
            "iteration": self.iteration, "timesteps": self.timesteps,
            "time": now - self._t_start, "fps": fps, "episodes": len(rets),
            "episode_return_mean": float(rets.mean()) if len(rets) else math.nan,
            "episode_return_std": float(rets.std()) if len(rets) else math.nan,
            "episode_length_mean": float(lens.mean()) if len(lens) else math.nan,
            "episode_return_sum": float(rets.sum()),
        }
        wall = (self.iteration_stats[-1][3] if self.iteration_stats else 0.0) + (
            now - self._t_iter)
        self.iteration_stats.append([self.timesteps, float(rets.sum()), len(rets), wall])
        for k, v in metrics.items():
            row[k] = float(v.item() if isinstance(v, torch.Tensor) else v)
        if hasattr(self.env._venv, "log_metrics"):  # e.g. Ray rollout workers' restarts
            row.update(self.env._venv.log_metrics())
        self._episodes_ret.clear()
        self._episodes_len.clear()
        self.logger.write(row)
        if self.run_dir is not None and self.checkpoint_every > 0 and (
                self.iteration % self.checkpoint_every == 0):
            self.checkpoint()
        if self.callback is not None and self.callback(self) is False:
            self._stopped = True
        self._t_iter, self._steps_iter = time.perf_counter(), self.timesteps

    # ------------------------------------------------------------------ checkpoints
    def make_agent(self) -> Any:
        """The :class:`~policylab.agent.Agent` acting with the tracked ``policy``."""
        from policylab.agent import Agent

        policy = self._tracked.get("policy")
        if policy is None:
            raise RuntimeError(f"{self.spec.name}.train must call run.track(policy=...)")
        return Agent(self.spec.name, self.cfg, policy, self.observation_space,
                     self.action_space, self.env.raw_action_space, env_id=self.env.env_id,
                     env_factory=self.env_spec if callable(self.env_spec) else None,
                     normalization=self._agent_normalization(),
                     seed=self.seed)

    def _agent_normalization(self) -> dict[str, np.ndarray] | None:
        """Frozen observation statistics for :class:`Agent` (None without obs normalization)."""
        n = self.normalizer
        if n is None or not n.norm_obs:
            return None
        st = n.state_dict()
        return {"obs_mean": st["obs_mean"], "obs_var": st["obs_var"],
                "epsilon": np.array(n.epsilon), "clip": np.array(n.clip)}

    def checkpoint(self) -> Path | None:
        """Atomically write the full training state to ``run_dir/checkpoint``."""
        if self.run_dir is None:
            return None
        files = self.make_agent().files()
        optim: dict[str, Any] = {}
        for name, obj in self._tracked.items():
            if isinstance(obj, torch.nn.Module):
                files[f"{name}.safetensors"] = ckpt.encode_tensors(obj.state_dict())
            elif isinstance(obj, torch.optim.Optimizer):
                optim[name] = obj.state_dict()
            elif hasattr(obj, "state_dict"):
                arrays: dict[str, np.ndarray] = {}
                meta = _split_state(obj.state_dict(), arrays)
                files[f"{name}.json"] = ckpt.encode_json(meta)
                if arrays:
                    files[f"{name}.npz"] = ckpt.encode_arrays(arrays)
        if optim:
            files["optimizers.pt"] = ckpt.encode_torch(optim)
        if self.normalizer is not None:
            files["normalizer.npz"] = ckpt.encode_arrays(self.normalizer.state_dict())
        files["rng.safetensors"] = ckpt.encode_tensors({"torch": torch.get_rng_state()})
        env_state = self.env._venv.get_state() if self.env.last_obs is not None else None
        arrays: dict[str, np.ndarray] = {}
        env_meta = None if env_state is None else _split_state(env_state, arrays, prefix="e")
        if arrays:
            files["env_state.npz"] = ckpt.encode_arrays(arrays)
        state = {"timesteps": self.timesteps, "iteration": self.iteration, "extra": self.extra,
                 "np_rng": self.np_rng.bit_generator.state, "env_state": env_meta,
                 "seed": self.seed, "iteration_stats": self.iteration_stats}
        files["run_state.json"] = ckpt.encode_json(json.loads(json.dumps(state, default=int)))
        return ckpt.write_dir(self.run_dir / "checkpoint", files)

    def close(self) -> None:
        self.logger.close()
        self.env.close()
