"""``VecEnv``: the one place that knows Gymnasium's autoreset semantics.

Two backends sit under one interface, and both are turned into *same-step*
autoreset: a copy that finishes at step ``t`` reports its true final observation in
``Transition.final_obs`` and its reset observation in ``Transition.obs`` of the same step.

- native NumPy tasks (:mod:`policylab.envs.classic`), already same-step, with exact state;
- a ``gymnasium.vector.SyncVectorEnv`` in ``SAME_STEP`` mode for everything else, the final
  observation read from ``infos["final_obs"]``.

Above this module code sees clean arrays; actions are rescaled and clipped here, observations
and rewards are checked for NaN/inf here, episode returns and lengths are tracked here.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policylab.envs.classic import NativeVectorEnv
from policylab.envs.spaces import check_supported
from policylab.errors import EnvError


class Transition(NamedTuple):
    """One vector step. Shapes: obs, final_obs (N, *obs_shape); the rest (N,)."""

    obs: np.ndarray  # (N, *obs_shape) what to act on next (already reset where done)
    rew: np.ndarray  # (N,) float32
    terminated: np.ndarray  # (N,) bool — true end, no bootstrap
    truncated: np.ndarray  # (N,) bool — time limit, bootstrap from final_obs
    final_obs: np.ndarray  # (N, *obs_shape) the true s_{t+1}; equals obs where not done
    episode_return: np.ndarray  # (N,) float64, NaN except where an episode ended this step
    episode_length: np.ndarray  # (N,) int64, 0 except where an episode ended this step


class Backend(Protocol):
    """What a :class:`VecEnv` drives: raw actions in, same-step-autoreset arrays out."""

    kind: str
    num_envs: int
    single_observation_space: gym.Space
    single_action_space: gym.Space

    def reset(self, seed: int | None) -> np.ndarray: ...

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(obs, rew, terminated, truncated, final_obs)``, same-step autoreset.

        ``final_obs is obs`` (the same object) exactly when no copy ended this step; otherwise
        ``obs`` is a new array holding the reset observations of the copies that ended.
        """
        ...

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None: ...

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


class NativeBackend:
    """A :class:`~policylab.envs.classic.NativeVectorEnv` (already same-step, exact state)."""

    kind = "native"

    def __init__(self, env: NativeVectorEnv) -> None:
        self.env = env
        self.num_envs = env.num_envs
        self.single_observation_space = env.single_observation_space
        self.single_action_space = env.single_action_space
        # bound methods straight from the env: no extra call layer in the hot loop
        self.reset = env.reset_arrays
        self.step = env.step_arrays
        self.get_state = env.get_state_arrays
        self.set_state = env.set_state_arrays

    def subset(self, idx: np.ndarray) -> NativeBackend:
        """The copies ``idx`` as their own backend (see ``NativeVectorEnv.subset``)."""
        return NativeBackend(self.env.subset(idx))

    def close(self) -> None:
        self.env.close()


STATELESS_WRAPPERS: tuple[type, ...] = (gym.wrappers.OrderEnforcing,
                                         gym.wrappers.PassiveEnvChecker)
"""Wrappers ``gymnasium.make`` adds that keep no state a resumed run needs beyond "reset has
been called" (set on restore), so the env's own ``get_state_arrays`` is then its whole state."""


