"""Whole populations in one batched rollout.

A black-box method proposes P parameter vectors θ_1 … θ_P and needs each one's return. Rather
than P sequential rollouts, one vector env of ``P·k`` copies runs them all at once: copy
``i`` acts with member ``m = i // k`` (its ``k = episodes_per_member`` copies are contiguous), and
each step makes **one** batched forward for every copy. For an MLP the weights of every layer are
stacked into ``(P, in, out)`` and applied as one batched matrix product (NumPy's ``matmul`` for
ReLU / tanh networks, else ``torch.baddbmm``):

    h_ℓ+1[m] = act( h_ℓ[m] @ W_ℓ[m]ᵀ + b_ℓ[m] )         h_ℓ: (P, k, width_ℓ)

(any other module goes through ``torch.func.vmap`` over ``functional_call``). Each copy plays one
episode; a copy whose episode ended is masked out and no longer counted, and the loop stops once
every copy has finished. Once at most half of the members still play, the rest are dropped from
the weight stacks and, where the env can split (``VecEnv.subset``), from the env too, so late
steps cost what the few long episodes need. The step count returned is the number of real
episode steps, Σ episode lengths — what the run reports.

:class:`DeterministicPolicy` is the policy these methods search over: an MLP whose output is the
action (Box: clamped to [−1, 1], the vector env rescales) or action logits (Discrete: argmax).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from policylab.blackbox.params import ParamView
from policylab.envs import VecEnv, make_vec
from policylab.errors import EnvError
from policylab.nn import fastmlp
from policylab.nn.mlp import mlp

if TYPE_CHECKING:
    from policylab.run import Run

__all__ = [
    "DeterministicPolicy",
    "check_no_normalization",
    "PopulationPolicy",
    "PopulationResult",
    "evaluate_members",
    "evaluate_population",
    "fitness_stats",
    "make_population_env",
    "take_members",
    "run_search",
    "stacked_mlp",
]


def stacked_mlp(layers: Sequence[Any], h: Tensor) -> Tensor:
    """An MLP forward for P members at once: ``layers`` holds ``(Wt (P, in, out), b (P, 1, out))``
    pairs for the linear layers and shared elementwise modules for the activations.

    Shapes: h ``(P, k, in)`` → ``(P, k, out)``.
    """
    for layer in layers:
        if isinstance(layer, tuple):
            Wt, b = layer
            h = torch.baddbmm(b, h, Wt)  # h[m] @ W[m]ᵀ + b[m] for every member m
        else:
            h = layer(h)
    return h


class DeterministicPolicy(nn.Module):
    """a = f_θ(s): an MLP from observations to actions (Box) or action logits (Discrete).

    Args:
        obs_space: a Box observation space (flattened to ``obs_dim`` inputs).
        action_space: ``Discrete(n)`` (n logits, action = argmax + start) or a 1-D ``Box`` in
            the policy's [−1, 1] view (outputs clamped to [−1, 1]).
        hidden: hidden widths; ``()`` is a linear policy.
        activation: hidden activation (a name from :data:`policylab.nn.mlp.ACTIVATIONS`).
        out_gain: orthogonal-init gain of the output layer (hidden layers use √2).

    Shapes: obs ``(B, *obs_shape)`` float32 → actions ``(B,)`` long or ``(B, act_dim)`` float32.
    """

    def __init__(self, obs_space: gym.Space, action_space: gym.Space,
                 hidden: Sequence[int] = (), activation: str = "tanh",
                 out_gain: float = 1.0) -> None:
        super().__init__()
        if not isinstance(obs_space, gym.spaces.Box):
            raise EnvError(f"unsupported observation space {obs_space}; the black-box policy "
                           "needs a Box observation space, so flatten it first.")
        self.obs_shape = tuple(int(s) for s in obs_space.shape)
        self.obs_dim = int(np.prod(self.obs_shape))
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        if self.discrete:
            out_dim = int(action_space.n)
            self.action_start = int(action_space.start)
        elif isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1:
            out_dim = int(action_space.shape[0])
            self.action_start = 0
        else:
            raise EnvError(f"unsupported action space {action_space}; the black-box policy "
                           "supports Discrete and 1-D Box actions.")
        self.out_dim = out_dim
        self.net = mlp(self.obs_dim, tuple(int(h) for h in hidden), out_dim, activation,
                       out_gain=out_gain)

    def numpy_layers(self) -> list[tuple[np.ndarray, np.ndarray, int]] | None:
        """This member's ``(Wt (1, in, out), b (1, 1, out), code)`` float32 copies for
        :func:`policylab.nn.fastmlp.numpy_layers_forward` (None for other activations)."""
        views = fastmlp._numpy_layers(self.net)
        if views is None:
            return None
        return [(np.ascontiguousarray(w_t)[None], b.reshape(1, 1, -1), code)
                for w_t, b, code in views]

    def output_to_action(self, out: Tensor) -> Tensor:
        """Network output ``(*, out_dim)`` → actions: argmax (Discrete) or clamp to [−1, 1]."""
        if self.discrete:
            return out.argmax(-1) + self.action_start
        return out.clamp(-1.0, 1.0)

    def output_to_action_numpy(self, out: np.ndarray) -> np.ndarray:
        """:meth:`output_to_action` for NumPy outputs."""
        if self.discrete:
            return out.argmax(-1) + self.action_start
        return np.clip(out, -1.0, 1.0)

    def act(self, obs: Tensor, deterministic: bool = True) -> Tensor:
        """Actions for obs ``(B, *obs_shape)``; the policy is deterministic either way."""
        # the population's kernel with one member: bit-identical to a member of a population
        # (a plain matmul may round differently, which chaotic tasks amplify)
        layers = self.numpy_layers() if obs.device.type == "cpu" else None
        if layers is not None:
            x = obs.detach().reshape(1, obs.shape[0], self.obs_dim).numpy().astype(
                np.float32, copy=False)
            out = fastmlp.numpy_layers_forward(layers, x)[0]
            return torch.from_numpy(self.output_to_action_numpy(out))
        with torch.no_grad():
            tl = [(l.weight.T.contiguous().unsqueeze(0), l.bias.view(1, 1, -1))
                  if isinstance(l, nn.Linear) else l for l in self.net]
            h = stacked_mlp(tl, obs.reshape(1, obs.shape[0], self.obs_dim))
            return self.output_to_action(h[0])

    def forward(self, obs: Tensor) -> Tensor:
        return self.act(obs, True)


class PopulationPolicy:
    """P members of one architecture with stacked parameters: one batched forward for all.

    ``act(obs)`` takes the observations of the ``k`` copies of every member it holds (all P at
    first; member ``m``'s copies are contiguous rows, in member order) and returns their
    actions as a NumPy array. A :class:`DeterministicPolicy` runs layer by layer on
    ``(P, in, out)`` weight stacks — in NumPy (``fastmlp.numpy_layers_forward``, ~2× cheaper
    than torch at P = 1…1000) for ReLU / tanh networks, else with ``torch.baddbmm``; any other
    module whose ``forward(obs)`` returns actions (e.g. ``ActorCritic``) is vmapped over its
    parameters.

    ``keep(idx)`` drops every member but ``idx`` (positions among the held ones), so a forward
    costs what the live population needs (an MLP forward of many one-row matrices is bound by
    reading the weights), not what the longest-lived member's episode needs.
    """

    def __init__(self, policy: nn.Module, thetas: np.ndarray | Tensor) -> None:
        self.policy = policy
        self.view = ParamView(policy)
        self.P = len(thetas)
        self.members = np.arange(self.P)  # members held, ascending
        stacked = self.view.unflatten(thetas)
        self._np_layers: list[tuple[np.ndarray, np.ndarray, int]] | None = None
        self._layers: list[Any] | None = None
        self._stacked: dict[str, Tensor] | None = None
        if isinstance(policy, DeterministicPolicy):
            layers: list[Any] = []
            for i, layer in enumerate(policy.net):
                if isinstance(layer, nn.Linear):
                    W = stacked[f"net.{i}.weight"]  # (P, out, in)
                    b = stacked[f"net.{i}.bias"]  # (P, out)
                    # (P, in, out) contiguous and (P, 1, out): y = b + x @ Wᵀ per member
                    layers.append((W.transpose(1, 2).contiguous(), b.unsqueeze(1)))
                else:
                    layers.append(layer)  # elementwise activation, shared by all
            own = policy.numpy_layers()
            if own is None:
                self._layers = layers
            else:  # the same stacks as float32 arrays, with the activation codes
                pairs = [l for l in layers if isinstance(l, tuple)]
                self._np_layers = [
                    (np.ascontiguousarray(Wt.numpy(), dtype=np.float32),
                     np.ascontiguousarray(bias.numpy(), dtype=np.float32), code)
                    for (Wt, bias), (_, _, code) in zip(pairs, own)]
        else:
            from torch.func import functional_call, vmap

            buffers = dict(policy.named_buffers())

            def one(params: dict[str, Tensor], x: Tensor) -> Tensor:
                return functional_call(policy, {**params, **buffers}, (x,))

            self._stacked = stacked
            self._vmapped = vmap(one)

    def keep(self, idx: np.ndarray) -> None:
        """Hold only the members at positions ``idx`` (ascending) of :attr:`members`."""
        idx = np.asarray(idx, dtype=np.int64)
        self.members = self.members[idx]
        if self._np_layers is not None:
            self._np_layers = [(Wt[idx], b[idx], code) for Wt, b, code in self._np_layers]
            return
        t = torch.from_numpy(idx)
        if self._layers is not None:
            self._layers = [(l[0][t], l[1][t]) if isinstance(l, tuple) else l
                            for l in self._layers]
        else:
            assert self._stacked is not None
            self._stacked = {k: v[t] for k, v in self._stacked.items()}

    def act(self, obs: np.ndarray | Tensor) -> np.ndarray:
        """Actions for obs ``(R·k, *obs_shape)`` of the R held members' copies →
        ``(R·k,)`` ints or ``(R·k, act_dim)`` floats."""
        N, R = obs.shape[0], len(self.members)
        k = N // R
        policy = self.policy
        if self._np_layers is not None:
            assert isinstance(policy, DeterministicPolicy)
            x = np.asarray(obs, dtype=np.float32).reshape(R, k, policy.obs_dim)
            out = fastmlp.numpy_layers_forward(self._np_layers, x)  # (R, k, out_dim)
            a = policy.output_to_action_numpy(out)
            return a.reshape(N) if policy.discrete else a.reshape(N, -1)
        x_t = torch.as_tensor(obs, dtype=torch.float32)
        with torch.no_grad():
            if self._layers is not None:
                assert isinstance(policy, DeterministicPolicy)
                h = stacked_mlp(self._layers, x_t.reshape(R, k, policy.obs_dim))
                act = policy.output_to_action(h)  # (R, k) or (R, k, act_dim)
            else:
                act = self._vmapped(self._stacked, x_t.reshape(R, k, *x_t.shape[1:]))
            return act.reshape(N, *act.shape[2:]).numpy()


class PopulationResult(NamedTuple):
    """Returns of a population. Shapes: returns (P,); episode_returns, episode_lengths (P, k)."""

    returns: np.ndarray  # (P,) each member's mean undiscounted return over its k episodes
    episode_returns: np.ndarray  # (P, k)
    episode_lengths: np.ndarray  # (P, k) int64
    steps: int  # Σ episode lengths: the env steps that count
    discounted_returns: np.ndarray | None = None
    """(P, k) Σ_t γ^t r_t of each episode from t = 0, when a discount γ was given (else None)."""

    def fitness(self, kind: str = "undiscounted") -> np.ndarray:
        """(P,) each member's mean return over its episodes: 'undiscounted' (Σ r_t) or
        'discounted' (Σ γ^t r_t, rllab's CEM and CMA-ES at 450f0f7)."""
        if kind == "undiscounted":
            return self.returns
        if self.discounted_returns is None:
            raise ValueError("no discounted returns: evaluate with gamma=... to get them")
        return self.discounted_returns.mean(axis=1)


SUBSET_MIN_COPIES = 8
"""``evaluate_population`` splits off the members still playing (when at most half still
play) only from envs of at least this many copies; below it a split costs more than it saves."""


def evaluate_population(venv: VecEnv, policy: nn.Module, thetas: np.ndarray | Tensor,
                        episodes_per_member: int = 1, seed: int | None = None,
                        max_episode_steps: int | None = None,
                        gamma: float | None = None) -> PopulationResult:
    """Run one episode in every copy of ``venv`` (``P·k`` copies) with member ``i // k``'s θ.

    Args:
        venv: a vector env with ``num_envs == P · episodes_per_member``.
        policy: the architecture (its own weights are not used).
        thetas: ``(P, dim)`` parameters, one member per row.
        episodes_per_member: k, episodes (copies) per member.
        seed: passed to ``venv.reset`` (None continues the env's random streams).
        max_episode_steps: also end episodes after this many steps (None: only the env's own
            termination and time limit).
        gamma: also sum each episode's discounted return Σ_t γ^t r_t (``discounted_returns``).
    """
    thetas = np.asarray(thetas) if not isinstance(thetas, Tensor) else thetas
    P, k = len(thetas), int(episodes_per_member)
    N = venv.num_envs
    if N != P * k:
        raise EnvError(f"the population env has {N} copies but {P} members × {k} episodes "
                       f"need {P * k}; make it with num_envs={P * k}")
    from policylab.blackbox.recurrent_population import make_population

    pop = make_population(policy, thetas)  # PopulationPolicy, or its recurrent counterpart
    obs = venv.reset(seed=seed)
    active = np.ones(N, dtype=bool)  # (N,) still in its first episode
    ep_ret = np.zeros(N)  # (N,) float64
    ep_len = np.zeros(N, dtype=np.int64)  # (N,)
    ep_disc = np.zeros(N) if gamma is not None else None  # (N,) Σ γ^t r_t
    env: VecEnv = venv
    # the copies `env` steps: every copy (a slice, so the per-step updates work on views, not
    # gathers and scatters) until the env is split, then their indices
    rows: slice | np.ndarray = slice(None)
    pos: np.ndarray | None = None  # where the held members' copies sit in `rows` (None: all)
    held_at: slice | np.ndarray = rows  # the held members' copies in `active`
    act = np.empty(0)
    n_live = R = P  # held members with a copy still playing, and members held (R·k copies)
    while n_live:
        if 2 * n_live <= R and R * k >= SUBSET_MIN_COPIES:
            # most members have finished: act for the others only, and go on stepping only
            # their copies (same episodes, generators shared) where the env can split
            keep = np.flatnonzero(active[held_at].reshape(-1, k).any(axis=1))
            copies = (keep[:, None] * k + np.arange(k)).ravel()  # positions among the held
            pop.keep(keep)
            R = len(keep)
            sub = env.subset(copies) if pos is None else None
            if sub is not None:
                env, obs, rows = sub, obs[copies], np.arange(N)[rows][copies]
                held_at = rows
            else:
                pos = copies if pos is None else pos[copies]
                held_at = np.arange(N)[rows][pos]
        if pos is None:
            act = pop.act(obs)
        else:  # finished copies repeat their last (valid) action; their steps do not count
            act = act.copy()
            act[pos] = pop.act(obs[pos])
        tr = env.step(act)
        live_c = active[rows]  # a view while rows is a slice: read before `active` changes
        ep_ret[rows] += np.where(live_c, tr.rew, 0.0)
        if ep_disc is not None:  # γ^t with t the step's index in its episode
            ep_disc[rows] += np.where(live_c, tr.rew * np.power(gamma, ep_len[rows]), 0.0)
        ep_len[rows] += live_c
        done = tr.terminated | tr.truncated
        if max_episode_steps is not None:
            done = done | (ep_len[rows] >= max_episode_steps)
        active[rows] &= ~done
        obs = tr.obs
        held = active[held_at]
        n_live = int(np.count_nonzero(held if k == 1 else held.reshape(-1, k).any(axis=1)))
    ep_ret, ep_len = ep_ret.reshape(P, k), ep_len.reshape(P, k)
    return PopulationResult(ep_ret.mean(axis=1), ep_ret, ep_len, int(ep_len.sum()),
                            None if ep_disc is None else ep_disc.reshape(P, k))


def evaluate_members(env: Any, policy: nn.Module, thetas: np.ndarray,
                     episodes_per_member: int = 1, seed: int = 0,
                     max_episode_steps: int | None = None,
                     gamma: float | None = None) -> PopulationResult:
    """The plain loop: member after member, each with its own ``k``-copy env seeded
    ``seed + m·k`` (so copy ``j`` of member ``m`` is seeded ``seed + m·k + j`` as in a
    ``P·k``-copy env seeded ``seed``) and one unbatched forward per step.

    The reference that :func:`evaluate_population` is tested and benchmarked against.
    """
    view = ParamView(policy)
    k = int(episodes_per_member)
    rets, lens, discs = [], [], []
    venv = make_vec(env, num_envs=k, seed=seed)
    try:
        for m, theta in enumerate(np.asarray(thetas)):
            view.set(theta)
            obs = venv.reset(seed=seed + m * k)
            active = np.ones(k, dtype=bool)
            r, n, d = np.zeros(k), np.zeros(k, dtype=np.int64), np.zeros(k)
            while active.any():
                with torch.no_grad():
                    a = policy.act(torch.as_tensor(obs, dtype=torch.float32), True).numpy()
                tr = venv.step(a)
                r += np.where(active, tr.rew, 0.0)
                if gamma is not None:
                    d += np.where(active, tr.rew * np.power(gamma, n), 0.0)
                n += active
                done = tr.terminated | tr.truncated
                if max_episode_steps is not None:
                    done = done | (n >= max_episode_steps)
                active &= ~done
                obs = tr.obs
            rets.append(r)
            lens.append(n)
            discs.append(d)
    finally:
        venv.close()
    R, L = np.stack(rets), np.stack(lens)
    return PopulationResult(R.mean(axis=1), R, L, int(L.sum()),
                            None if gamma is None else np.stack(discs))


def make_population_env(env: Any, num_envs: int, seed: int) -> VecEnv:
    """A fresh ``num_envs``-copy vector env of ``env`` (an id or factory; Box actions in
    [−1, 1]). A ready-made :class:`VecEnv` is used as is when its size fits."""
    if isinstance(env, VecEnv):
        if env.num_envs != num_envs:
            raise EnvError(f"a population of {num_envs} copies cannot run in the given VecEnv "
                           f"of {env.num_envs}; pass the env id or a factory instead")
        return env
    return make_vec(env, num_envs=num_envs, seed=seed, rescale_actions=True)


def fitness_stats(fitness: np.ndarray) -> dict[str, float]:
    """``fitness_mean/max/min/std`` of one population's returns ``(P,)`` for ``run.log``."""
    f = np.asarray(fitness, dtype=float)
    return {"fitness_mean": float(f.mean()), "fitness_max": float(f.max()),
            "fitness_min": float(f.min()), "fitness_std": float(f.std())}


def take_members(results: list[PopulationResult], samples: int) -> tuple[int, PopulationResult]:
    """rllab's ``batch_size`` criterion over populations evaluated one after another: the members,
    in order, up to and including the one whose episodes bring the running total of steps to
    ``samples`` (all of them if the total stays short). Returns (how many, their result).

    Shapes: each result's arrays (P_j, ...) → the kept members' (n, ...), n ≤ Σ P_j.
    """
    lengths = np.concatenate([r.episode_lengths.sum(axis=1) for r in results])  # (ΣP,)
    reached = np.nonzero(np.cumsum(lengths) >= samples)[0]
    n = int(reached[0]) + 1 if len(reached) else len(lengths)

    def cat(name: str) -> np.ndarray | None:
        parts = [getattr(r, name) for r in results]
        return None if parts[0] is None else np.concatenate(parts)[:n]

    ep_len = cat("episode_lengths")
    return n, PopulationResult(returns=cat("returns"), episode_returns=cat("episode_returns"),
                               episode_lengths=ep_len, steps=int(ep_len.sum()),
                               discounted_returns=cat("discounted_returns"))


def run_search(run: Run, policy: nn.Module, es: Any, episodes_per_member: int = 1,
               max_episode_steps: int | None = None,
               metrics: Callable[[], dict[str, float]] | None = None,
               samples_per_iteration: int | None = None) -> nn.Module:
    """The loop every parameter-space method shares, until the run's step budget is spent:

        θ_1…θ_P = es.ask();  R = batched returns;  es.tell(θ, R);  policy ← es.mean;  log

    ``es`` speaks ask/tell and has ``popsize`` and ``mean``; ``metrics()`` adds the method's
    own columns to each row. The population env (``popsize · episodes_per_member`` copies of
    ``run.env_spec``) is reset each iteration with a seed drawn from ``run.np_rng``, so an
    iteration's episodes depend only on the run's generator state: a resumed run draws the same
    episodes as an uninterrupted one. Steps and episodes are reported with
    ``run.add_timesteps`` / ``run.add_episodes``. Call ``run.track(policy=..., es=...)`` first.

    With ``num_workers = w ≥ 1`` in the config, ``w`` Ray actors evaluate contiguous shares of
    the members (:class:`policylab.blackbox.ray_population.RayPopulation`), with the same numbers.

    The config's ``fitness`` (default 'undiscounted') picks what ``es.tell`` ranks: each
    member's mean Σ r_t, or 'discounted', Σ γ^t r_t from t = 0 with the config's ``gamma``.

    ``samples_per_iteration = S`` is rllab's ``batch_size`` for CEM and CMA-ES: an iteration asks
    populations one after another until their episodes total S steps, keeps the members up to
    the one that reaches S (:func:`take_members`) and tells ``es`` all of them at once; the steps
    of the members asked past it are evaluated but neither counted nor told (rllab's parallel
    sampler discards them alike).
    """
    view = ParamView(policy)
    k = int(episodes_per_member)
    kind = getattr(run.cfg, "fitness", "undiscounted")
    gamma = float(run.cfg.gamma) if kind == "discounted" else None
    # run.env (1 copy) is not stepped; resetting it lets checkpoints carry its state, so a
    # resume restores it quietly instead of warning that episodes start afresh
    run.env.reset()
    workers = getattr(run.cfg, "num_workers", 0)
    pool: Any = None
    venv: Any = None
    if workers != 0:  # Ray actors evaluate shares of the members
        from policylab.blackbox.ray_population import RayPopulation

        pool = run.worker_pool = RayPopulation(run.env_spec, policy, es.popsize, k, workers,
                                               seed=run.seed, note=run.note)
    else:
        venv = make_population_env(run.env_spec, es.popsize * k, run.seed)
    try:
        def evaluate(thetas: np.ndarray) -> PopulationResult:
            seed = int(run.np_rng.integers(2**31 - 1))
            if pool is not None:
                return pool.evaluate(thetas, seed, max_episode_steps)
            return evaluate_population(venv, policy, thetas, k, seed, max_episode_steps, gamma)

        while not run.done:
            thetas = es.ask()  # (P, dim)
            res = evaluate(thetas)
            if samples_per_iteration is not None:
                asked, results = [thetas], [res]
                while sum(r.steps for r in results) < samples_per_iteration:
                    asked.append(es.ask())
                    results.append(evaluate(asked[-1]))
                n, res = take_members(results, samples_per_iteration)
                thetas = np.concatenate(asked)[:n]
            run.add_timesteps(res.steps)
            run.add_episodes(res.episode_returns.ravel(), res.episode_lengths.ravel())
            fitness = res.fitness(kind)
            es.tell(thetas, fitness)
            view.set(es.mean)
            extra = {"members": len(fitness)} if samples_per_iteration is not None else {}
            run.log(**fitness_stats(fitness), **extra, **(metrics() if metrics is not None else {}),
                    **(pool.log_metrics() if pool is not None else {}))
    finally:
        if pool is not None:
            pool.close()
        elif venv is not run.env_spec:
            venv.close()
    return policy


def check_no_normalization(cfg: Any) -> None:
    """Parameter-space methods act with fixed deterministic policies: refuse the running
    observation/reward normalization (its statistics would drift within a population)."""
    from policylab.errors import ConfigError

    for name in ("normalize_obs", "normalize_reward"):
        if getattr(cfg, name, False):
            algo = getattr(cfg, "algo_name", "this algorithm")
            raise ConfigError(f"{algo} option {name}=True is not supported: a population is "
                              f"evaluated with fixed policies; leave {name} off.")
