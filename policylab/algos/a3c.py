"""A3C — asynchronous advantage actor-critic (Mnih et al. 2016, arXiv:1602.01783, Algorithm S3).

``num_workers`` actor-learners run at the same time (seed 001, slide 28: "prepare several
actor-critic pairs; each interacts with its environment independently and computes gradients").
Each worker i repeats, without waiting for the others:

    θ'_i ← θ                                        (sync the local copy)
    run π_θ'_i for up to t_max = num_steps steps in its own env copies
    R_t = Σ_{k=t}^{T−1} γ^{k−t} r_k + γ^{T−t} V(s_T)  (0 after a true termination; V of the real
                                                       final observation after a truncation)
    dθ = ∇_θ'_i [ −log π(a_t|s_t) (R_t − V(s_t)) + c_v (R_t − V(s_t))² − c_ent H[π(·|s_t)] ]
    θ ← θ − η · optimizer(clip(dθ))                 (applied to the shared θ as it is now)

The loss is A2C's (``policylab.algos.a2c.a2c_loss``, means over the worker's T × N batch), the
returns its GAE with λ = 1, which is exactly the n-step return above.  Two backends:

- ``processes``: torch.multiprocessing workers on one machine; θ and the optimizer's statistics
  live in shared memory (``SharedRMSprop`` as in the paper, or ``SharedAdam``) and every worker
  steps them without a lock (Hogwild).
- ``ray``: Ray actors sample and return gradients; the learner applies each as it arrives
  (``ray.wait``) with one central optimizer and sends the new weights, through the object store,
  only to the worker that reported (RLlib's parameter-server A3C).

With several workers the interleaving of updates depends on the OS scheduler, so runs are not
repeatable; with ``num_workers=1`` the same seed gives the same numbers.
"""

from __future__ import annotations

import math
import traceback
from dataclasses import dataclass
from multiprocessing import connection as mp_connection
from typing import Any, ClassVar

import numpy as np
import torch

from policylab import errors
from policylab.algos.a2c import a2c_loss
from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, collect, normalize
from policylab.envs import NormalizeVec, make_vec
from policylab.errors import ConfigError, PolicylabError
from policylab.nn import ActorCritic
from policylab.nn.mlp import ACTIVATIONS
from policylab.optim.shared import SharedAdam, SharedRMSprop
from policylab.registry import register
from policylab.run import Run

MAX_RESTARTS = 3
"""Restarts allowed per worker (a killed process or a lost Ray actor) before the run fails."""