class SyncBackend:
    """``gymnasium.vector.SyncVectorEnv`` in SAME_STEP mode over ready-made single envs."""

    kind = "sync"

    def __init__(self, envs: list[gym.Env]) -> None:
        self.env = gym.vector.SyncVectorEnv(
            [lambda e=e: e for e in envs], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
        )
        self.num_envs = self.env.num_envs
        self.single_observation_space = self.env.single_observation_space
        self.single_action_space = self.env.single_action_space

    def reset(self, seed: int | None) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        return obs

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        obs, rew, terminated, truncated, infos = self.env.step(actions)
        done = terminated | truncated
        final_obs = obs
        if done.any():
            final_obs = obs.copy()
            for i in np.flatnonzero(done):
                final_obs[i] = infos["final_obs"][i]
        return obs, rew, terminated, truncated, final_obs

    def _exporters(self) -> list[Any] | None:
        """Each copy's unwrapped env where all of them export their state exactly
        (``get_state_arrays`` / ``set_state_arrays``, e.g. MinAtar's games) behind wrappers that
        hold none (Gymnasium's order and passive checks), else None."""
        out = []
        for env in self.env.envs:
            e = env
            while isinstance(e, gym.Wrapper):
                if not isinstance(e, STATELESS_WRAPPERS):
                    return None
                e = e.env
            if not (hasattr(e, "get_state_arrays") and hasattr(e, "set_state_arrays")):
                return None
            out.append(e)
        return out

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
        """Every copy's exact state where the envs can give it (``"<i>/<name>"`` arrays), else
        None: arbitrary Python envs cannot be snapshotted exactly."""
        envs = self._exporters()
        if envs is None:
            return None
        arrays: dict[str, np.ndarray] = {}
        metas = []
        for i, e in enumerate(envs):
            a, m = e.get_state_arrays()
            arrays.update({f"{i}/{k}": v for k, v in a.items()})
            metas.append(m)
        return arrays, {"copies": metas}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        envs = self._exporters()
        if envs is None or len(meta.get("copies", ())) != len(envs):
            raise EnvError(
                "this vector env wraps arbitrary Gymnasium envs and cannot restore a saved "
                "state; resume with a native env, or restart the environment from a fresh reset"
            )
        for env in self.env.envs:  # a restored env has been reset, as far as the checks go
            while isinstance(env, gym.Wrapper):
                if isinstance(env, gym.wrappers.OrderEnforcing):
                    env._has_reset = True
                elif isinstance(env, gym.wrappers.PassiveEnvChecker):  # ran in the saved run
                    env.checked_reset = env.checked_step = env.checked_data_reuse = True
                env = env.env
        for i, (e, m) in enumerate(zip(envs, meta["copies"], strict=True)):
            pre = f"{i}/"
            e.set_state_arrays({k[len(pre):]: v for k, v in arrays.items() if k.startswith(pre)},
                               m)

    def close(self) -> None:
        self.env.close()


