"""Ray workers for the batch methods' rollouts, and the worker pool that the population
methods' evaluations (``blackbox/ray_population.py``) share.

**Rollouts** (REINFORCE, TNPG, TRPO, RWR, PPO, A2C). With ``num_workers = k ≥ 1`` in their
config, :class:`policylab.run.Run` replaces the local vector env by a :class:`RaySampler`: ``k``
Ray actors, each holding a vector env of its share of the ``num_envs`` copies (worker ``j`` owns
copies ``lo_j … hi_j − 1``, seeded ``seed + lo_j …`` as the local env would seed them).  Each
iteration :func:`policylab.data.collect` hands the rollout to :meth:`RaySampler.collect_remote`,
which

1. sends the policy's parameters (one flat float32 array: inline with the calls up to 64 KB,
   else put into the object store once for all workers),
2. asks every worker for ``num_steps`` steps with them (the worker runs the same ``collect`` with
   its own copy of the policy: the same act and value functions, its own torch RNG),
3. joins the workers' NumPy arrays column-wise into the learner's ``RolloutBuffer`` and replays
   every step's joined ``Transition`` to the callbacks (step counts, episode statistics, an
   ``EpisodeClock``), so the algorithm cannot tell the batch from a local one.

A recurrent policy (``policy='gru'|'lstm'``) goes through
:func:`policylab.data.sequence.collect_sequences`, whose hook is
:meth:`RaySampler.collect_sequences_remote`: each worker also receives its columns of the
learner's :class:`~policylab.data.sequence.RecurrentState` (the actor's and the critic's carry
at the rollout start, the episode-start flags), runs ``collect_sequences`` on them and returns,
besides the rollout, its ``start``, ``carry`` and ``critic_carry`` columns and the state at the
rollout's end, which the learner writes back — the state stays the learner's (checkpointed).

The numbers depend on the worker count (each worker samples actions from its own RNG) but not
on timing: a fixed seed and worker count give the same run.

**Population evaluations** (CEM, CMA-ES, PGPE, natural PGPE). With ``num_workers = k`` their
loop (:func:`policylab.blackbox.population.run_search`) evaluates through a
:class:`policylab.blackbox.ray_population.RayPopulation` on this module's worker pool: the P
members are split into ``k`` contiguous shares, worker ``j``
holding the ``(hi_j − lo_j)·e`` env copies of members ``lo_j … hi_j − 1`` (``e`` episodes per
member).  Each generation the ``(P, dim)`` parameters go once into the object store; every
worker evaluates its rows with :func:`~policylab.blackbox.population.evaluate_population`,
its copies reset with the seeds the local ``P·e``-copy env would give them, and returns its
episodes' returns and lengths.  The result equals the local evaluation's number for number.

A worker whose process dies is restarted by Ray (``max_restarts``); the pool re-sends it what
it needs and repeats its share (a rollout worker's envs start fresh episodes and, for a
recurrent policy, fresh carries; a population worker replays its members' episodes with the
same seeds), so the iteration completes.  Each loss is written to the run's ``events.log``
(and warned), and the log rows count them in ``worker_restarts``.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from policylab.envs.vector import Transition
from policylab.errors import ConfigError, PolicylabError

__all__ = ["RaySampler", "require_ray"]

MAX_RESTARTS = 5
"""Restarts Ray may make of one worker before the run fails."""
INLINE_WEIGHTS_BYTES = 64 * 1024
"""Weights up to this size are sent inline with each call, larger ones through ``ray.put``."""
RESTART_TIMEOUT_S = 60.0
"""How long to wait for Ray to bring a lost worker back."""


def require_ray(num_workers: int | None = None) -> Any:
    """The ``ray`` module, started locally if no cluster is attached (one sentence if missing).

    ``num_workers`` workers need one CPU each; a cluster with fewer is refused rather than left
    waiting forever.
    """
    try:
        import ray
    except ImportError:
        raise ConfigError("num_workers needs Ray, which is not installed; install it with "
                          "`pip install policylab[ray]` or set num_workers=0.") from None
    if not ray.is_initialized():
        ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if num_workers is not None:
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if num_workers > cpus:
            raise ConfigError(f"num_workers={num_workers} Ray workers need one CPU each but the "
                              f"Ray cluster has {cpus}; lower num_workers or start Ray with more "
                              "CPUs.")
    return ray


def check_num_workers(num_workers: Any, units: int, what: str) -> int:
    """``num_workers`` as a positive int no larger than ``units`` (env copies or members), or
    one sentence saying what is wrong."""
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ConfigError(f"num_workers={num_workers!r} is invalid: it must be 0 (work in this "
                          "process) or a positive number of Ray workers, e.g. 2.")
    if num_workers > units:
        raise ConfigError(f"num_workers={num_workers} exceeds {what}={units}: each Ray worker "
                          f"needs at least one; set {what} >= {num_workers}.")
    return num_workers


def _shares(n: int, k: int) -> list[slice]:
    """``range(n)`` cut into ``k`` contiguous slices whose sizes differ by at most one."""
    bounds = np.linspace(0, n, k + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def _reborn() -> bool:
    """True inside an actor that Ray has restarted after its process died."""
    import ray

    return bool(ray.get_runtime_context().was_current_actor_reconstructed)


# ----------------------------------------------------------------------------- the pool
class _WorkerPool:
    """``k`` Ray actors of one class and the one path that recovers a lost one.

    :meth:`_gather` submits a call to every worker and collects the results; a worker that
    died during its call (or since the last one) is waited for while Ray restarts it, noted,
    and its call submitted again, so the caller gets every share.
    """

    label = "Ray worker"
    """How the notes name a worker."""
    redo = "its share was done again"
    """What the notes say happened to a lost worker's share."""

    def _start(self, actor: Any, args: list[tuple], note: Callable[[str], None] | None) -> None:
        ray = self._ray
        self._note = note or (lambda msg: warnings.warn(msg, stacklevel=2))
        self._cls = ray.remote(num_cpus=1, max_restarts=MAX_RESTARTS, max_task_retries=0)(actor)
        self.workers = [self._cls.remote(*a) for a in args]
        self.pids: list[int] = ray.get([w.pid.remote() for w in self.workers])
        self.restarts = 0
        self._worker_restarts = [0] * len(self.workers)
        self.lost_now: set[int] = set()
        """Workers lost during the last :meth:`_gather`."""

    def _gather(self, submit: Callable[[int], Any], during: str) -> list[dict[str, Any]]:
        """``submit(j)`` for every worker ``j`` (an ObjectRef of a dict with ``pid``); the
        results in worker order, each lost worker's call repeated once Ray restarted it."""
        ray = self._ray
        self.lost_now = set()
        pending = {submit(j): j for j in range(len(self.workers))}
        results: list[dict[str, Any] | None] = [None] * len(self.workers)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            j = pending.pop(ready[0])
            try:
                res = ray.get(ready[0])
            except ray.exceptions.RayActorError as e:
                self._lost(j, f"died during {during} ({type(e).__name__})")
                pending[submit(j)] = j
                continue
            if res["pid"] != self.pids[j]:  # restarted between iterations
                self._lost(j, f"was restarted as pid {res['pid']}")
            results[j] = res
        return results  # type: ignore[return-value]

    def _lost(self, j: int, how: str) -> None:
        """Record a lost worker ``j`` (Ray restarts it); wait for it and note what happened."""
        self.restarts += 1
        self._worker_restarts[j] += 1
        self.lost_now.add(j)
        old = self.pids[j]
        deadline = time.monotonic() + RESTART_TIMEOUT_S
        while True:  # calls fail while Ray is still restarting the actor
            try:
                self.pids[j] = self._ray.get(self.workers[j].pid.remote())
                break
            except self._ray.exceptions.RayActorError as e:
                if self._worker_restarts[j] > MAX_RESTARTS or time.monotonic() > deadline:
                    raise PolicylabError(
                        f"{self.label} {j} (pid {old}) was lost and could not be "
                        f"restarted ({str(e).splitlines()[0]}); check the cluster, then "
                        "resume the run from its checkpoint.") from None
                time.sleep(0.2)
        self._note(f"{self.label} {j} (pid {old}) {how}; Ray restarted it as pid "
                   f"{self.pids[j]}, {self.redo}")

    def log_metrics(self) -> dict[str, float]:
        """Columns for the run's log rows."""
        return {"worker_restarts": float(self.restarts)}

    def _kill_workers(self) -> None:
        for w in self.workers:
            self._ray.kill(w, no_restart=True)
        self.workers = []