@dataclass
class Config(BaseConfig):
    own_workers: ClassVar[bool] = True  # Run builds no Ray rollout workers: A3C has its own

    total_timesteps: int = 300_000
    """Environment steps to train for, summed over all workers and their env copies."""
    num_workers: int = 2
    """Asynchronous actor-learners (processes or Ray actors)."""
    backend: str = "processes"
    """'processes' (shared memory, Hogwild, one machine) or 'ray' (actors, central learner)."""
    start_method: str = "fork"
    """torch.multiprocessing start method of the 'processes' backend ('spawn' needs a
    picklable env: an id, or a factory defined at module level)."""
    num_envs: int = 4
    """Environment copies per worker, stepped together (1 is the paper's form)."""
    num_steps: int = 5
    """t_max: steps per copy between a worker's updates (the n of the n-step return)."""
    learning_rate: float = 7e-4
    """Step size η (annealed linearly to 0 when anneal_lr)."""
    vf_learning_rate: float | None = None
    """Step size of the critic's own parameters (two networks, shared=False; None: learning_rate).
    Under RMSProp / Adam, vf_coef hardly changes the critic's step (the optimizer rescales each
    parameter's gradient), so this is how to let the critic learn faster than the actor."""
    anneal_lr: bool = False
    """Decay the learning rates linearly to 0 over training (the paper does)."""
    optimizer: str = "rmsprop"
    """'rmsprop' (shared statistics, the paper's) or 'adam'."""
    rms_alpha: float = 0.99
    """RMSProp smoothing constant α."""
    eps: float = 1e-5
    """Denominator ε of RMSProp / Adam."""
    gamma: float = 0.98
    """Discount factor γ."""
    gae_lambda: float = 1.0
    """GAE λ; 1 gives the paper's n-step return."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before the returns (a fixed scale, the same in every
    worker; the logged episode returns stay unscaled)."""
    norm_adv: bool = False
    """Standardize each worker batch's advantages."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient c_ent (β in the paper, 0.01 on Atari)."""
    vf_coef: float = 0.5
    """Value-loss coefficient c_v."""
    max_grad_norm: float = 0.5
    """Global norm to which each worker's gradient is clipped."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor and critic MLPs."""
    activation: str = "tanh"
    """Hidden activation."""
    shared: bool = False
    """One torso for actor and critic (the paper's network) instead of two MLPs."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    log_interval: int = 2_000
    """A worker reports (one log row) after at least this many of its own env steps."""

    def validate(self) -> None:
        super().validate()
        if isinstance(self.num_workers, int) and self.num_workers < 1:
            raise ConfigError(f"a3c option num_workers={self.num_workers} is invalid: A3C needs at "
                              "least one worker, e.g. num_workers=2.")
        positive(self, "num_workers", "num_envs", "num_steps", "learning_rate", "eps",
                 "max_grad_norm", "log_interval", "reward_scale")
        if self.vf_learning_rate is not None:
            positive(self, "vf_learning_rate")
            if self.shared:
                raise ConfigError("a3c option vf_learning_rate needs separate actor and critic "
                                  "networks; drop it or set shared=False.")
        non_negative(self, "ent_coef", "vf_coef")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "gae_lambda", 0.0, 1.0)
        in_range(self, "rms_alpha", 0.0, 1.0, hi_open=True)
        one_of(self, "optimizer", ("rmsprop", "adam"))
        one_of(self, "backend", ("processes", "ray"))
        one_of(self, "start_method", ("fork", "spawn", "forkserver"))
        one_of(self, "activation", ACTIVATIONS)


# ----------------------------------------------------------------------------- worker gradient
def worker_gradients(cfg: Config, policy: ActorCritic, buf: RolloutBuffer) -> dict[str, float]:
    """dθ of one worker: fill ``policy``'s ``.grad`` with ∇ of A2C's loss on ``buf`` (whose
    ``adv`` and ``v_target`` are filled), clipped to ``max_grad_norm``; returns the metrics."""
    b = buf.flat()
    adv = normalize(b.adv) if cfg.norm_adv else b.adv
    dist = policy.dist(b.obs)
    entropy = dist.entropy()
    loss, pg_loss, v_loss = a2c_loss(dist.log_prob(b.act), adv, policy.value(b.obs), b.v_target,
                                     entropy, cfg.vf_coef, cfg.ent_coef)
    policy.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
    return {"pg_loss": pg_loss.item(), "v_loss": v_loss.item(),
            "entropy": entropy.mean().item(), "grad_norm": float(grad_norm)}


class ActorLearner:
    """What one worker holds: its env copies, its parameters θ' and its rollout storage.

    Both backends run this; ``step()`` is one rollout of ``num_steps`` steps and the gradient
    of A2C's loss on it, left in ``policy``'s ``.grad``.
    """

    def __init__(self, cfg: Config, env: Any, seed: int, observation_space: Any,
                 action_space: Any, norm_state: dict[str, np.ndarray] | None = None) -> None:
        torch.set_num_threads(1)  # a worker per core; more threads only serialise them
        torch.manual_seed(seed)
        self.cfg = cfg
        self.venv = make_vec(env, cfg.num_envs, seed=seed, rescale_actions=True)
        if cfg.normalize_obs or cfg.normalize_reward:
            # this worker's own running statistics, started from the learner's copy
            self.venv = NormalizeVec(self.venv, obs=cfg.normalize_obs,
                                     reward=cfg.normalize_reward, gamma=cfg.gamma)
            if norm_state is not None:
                self.venv.load_state_dict({**norm_state, "ret": np.zeros(cfg.num_envs)})
        self.policy = build_policy(cfg, observation_space, action_space)
        self.buf = RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, observation_space,
                                            action_space)
        self.obs = self.venv.reset()
        self.returns: list[float] = []
        self.lengths: list[int] = []
        self.steps_per_update = cfg.num_steps * cfg.num_envs

    def _record(self, tr: Any) -> None:
        ended = tr.episode_length > 0
        if ended.any():
            self.returns.extend(tr.episode_return[ended].tolist())
            self.lengths.extend(tr.episode_length[ended].tolist())

    def step(self) -> dict[str, float]:
        """One rollout with θ', then dθ (see :func:`worker_gradients`)."""
        self.obs = collect(self.venv, self.buf, self.obs, self.policy.act_logp, self.policy.value,
                           on_transition=self._record)
        if self.cfg.reward_scale != 1.0:
            self.buf.rew.mul_(self.cfg.reward_scale)
        self.buf.compute_gae(self.cfg.gamma, self.cfg.gae_lambda)  # R_t − V(s_t), R_t
        return worker_gradients(self.cfg, self.policy, self.buf)

    def pop_episodes(self) -> tuple[list[float], list[int]]:
        out = (self.returns, self.lengths)
        self.returns, self.lengths = [], []
        return out

    def norm_stats(self) -> dict[str, np.ndarray] | None:
        """This worker's normalization statistics (None without normalize_obs/_reward)."""
        if not isinstance(self.venv, NormalizeVec):
            return None
        st = self.venv.state_dict()
        st.pop("ret")
        return st