class VecEnv:
    """N copies of an environment behind one array interface (see docs/internals.md).

    Attributes: ``num_envs``; ``single_observation_space`` (a Box; Discrete observations are
    one-hot encoded to float32); ``single_action_space`` (``Box(-1, 1)`` for Box actions when
    ``rescale_actions``; else the true space); ``raw_action_space`` (the true space);
    ``env_id`` (the id, or None for a user factory).
    """

    def __init__(
        self,
        backend: Backend,
        env_id: str | None = None,
        seed: int | None = None,
        rescale_actions: bool = True,
    ) -> None:
        check_supported(backend.single_observation_space, backend.single_action_space, env_id)
        self._backend = backend
        self.num_envs: int = backend.num_envs
        self.env_id = env_id
        self._seed = seed
        self._seed_used = False
        self._needs_reset = True
        n = self.num_envs

        obs_space = backend.single_observation_space
        self._one_hot: np.ndarray | None = None
        if isinstance(obs_space, spaces.Discrete):
            self._one_hot = np.eye(int(obs_space.n), dtype=np.float32)
            self._obs_start = int(obs_space.start)
            obs_space = spaces.Box(0.0, 1.0, (int(obs_space.n),), np.float32)
        self.single_observation_space: spaces.Box = obs_space

        self.raw_action_space: spaces.Box | spaces.Discrete = backend.single_action_space
        self.rescale_actions = bool(rescale_actions)
        raw = self.raw_action_space
        self._box_actions = isinstance(raw, spaces.Box)
        if isinstance(raw, spaces.Box):
            self._act_shape = (n, *raw.shape)
            self._low, self._high = raw.low, raw.high
            if self.rescale_actions:
                if not (np.isfinite(raw.low).all() and np.isfinite(raw.high).all()):
                    raise EnvError(
                        f"the action space {raw} has infinite bounds, so actions in [-1, 1] "
                        "cannot be rescaled to it; pass rescale_actions=False"
                    )
                low64, high64 = raw.low.astype(np.float64), raw.high.astype(np.float64)
                self._center = ((low64 + high64) / 2).astype(raw.dtype)
                self._half = ((high64 - low64) / 2).astype(raw.dtype)
                self.single_action_space = spaces.Box(-1.0, 1.0, raw.shape, np.float32)
            else:
                self.single_action_space = raw
        else:
            self._act_lo = int(raw.start)
            self._act_hi = int(raw.start + raw.n - 1)
            self.single_action_space = raw

        self._ep_return = np.zeros(n)  # (N,) running raw return of the current episode
        self._ep_length = np.zeros(n, dtype=np.int64)  # (N,)
        self._step_count = 0  # VecEnv.step calls so far, for error messages
        self._obs: np.ndarray | None = None  # last raw obs (before one-hot), for get_state
        # shared read-only "no episode ended" arrays: most steps end no episode
        self._no_return = np.full(n, np.nan)
        self._no_return.flags.writeable = False
        self._no_length = np.zeros(n, dtype=np.int64)
        self._no_length.flags.writeable = False

    # --- public API --------------------------------------------------------------------------
    @property
    def unwrapped(self) -> VecEnv:
        """The innermost VecEnv (wrappers such as NormalizeVec override this)."""
        return self

    @property
    def backend(self) -> Backend:
        """The object that actually steps the copies (native or sync)."""
        return self._backend

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every copy; copy ``i`` is seeded ``seed + i``. Returns obs ``(N, *obs_shape)``.

        With ``seed=None`` the first reset uses the seed given to :func:`make_vec`; later ones
        continue each copy's random stream.
        """
        if seed is None and not self._seed_used:
            seed = self._seed
        self._seed_used = True
        obs = self._backend.reset(seed)
        if not np.isfinite(obs).all():
            self._raise_nonfinite(obs, "observation", on_reset=True)
        self._obs = obs
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        self._needs_reset = False
        return self._encode(obs)

    def step(self, actions: np.ndarray) -> Transition:
        """Step every copy. actions: ``(N, *act_shape)`` floats (Box) or ``(N,)`` ints (Discrete).

        Box actions are mapped from [-1, 1] to the true bounds when ``rescale_actions`` and always
        clipped to the true bounds. Copies that end are reset in this same step.
        """
        if self._needs_reset:
            raise EnvError("step() was called before reset(); call venv.reset() first")
        raw = self._prepare_actions(actions)
        obs, rew, terminated, truncated, final_obs = self._backend.step(raw)
        self._step_count += 1
        # one vectorized check per array in the hot loop; the search for the culprit is rare
        if not np.isfinite(rew).all():
            self._raise_nonfinite(rew, "reward")
        if not np.isfinite(final_obs).all():
            self._raise_nonfinite(final_obs, "observation")
        self._ep_return += rew
        self._ep_length += 1
        if final_obs is not obs:  # backends return final_obs is obs exactly when no copy ended
            done = np.flatnonzero(terminated | truncated)
            if not np.isfinite(obs).all():
                self._raise_nonfinite(obs, "observation", on_reset=True)
            episode_return = np.full(self.num_envs, np.nan)
            episode_return[done] = self._ep_return[done]
            episode_length = np.zeros(self.num_envs, dtype=np.int64)
            episode_length[done] = self._ep_length[done]
            self._ep_return[done] = 0.0
            self._ep_length[done] = 0
        else:
            episode_return, episode_length = self._no_return, self._no_length
        self._obs = obs
        enc_obs = self._encode(obs)
        enc_final = enc_obs if final_obs is obs else self._encode(final_obs)
        return Transition(
            enc_obs,
            rew.astype(np.float32, copy=False),
            terminated,
            truncated,
            enc_final,
            episode_return,
            episode_length,
        )

    def subset(self, idx: np.ndarray) -> VecEnv | None:
        """A VecEnv of the copies ``idx`` that continues their episodes from where they are
        (running statistics included, generators shared), or None where the backend cannot
        split (a synchronous env of arbitrary Gymnasium envs). This env is left as it was.

        Population evaluation steps only the copies whose episode is still running this way.
        """
        if self._needs_reset:
            raise EnvError("subset() was called before reset(); call venv.reset() first")
        split = getattr(self._backend, "subset", None)
        if split is None:
            return None
        idx = np.asarray(idx, dtype=np.int64)
        new = VecEnv(split(idx), env_id=self.env_id, rescale_actions=self.rescale_actions)
        assert self._obs is not None
        new._obs = self._obs[idx]
        new._ep_return = self._ep_return[idx].copy()
        new._ep_length = self._ep_length[idx].copy()
        new._step_count = self._step_count
        new._seed_used, new._needs_reset = True, False
        return new

    def get_state(self) -> dict[str, Any] | None:
        """Exact simulator state for resumable training, or None where the env cannot give it.

        Every entry is a NumPy array except ``"json"``, a JSON-able dict (generator states,
        backend kind, num_envs, env_id): save the arrays with ``np.savez`` and ``"json"`` with
        ``json.dump``. Array keys: ``"env/<name>"`` (backend physics, counters),
        ``"obs"`` (last raw observation), ``"episode_return"``, ``"episode_length"``,
        ``"step_count"``.
        """
        got = self._backend.get_state()
        if got is None:
            return None
        if self._needs_reset:
            raise EnvError("get_state() was called before reset(); call venv.reset() first")
        arrays, meta = got
        state: dict[str, Any] = {f"env/{k}": v for k, v in arrays.items()}
        state["obs"] = np.array(self._obs)
        state["episode_return"] = self._ep_return.copy()
        state["episode_length"] = self._ep_length.copy()
        state["step_count"] = np.array(self._step_count, dtype=np.int64)
        state["json"] = {
            "backend": self._backend.kind,
            "num_envs": self.num_envs,
            "env_id": self.env_id,
            "env": meta,
        }
        return state

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        """Restore :meth:`get_state` output; returns the obs to act on ``(N, *obs_shape)``."""
        meta = state.get("json")
        if not isinstance(meta, dict) or "backend" not in meta:
            raise EnvError(
                "the saved env state has no 'json' entry; pass the full dict that "
                "get_state() returned (arrays and its 'json' entry)"
            )
        if meta["backend"] != self._backend.kind or int(meta["num_envs"]) != self.num_envs:
            raise EnvError(
                f"the saved env state is for a {meta['backend']!r} env with {meta['num_envs']} "
                f"copies but this one is {self._backend.kind!r} with {self.num_envs}; "
                "recreate the env with the same id and num_envs before restoring"
            )
        saved_id, own_id = meta.get("env_id"), self.env_id
        if (
            saved_id is not None
            and own_id is not None
            and (saved_id.removeprefix("policylab/") != own_id.removeprefix("policylab/"))
        ):
            raise EnvError(
                f"the saved env state is for {saved_id!r} but this env is {own_id!r}; "
                "recreate the env with the same id and num_envs before restoring"
            )
        arrays = {k[4:]: v for k, v in state.items() if k.startswith("env/")}
        self._backend.set_state(arrays, meta["env"])
        self._obs = np.array(state["obs"])
        self._ep_return = np.array(state["episode_return"], dtype=np.float64)
        self._ep_length = np.array(state["episode_length"], dtype=np.int64)
        self._step_count = int(state["step_count"])
        self._seed_used = True
        self._needs_reset = False
        return self._encode(self._obs)

    def close(self) -> None:
        """Release the underlying environments."""
        self._backend.close()

    def __enter__(self) -> VecEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        name = self.env_id if self.env_id is not None else "factory"
        return f"VecEnv({name!r}, num_envs={self.num_envs}, backend={self._backend.kind!r})"

    # --- helpers -----------------------------------------------------------------------------
    def _encode(self, obs: np.ndarray) -> np.ndarray:
        if self._one_hot is None:
            return obs
        return self._one_hot[np.asarray(obs, dtype=np.int64) - self._obs_start]

    def _prepare_actions(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        if self._box_actions:
            if a.shape != self._act_shape:
                if a.size != int(np.prod(self._act_shape)):
                    raise EnvError(
                        f"got actions of shape {a.shape} but this env expects "
                        f"{self._act_shape} (num_envs, *action_shape); reshape the actions"
                    )
                a = a.reshape(self._act_shape)
            a = a.astype(self.raw_action_space.dtype, copy=False)
            if self.rescale_actions:
                a = self._center + self._half * a
            return np.minimum(np.maximum(a, self._low), self._high)  # np.clip, minus overhead
        if a.dtype.kind not in "iu":
            if a.dtype.kind == "b" or (a.dtype.kind == "f" and np.array_equal(a, np.round(a))):
                a = a.astype(np.int64)
            else:
                raise EnvError(
                    f"got {a.dtype} actions for a Discrete action space; pass integer actions "
                    "of shape (num_envs,)"
                )
        if a.shape != (self.num_envs,):
            if a.size != self.num_envs:
                raise EnvError(
                    f"got actions of shape {a.shape} but this env expects ({self.num_envs},) "
                    "integer actions; pass one action per copy"
                )
            a = a.reshape(self.num_envs)
        a = a.astype(np.int64, copy=False)
        # one reduction: a − lo read as unsigned puts negatives above n − 1 too
        if (a - self._act_lo).view(np.uint64).max() > self._act_hi - self._act_lo:
            bad = int(np.flatnonzero((a < self._act_lo) | (a > self._act_hi))[0])
            raise EnvError(
                f"action {int(a[bad])} for environment copy {bad} is outside "
                f"{{{self._act_lo}, ..., {self._act_hi}}}; pass actions in that range"
            )
        return a

    def _raise_nonfinite(self, x: np.ndarray, what: str, on_reset: bool = False) -> None:
        bad = ~np.isfinite(x.reshape(self.num_envs, -1)).all(axis=1)
        i = int(np.flatnonzero(bad)[0])
        val = x.reshape(self.num_envs, -1)[i]
        kind = "NaN" if np.isnan(val).any() else "infinite"
        fix = (
            "add reward clipping"
            if what == "reward"
            else "clip its observations (e.g. gymnasium.wrappers.ClipObservation)"
        )
        if on_reset:
            where = f"when it reset at step {self._step_count}"
        else:
            where = f"at step {self._step_count} (step {self._ep_length[i] + 1} of its episode)"
        raise EnvError(
            f"environment copy {i} returned a {kind} {what} {where}; "
            f"check the environment's dynamics or {fix}"
        )