def _policy_box(ray: Any, cache: dict[str, Any], module: torch.nn.Module, *names: Any) -> list:
    """``[ObjectRef of (module, *names)]``, put once per module and names (a list, so Ray
    passes the reference through instead of fetching it for every call)."""
    key = (id(module), *names)
    if cache.get("key") != key:
        cache["key"], cache["module"] = key, module
        cache["box"] = [ray.put((module, *names))]
    return cache["box"]


# ----------------------------------------------------------------------------- rollout workers
class RolloutWorker:
    """A Ray actor: a vector env of ``num_envs`` copies and a copy of the policy."""

    def __init__(self, env: Any, num_envs: int, seed: int, torch_seed: int) -> None:
        from policylab.envs import make_vec

        torch.set_num_threads(1)
        reborn = _reborn()
        torch.manual_seed(torch_seed if not reborn else int.from_bytes(os.urandom(4), "little"))
        self.venv = make_vec(env, num_envs, seed=seed, rescale_actions=True)
        self.obs: np.ndarray | None = None  # the sampler resets the copies before sampling
        self.fresh = reborn  # restarted: the next rollout starts new episodes (and carries)
        if reborn:  # restarted by Ray: fresh episodes rather than a replay of its first ones
            self.obs = self.venv.reset(seed=int.from_bytes(os.urandom(4), "little") % 2**31)
        self.policy: torch.nn.Module | None = None
        self.act_name, self.value_name = "", None
        self.buffer: Any = None

    def pid(self) -> int:
        return os.getpid()

    def reset(self, seed: int | None) -> np.ndarray:
        self.obs = self.venv.reset(seed=seed)
        self.fresh = False
        return self.obs

    def _load(self, theta: np.ndarray, policy_box: list) -> torch.nn.Module:
        """The policy with parameters ``theta``; ``policy_box`` holds the ObjectRef of
        ``(module, act_name, value_name)``, fetched only when this process has no policy yet
        (first call, or after a restart)."""
        import ray

        if self.policy is None:
            self.policy, self.act_name, self.value_name = ray.get(policy_box[0])
        torch.nn.utils.vector_to_parameters(torch.from_numpy(theta.copy()),
                                            self.policy.parameters())
        return self.policy

    def _recorder(self, num_steps: int) -> tuple[np.ndarray, np.ndarray, Callable]:
        ep_ret = np.full((num_steps, self.venv.num_envs), np.nan)  # (T, n)
        ep_len = np.zeros((num_steps, self.venv.num_envs), dtype=np.int64)  # (T, n)
        t = [0]

        def record(tr: Any) -> None:
            ep_ret[t[0]], ep_len[t[0]] = tr.episode_return, tr.episode_length
            t[0] += 1

        return ep_ret, ep_len, record

    def sample(self, theta: np.ndarray, policy_box: list, num_steps: int) -> dict[str, Any]:
        """``num_steps`` steps with parameters ``theta``; the rollout as NumPy arrays."""
        from policylab.data.rollout import RolloutBuffer, collect

        t0 = time.perf_counter()
        policy = self._load(theta, policy_box)
        buf = self.buffer
        if buf is None or buf.num_steps != num_steps or hasattr(buf, "carry"):
            buf = self.buffer = RolloutBuffer.for_spaces(
                num_steps, self.venv.num_envs, self.venv.single_observation_space,
                self.venv.single_action_space)
        ep_ret, ep_len, record = self._recorder(num_steps)
        value_fn = None if self.value_name is None else getattr(policy, self.value_name)
        self.obs = collect(self.venv, buf, self.obs, getattr(policy, self.act_name),
                           value_fn, on_transition=record)
        self.fresh = False
        out = {k: getattr(buf, k).numpy() for k in _FIELDS}
        out.update(episode_return=ep_ret, episode_length=ep_len, last_obs=self.obs,
                   pid=os.getpid(), sample_time=time.perf_counter() - t0)
        return out

    def sample_sequences(self, theta: np.ndarray, policy_box: list, num_steps: int,
                         carry: np.ndarray, critic: np.ndarray, start: np.ndarray,
                         value: bool) -> dict[str, Any]:
        """``num_steps`` steps of a recurrent policy from the carries ``carry (n, C)``,
        ``critic (n, C_v)`` and start flags ``start (n,)`` of this worker's columns
        (:func:`policylab.data.sequence.collect_sequences`); the rollout, its ``start``,
        ``carry`` and ``critic_carry`` columns and the state at its end as NumPy arrays."""
        from policylab.data.sequence import RecurrentState, SequenceBuffer, collect_sequences

        t0 = time.perf_counter()
        policy = self._load(theta, policy_box)
        n = self.venv.num_envs
        buf = self.buffer
        if buf is None or buf.num_steps != num_steps or not hasattr(buf, "carry"):
            buf = self.buffer = SequenceBuffer.for_policy(
                num_steps, n, self.venv.single_observation_space,
                self.venv.single_action_space, policy)
        state = RecurrentState(policy, n)
        state.load_state_dict({"carry": carry, "critic": critic,
                               "start": np.ones(n) if self.fresh else start})
        ep_ret, ep_len, record = self._recorder(num_steps)
        self.obs = collect_sequences(self.venv, buf, self.obs, policy, state, value=value,
                                     on_transition=record)
        self.fresh = False
        out = {k: getattr(buf, k).numpy() for k in _FIELDS + _SEQ_FIELDS}
        out.update(episode_return=ep_ret, episode_length=ep_len, last_obs=self.obs,
                   pid=os.getpid(), sample_time=time.perf_counter() - t0,
                   end_carry=state.carry.numpy(), end_critic=state.critic.numpy(),
                   end_start=state.start.numpy())
        return out

    def get_state(self) -> dict[str, Any] | None:
        env = self.venv.get_state()
        if env is None:
            return None
        return {"env": env, "torch_rng": torch.get_rng_state().numpy()}

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        torch.set_rng_state(torch.from_numpy(np.asarray(state["torch_rng"], dtype=np.uint8)))
        self.obs = self.venv.set_state(state["env"])
        self.fresh = False
        return self.obs