def merge_norm_stats(states: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The count-weighted combination of several workers' running statistics (Chan et al.'s
    parallel mean and variance), for the learner's copy: what the Agent normalizes with and
    what checkpoints hold."""
    out: dict[str, np.ndarray] = {}
    for key in ("obs", "ret"):
        counts = np.array([float(st[f"{key}_count"]) for st in states])
        means = np.stack([np.asarray(st[f"{key}_mean"], dtype=np.float64) for st in states])
        var = np.stack([np.asarray(st[f"{key}_var"], dtype=np.float64) for st in states])
        if counts.sum() == 0:  # nothing seen (e.g. reward statistics when only obs normalize)
            out.update({f"{key}_mean": means[0], f"{key}_var": var[0],
                        f"{key}_count": np.array(0.0)})
            continue
        w = (counts / counts.sum()).reshape(-1, *([1] * (means.ndim - 1)))
        mean = (w * means).sum(0)
        out[f"{key}_mean"] = mean
        out[f"{key}_var"] = (w * (var + (means - mean) ** 2)).sum(0)
        out[f"{key}_count"] = np.array(counts.sum())
    return out


def worker_seed(seed: int, rank: int, restarts: int = 0, timesteps: int = 0) -> int:
    """Each worker's own seed (envs and sampling); a restarted or resumed worker gets a new one."""
    return int(seed + 10_007 * (rank + 1) + 7_919 * restarts + timesteps) % (2**31)