_FIELDS = ("obs", "final_obs", "act", "logp", "rew", "terminated", "truncated", "value",
           "next_value")
_SEQ_FIELDS = ("start", "carry", "critic_carry")


def _write_columns(dst: torch.Tensor, s: slice, src: np.ndarray) -> None:
    """``dst[:, s] = src`` for a worker's ``(T, n_j, ...)`` columns."""
    if dst.device.type == "cpu":
        dst.numpy()[:, s] = src  # one copy, into the buffer's own memory
    else:  # the received arrays are read-only: torch gets a writable copy
        dst[:, s] = torch.from_numpy(np.array(src)).to(dst.device)


# ----------------------------------------------------------------------------- the learner side
class RaySampler(_WorkerPool):
    """The run's env when ``num_workers ≥ 1``: Ray workers step the copies (module docstring).

    Attributes the algorithms read (spaces, ``env_id``, ``num_envs``) come from ``local``, the
    run's own vector env, which is kept only for them.
    """

    samples_remotely = True
    label = "Ray rollout worker"
    redo = "its envs start fresh episodes and its share of this iteration was sampled again"

    def __init__(self, env: Any, local: Any, num_workers: int, *, seed: int,
                 note: Callable[[str], None] | None = None, normalized: bool = False) -> None:
        n = int(local.num_envs)
        check_num_workers(num_workers, n, "num_envs")
        if normalized:
            raise ConfigError("normalize_obs / normalize_reward are not supported with Ray "
                              "rollout workers (each would keep its own statistics); drop them "
                              "or set num_workers=0.")
        self._ray = require_ray(num_workers)
        self.local, self.env_spec, self.seed = local, env, int(seed)
        self.slices = _shares(n, num_workers)
        self._start(RolloutWorker, [(env, s.stop - s.start, self.seed + s.start,
                                     self.seed + 1_000_003 * (j + 1))
                                    for j, s in enumerate(self.slices)], note)
        self._policy_cache: dict[str, Any] = {}
        self.last_timing: dict[str, float] = {}

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name in ("local",):
            raise AttributeError(name)
        return getattr(self.local, name)

    # ------------------------------------------------------------------ env interface
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every worker's copies (copy ``i`` seeded ``seed + i`` as locally)."""
        refs = [w.reset.remote(None if seed is None else seed + s.start)
                for w, s in zip(self.workers, self.slices)]
        return np.concatenate(self._ray.get(refs))

    def step(self, actions: Any) -> Any:
        raise PolicylabError("a RaySampler samples whole rollouts; call "
                             "policylab.data.collect(env, ...) instead of env.step.")

    def get_state(self) -> dict[str, Any] | None:
        states = self._ray.get([w.get_state.remote() for w in self.workers])
        if any(s is None for s in states):
            return None
        return {"workers": states}

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        states = state["workers"]
        if len(states) != len(self.workers):
            raise ConfigError(f"the checkpoint holds {len(states)} Ray workers' env states but "
                              f"this run has {len(self.workers)}; resume with the same "
                              "num_workers.")
        refs = [w.set_state.remote(s) for w, s in zip(self.workers, states)]
        return np.concatenate(self._ray.get(refs))

    def close(self) -> None:
        self._kill_workers()
        self.local.close()

    # ------------------------------------------------------------------ sampling
    def _policy(self, act_fn: Any, value_fn: Any) -> tuple[torch.nn.Module, list]:
        """The policy module of ``act_fn`` / ``value_fn`` and its box (shipped once)."""
        module = getattr(act_fn, "__self__", None)
        if not isinstance(module, torch.nn.Module):
            raise ConfigError("Ray rollout workers need the act function to be a method of the "
                              "policy module (e.g. policy.act_logp); set num_workers=0.")
        value_name = None
        if value_fn is not None:
            if getattr(value_fn, "__self__", None) is not module:
                raise ConfigError("Ray rollout workers need the value function to be a method "
                                  "of the same policy module; set num_workers=0.")
            value_name = value_fn.__name__
        return module, _policy_box(self._ray, self._policy_cache, module, act_fn.__name__,
                                   value_name)

    def _theta(self, module: torch.nn.Module) -> Any:
        """The parameters as one flat float32 array, inline or as an ObjectRef."""
        with torch.no_grad():
            theta = torch.nn.utils.parameters_to_vector(module.parameters()).cpu().numpy()
        # small weights ride inline with the two calls (measured 1.8 ms against 3.5 ms for a
        # put of a 32 KB policy); larger ones go once into the object store for all workers
        return theta if theta.nbytes <= INLINE_WEIGHTS_BYTES else self._ray.put(theta)

    def collect_remote(self, buffer: Any, act_fn: Any, value_fn: Any = None,
                       on_transition: Callable[[Any], None] | None = None,
                       on_rollout: Callable[[np.ndarray, np.ndarray, np.ndarray], None]
                       | None = None) -> np.ndarray:
        """Fill ``buffer`` (all ``num_envs`` columns) from the workers; see the module docstring.

        ``on_transition`` gets every joined step as a ``Transition``; ``on_rollout`` (the run's
        step and episode counter) gets ``(episode_return (T, N), episode_length (T, N),
        last_obs)`` once. Returns the observation to act on next ``(N, *obs_shape)``."""
        t0, c0 = time.perf_counter(), time.process_time()
        module, box = self._policy(act_fn, value_fn)
        T, theta = buffer.num_steps, self._theta(module)
        results = self._gather(lambda j: self.workers[j].sample.remote(theta, box, T),
                               "sampling")
        return self._join(buffer, results, _FIELDS, on_transition, on_rollout, t0, c0)

    def collect_sequences_remote(self, buffer: Any, policy: Any, state: Any, value: bool = True,
                                 on_transition: Callable[[Any], None] | None = None,
                                 on_rollout: Callable[[np.ndarray, np.ndarray, np.ndarray],
                                                      None] | None = None) -> np.ndarray:
        """:func:`policylab.data.sequence.collect_sequences` on the workers: fill the
        ``SequenceBuffer`` ``buffer`` and advance the ``RecurrentState`` ``state`` (carries and
        start flags of all ``N`` columns); the callbacks as in :meth:`collect_remote`."""
        t0, c0 = time.perf_counter(), time.process_time()
        if not isinstance(policy, torch.nn.Module):
            raise ConfigError("Ray rollout workers need the recurrent policy to be a torch "
                              "module; set num_workers=0.")
        box = _policy_box(self._ray, self._policy_cache, policy, "act_step", None)
        T, theta = buffer.num_steps, self._theta(policy)
        carry, critic, start = (x.cpu().numpy() for x in (state.carry, state.critic,
                                                           state.start))
        s = self.slices
        results = self._gather(
            lambda j: self.workers[j].sample_sequences.remote(
                theta, box, T, carry[s[j]], critic[s[j]], start[s[j]], bool(value)),
            "sampling")
        obs = self._join(buffer, results, _FIELDS + _SEQ_FIELDS, on_transition, on_rollout,
                         t0, c0)
        for name, key in (("carry", "end_carry"), ("critic", "end_critic"),
                          ("start", "end_start")):
            joined = np.concatenate([r[key] for r in results]).astype(np.float32)
            setattr(state, name, torch.from_numpy(joined))
        return obs

    def _join(self, buffer: Any, results: list[dict[str, Any]], fields: tuple[str, ...],
              on_transition: Callable[[Any], None] | None,
              on_rollout: Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None,
              t0: float, c0: float) -> np.ndarray:
        """Write the workers' columns into ``buffer``, report the rollout to the callbacks."""
        t1 = time.perf_counter()
        for res, s in zip(results, self.slices):
            for k in fields:
                _write_columns(getattr(buffer, k), s, res[k])
        T = buffer.num_steps
        ep_ret = np.concatenate([r["episode_return"] for r in results], axis=1)  # (T, N)
        ep_len = np.concatenate([r["episode_length"] for r in results], axis=1)  # (T, N)
        last_obs = np.concatenate([r["last_obs"] for r in results])
        if on_rollout is not None:
            on_rollout(ep_ret, ep_len, last_obs)
        if on_transition is not None:  # each joined step, as the local step loop reports it
            cpu = {k: getattr(buffer, k).cpu().numpy() for k in ("obs", "rew", "final_obs")}
            next_obs = np.concatenate([cpu["obs"][1:], last_obs[None]])  # (T, N, *obs_shape)
            term = buffer.terminated.cpu().numpy().astype(bool)  # (T, N)
            trunc = buffer.truncated.cpu().numpy().astype(bool)  # (T, N)
            for t in range(T):
                on_transition(Transition(next_obs[t], cpu["rew"][t], term[t], trunc[t],
                                         cpu["final_obs"][t], ep_ret[t], ep_len[t]))
        # seconds: the learner's wall time, its CPU time, and the slowest worker's sampling
        self.last_timing = {"total": time.perf_counter() - t0, "wait": t1 - t0,
                            "learner_cpu": time.process_time() - c0,
                            "sample_max": max(r["sample_time"] for r in results)}
        return last_obs