class _Report:
    """Metrics summed over a worker's updates until it reports."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.updates = 0
        self.steps = 0

    def add(self, stats: dict[str, float], steps: int) -> None:
        for k, v in stats.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.updates += 1
        self.steps += steps

    def means(self) -> dict[str, float]:
        out = {k: v / max(self.updates, 1) for k, v in self.sums.items()}
        out["updates"] = float(self.updates)
        return out


# ----------------------------------------------------------------------------- processes backend
def _process_worker(rank: int, seed: int, cfg: Config, env: Any, spaces: tuple[Any, Any],
                    shared: ActorCritic, opt: torch.optim.Optimizer, counts: Any, stop: Any,
                    reports: Any, norm_state: dict[str, np.ndarray] | None = None,
                    start_steps: int = 0) -> None:
    """One Hogwild actor-learner: sync θ' ← θ, rollout, dθ, step the shared optimizer.

    ``counts[rank]`` is this worker's env steps (only it writes that slot: a worker killed
    mid-update holds no lock the others wait on); ``reports`` its own pipe to the learner."""
    try:
        actor = ActorLearner(cfg, env, seed, *spaces, norm_state)
        local = list(actor.policy.parameters())
        params = list(shared.parameters())
        rep = _Report()
        while _steps(start_steps, counts) < cfg.total_timesteps and not stop.is_set():
            with torch.no_grad():
                for q, p in zip(local, params):
                    q.copy_(p)  # θ' ← θ
            stats = actor.step()
            if cfg.anneal_lr:
                frac = max(0.0, 1.0 - _steps(start_steps, counts) / cfg.total_timesteps)
                for g in opt.param_groups:
                    g["lr"] = g.get("base_lr", cfg.learning_rate) * frac
            for p, q in zip(params, local):
                p.grad = q.grad  # this process's dθ; .grad is never shared between processes
            opt.step()  # Hogwild: no lock around the parameter update
            counts[rank] += actor.steps_per_update
            rep.add(stats, actor.steps_per_update)
            if rep.steps >= cfg.log_interval:
                reports.send(("report", rank, rep.steps, *actor.pop_episodes(), rep.means(),
                              actor.norm_stats()))
                rep = _Report()
        if rep.updates:
            reports.send(("report", rank, rep.steps, *actor.pop_episodes(), rep.means(),
                          actor.norm_stats()))
        reports.send(("done", rank))
    except BaseException as e:  # sent to the learner, which raises it there
        kind = type(e).__name__ if isinstance(e, PolicylabError) else ""
        reports.send(("error", rank, kind, str(e) if kind else traceback.format_exc()))


def _raise_worker_error(rank: int, kind: str, text: str) -> None:
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, PolicylabError):
        raise cls(text)
    raise RuntimeError(f"A3C worker {rank} failed:\n{text}")


def param_groups(cfg: Config, policy: ActorCritic) -> list[dict[str, Any]]:
    """The optimizer's parameter groups: everything at ``learning_rate``, or the actor (torso
    and head) at ``learning_rate`` and the critic's own network at ``vf_learning_rate``; each
    group keeps its ``base_lr`` for annealing."""
    if cfg.vf_learning_rate is None:
        return [{"params": list(policy.parameters()), "lr": cfg.learning_rate,
                 "base_lr": cfg.learning_rate}]
    return [{"params": policy.actor_parameters(), "lr": cfg.learning_rate,
             "base_lr": cfg.learning_rate},
            {"params": policy.critic_parameters(), "lr": cfg.vf_learning_rate,
             "base_lr": cfg.vf_learning_rate}]


def make_shared_optimizer(cfg: Config, params: Any, lock: Any = None) -> torch.optim.Optimizer:
    """The paper's shared RMSProp (α, ε) or a shared Adam (ε); ``params`` may be groups."""
    if cfg.optimizer == "adam":
        return SharedAdam(params, lr=cfg.learning_rate, eps=cfg.eps, lock=lock)
    return SharedRMSprop(params, lr=cfg.learning_rate, alpha=cfg.rms_alpha, eps=cfg.eps,
                         lock=lock)


def _log_report(run: Run, msg: tuple, norms: dict[int, Any] | None = None) -> None:
    """One worker's report: its steps and episodes counted, one log row; with normalization
    its latest statistics replace its entry in ``norms`` and the run's normalizer is set to
    their combination (the Agent's and the checkpoint's copy)."""
    _, rank, steps, rets, lens, stats, norm = msg
    if norm is not None and norms is not None and run.normalizer is not None:
        norms[rank] = norm
        run.normalizer.load_state_dict({**merge_norm_stats(list(norms.values())),
                                        "ret": run.normalizer.state_dict()["ret"]})
    run.add_timesteps(steps)
    run.add_episodes(np.asarray(rets, dtype=float), np.asarray(lens, dtype=int))
    run.log(worker=rank, **stats)


def _steps(start_steps: int, counts: Any) -> int:
    """Env steps of the run: those before the workers started and each worker's own count."""
    return start_steps + sum(counts)


def _drain(conn: Any) -> list[tuple]:
    """What a worker's pipe still holds (a dead worker's last reports), then closed."""
    out = []
    try:
        while conn.poll():
            out.append(conn.recv())
    except (EOFError, OSError):
        pass
    conn.close()
    return out


def _train_processes(cfg: Config, run: Run, policy: ActorCritic) -> None:
    ctx = torch.multiprocessing.get_context(cfg.start_method)
    policy.share_memory()
    opt = make_shared_optimizer(cfg, param_groups(cfg, policy), ctx.Lock())
    run.track(policy=policy, optimizer=opt)  # resuming: loaded into the shared tensors
    opt.share_memory()
    # one step count and one report pipe per worker, no lock shared between workers: a worker
    # SIGKILLed while holding one (a queue's write lock, a counter's) would stall the others
    counts = ctx.Array("q", cfg.num_workers, lock=False)
    stop = ctx.Event()
    pipes: dict[int, Any] = {}  # rank → the learner's end of that worker's pipe
    spaces = (run.observation_space, run.action_space)
    restarts = [0] * cfg.num_workers
    start_steps = run.timesteps
    norms: dict[int, Any] = {}

    def start(rank: int) -> Any:
        seed = worker_seed(run.seed, rank, restarts[rank], start_steps)
        recv, send = ctx.Pipe(duplex=False)
        p = ctx.Process(target=_process_worker, daemon=True, name=f"a3c-worker-{rank}",
                        args=(rank, seed, cfg, run.env_spec, spaces, policy, opt, counts,
                              stop, send, _norm_state(run), start_steps))
        p.start()
        send.close()  # the worker's copy is the only writer: its death reads as EOF here
        pipes[rank] = recv
        return p

    def counter() -> int:
        return _steps(start_steps, counts)

    def handle(msg: tuple) -> None:
        if msg[0] == "report":
            _log_report(run, msg, norms)
            if run.done:
                stop.set()
        elif msg[0] == "done":
            finished.add(msg[1])
        else:
            _raise_worker_error(*msg[1:])

    def messages(timeout: float) -> list[tuple]:
        out = []
        for conn in mp_connection.wait(list(pipes.values()), timeout=timeout):
            try:
                out.append(conn.recv())
            except (EOFError, OSError):  # that worker is gone; the liveness check restarts it
                pipes.pop(next(r for r, c in pipes.items() if c is conn)).close()
        return out

    procs = [start(rank) for rank in range(cfg.num_workers)]
    finished: set[int] = set()
    try:
        while len(finished) < len(procs):
            for msg in messages(0.5):
                handle(msg)
            for rank, p in enumerate(procs):  # a worker that died: start a new one
                if rank in finished or p.is_alive():
                    continue
                if rank in pipes:  # what it sent just before it ended, then the pipe closed
                    for msg in _drain(pipes.pop(rank)):
                        handle(msg)
                if rank in finished:
                    continue
                if counter() >= cfg.total_timesteps or stop.is_set():
                    finished.add(rank)
                elif restarts[rank] >= MAX_RESTARTS:
                    raise PolicylabError(
                        f"A3C worker {rank} died {restarts[rank] + 1} times (last exit code "
                        f"{p.exitcode}); check the machine's memory and the env, then "
                        "resume the run from its checkpoint.")
                else:
                    restarts[rank] += 1
                    procs[rank] = start(rank)
                    run.note(f"A3C worker {rank} (pid {p.pid}) died with exit code "
                             f"{p.exitcode}; restarted it as pid {procs[rank].pid} from the "
                             "shared parameters")
        while pipes:  # reports a worker sent just before the last liveness check
            msgs = messages(0.1)
            if not msgs:
                break
            for msg in msgs:
                if msg[0] == "report":
                    _log_report(run, msg, norms)
        if counter() > run.timesteps:  # steps of a lost worker that it never reported
            run.add_timesteps(counter() - run.timesteps)
    finally:
        stop.set()
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)
        for conn in pipes.values():
            conn.close()


# ----------------------------------------------------------------------------- Ray backend
class RayWorker(ActorLearner):
    """A Ray actor: receives θ, returns dθ as a flat NumPy array with its metrics."""

    def gradients(self, theta: np.ndarray) -> dict[str, Any]:
        torch.nn.utils.vector_to_parameters(torch.from_numpy(theta.copy()),
                                            self.policy.parameters())
        stats = self.step()
        grad = torch.nn.utils.parameters_to_vector(
            [p.grad if p.grad is not None else torch.zeros_like(p)
             for p in self.policy.parameters()])
        rets, lens = self.pop_episodes()
        return {"grad": grad.numpy(), "stats": stats, "steps": self.steps_per_update,
                "returns": rets, "lengths": lens, "norm": self.norm_stats()}


def _train_ray(cfg: Config, run: Run, policy: ActorCritic) -> None:
    from policylab.algos.a2c import make_optimizer
    from policylab.data.ray_sampler import require_ray

    ray = require_ray(cfg.num_workers)
    # one central optimizer (parameter server)
    opt = make_optimizer(cfg, param_groups(cfg, policy))  # type: ignore[arg-type]
    run.track(policy=policy, optimizer=opt)
    remote_cls = ray.remote(num_cpus=1, max_restarts=MAX_RESTARTS)(RayWorker)
    spaces = (run.observation_space, run.action_space)
    params = list(policy.parameters())

    def make(rank: int, restarts: int = 0) -> Any:
        seed = worker_seed(run.seed, rank, restarts, run.timesteps)
        return remote_cls.remote(cfg, run.env_spec, seed, *spaces, _norm_state(run))

    def theta_ref() -> Any:
        return ray.put(torch.nn.utils.parameters_to_vector(params).detach().numpy())

    workers = [make(rank) for rank in range(cfg.num_workers)]
    restarts = [0] * cfg.num_workers
    ref = theta_ref()
    pending = {w.gradients.remote(ref): rank for rank, w in enumerate(workers)}
    reps = [_Report() for _ in workers]
    norms: dict[int, Any] = {}
    latest: list[Any] = [None] * len(workers)
    episodes: list[list] = [[[], []] for _ in workers]
    try:
        while not run.done:
            (ready,), _ = ray.wait(list(pending), num_returns=1)
            rank = pending.pop(ready)
            try:
                out = ray.get(ready)
            except ray.exceptions.RayActorError:
                if restarts[rank] >= MAX_RESTARTS:
                    raise PolicylabError(
                        f"A3C Ray worker {rank} was lost {restarts[rank] + 1} times; check the "
                        "cluster, then resume the run from its checkpoint.") from None
                restarts[rank] += 1
                ray.kill(workers[rank], no_restart=True)
                workers[rank] = make(rank, restarts[rank])
                run.note(f"A3C Ray worker {rank} was lost; started a new one from the "
                         "learner's parameters")
                pending[workers[rank].gradients.remote(theta_ref())] = rank
                continue
            if cfg.anneal_lr:
                for g in opt.param_groups:
                    g["lr"] = g.get("base_lr", cfg.learning_rate) * (1.0 - run.progress)
            grads = torch.from_numpy(np.array(out["grad"]))  # a writable copy of the store's
            offset = 0
            for p in params:
                n = p.numel()
                p.grad = grads[offset:offset + n].view_as(p).clone()
                offset += n
            opt.step()
            # the new θ goes, through the object store, only to the worker that reported
            pending[workers[rank].gradients.remote(theta_ref())] = rank
            reps[rank].add(out["stats"], out["steps"])
            episodes[rank][0] += out["returns"]
            episodes[rank][1] += out["lengths"]
            latest[rank] = out["norm"]
            if reps[rank].steps >= cfg.log_interval:
                rep, reps[rank] = reps[rank], _Report()
                (rets, lens), episodes[rank] = episodes[rank], [[], []]
                _log_report(run, ("report", rank, rep.steps, rets, lens, rep.means(),
                                  latest[rank]), norms)
    finally:
        for w in workers:
            ray.kill(w, no_restart=True)


# ----------------------------------------------------------------------------- train
def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, shared=cfg.shared,
                       log_std_init=cfg.log_std_init)


def _norm_state(run: Run) -> dict[str, np.ndarray] | None:
    """The learner's normalization statistics, which a (re)started worker begins from."""
    if run.normalizer is None:
        return None
    st = run.normalizer.state_dict()
    st.pop("ret")
    return st


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    if cfg.backend == "ray":
        _train_ray(cfg, run, policy)
    else:
        _train_processes(cfg, run, policy)
    theta = torch.nn.utils.parameters_to_vector(policy.parameters()).detach()
    if not math.isfinite(float(theta.sum())):
        raise PolicylabError("A3C's parameters became NaN or infinite; lower learning_rate or "
                             "max_grad_norm.")
    return policy


register("a3c", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Mnih et al. 2016",
         summary="asynchronous actor-learners (Hogwild processes or Ray actors), n-step returns")
