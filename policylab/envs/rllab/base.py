"""The base of the native rllab basic tasks and their partially observable variants.

:class:`RllabVectorEnv` is a :class:`~policylab.envs.classic.NativeVectorEnv` (N copies in one
set of array operations, same-step autoreset, exact ``get_state``/``set_state``) that adds what
Duan et al. (2016) layer over each basic task:

- ``variant = "LS"`` (limited sensors): only ``position_obs``, rllab's ``position_only`` entries;
- ``variant = "NO"``: i.i.d. ``N(0, 0.1²)`` on every observed entry and actions executed 3 steps
  late through a zero-filled FIFO, cleared per copy at its reset (rllab's
  ``NoisyObservationEnv`` over ``DelayedActionEnv``);
- ``variant = "SI"``: the physical parameters ``param_ranges`` redrawn per copy at every reset
  from that copy's generator before its initial state (rllab's ``IdentificationEnv``, which
  rebuilds the Box2D world with ``noise=True`` at every reset).

The physical parameters are the first rows of ``state``, so saving, restoring and
:meth:`subset` carry them. The SI protocol of :mod:`policylab.envs.wrappers`
(``param_ranges``, ``physical_params``, ``randomize_params``, ``sample_params``) is implemented
here, so ``SystemIdentification(make_vec("rllab/CartPoleBalancing-v0", …))`` works as well.

Observation noise comes from one generator per vector env (seeded ``[seed, 0x6E6F]`` on a seeded
reset): drawing per copy would cost a Python call per copy per step. So, unlike the noise-free
tasks, copy ``i`` of an NO env does not replay the single env seeded ``seed + i``; it is still
reproducible from the seed.

Speed path. The cart-poles and the acrobot also have compiled kernels
(:mod:`policylab.envs.rllab._kernels`, Numba) of the same step, operation for operation (Mountain
Car compiles its own contact step, :mod:`policylab.envs.rllab._contact`):
``backend="auto"`` (default) uses them where ``numba`` imports (a dependency of policylab; NumPy
where it is missing), ``"numpy"`` always runs the NumPy code here, ``"numba"`` requires them.
With them a step of the noise-free variants is one kernel call (clip, physics, reward,
termination, step count, float32 observation) and resets draw in a kernel from each copy's own
generator; ``-NO`` runs the kernel physics under this module's FIFO and noise.
"""

from __future__ import annotations

import functools
import importlib
import logging
import os
import sys
import tempfile
from types import ModuleType
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from policylab.envs.classic import NativeVectorEnv
from policylab.envs.render import Window, check_render_mode
from policylab.errors import EnvError

VARIANTS = ("", "LS", "NO", "SI")
NOISE_STD = 0.1  # Duan et al.: N(0, 0.1²) observation noise
ACTION_DELAY = 3  # Duan et al.: actions take effect 3 steps late
BACKENDS = ("auto", "numpy", "numba")

_log = logging.getLogger(__name__)


@functools.cache
def numba_kernels() -> ModuleType | None:
    """:mod:`policylab.envs.rllab._kernels` (imports and loads Numba), or None without numba.

    Numba caches the compiled kernels beside the module, else under the user's cache directory;
    where neither is writable (a read-only install and home) it refuses ``cache=True``, so the
    kernels then cache in a per-user folder of the system's temporary directory.
    """
    try:
        return importlib.import_module("policylab.envs.rllab._kernels")
    except ImportError as e:  # numba missing (or unusable): the NumPy path, as before
        _log.debug("rllab basic tasks step in NumPy (no numba kernels: %s)", e)
        return None
    except RuntimeError as e:  # numba: "cannot cache function ...: no locator available"
        import numba

        uid = os.getuid() if hasattr(os, "getuid") else "user"
        numba.config.CACHE_DIR = os.path.join(tempfile.gettempdir(), f"policylab-numba-{uid}")
        _log.debug("numba kernels cache in %s (%s)", numba.config.CACHE_DIR, e)
        sys.modules.pop("policylab.envs.rllab._kernels", None)
        try:
            return importlib.import_module("policylab.envs.rllab._kernels")
        except (ImportError, RuntimeError) as e2:
            _log.debug("rllab basic tasks step in NumPy (numba kernels unusable: %s)", e2)
            return None


class RllabVectorEnv(NativeVectorEnv):
    """N copies of one rllab basic task (subclasses: physics) with its PO variant (``variant``).

    Subclasses set ``param_names``/``nominal_params``/``param_ranges`` (parameters lead
    ``state_names``), ``body_names`` (the rest of the state), ``obs_size``, ``position_obs``,
    ``act_high``, and implement ``_initial_bodies(rng, params) -> (S - P,)``,
    ``_physics(u) -> (reward, terminated)`` (u: (N,) executed force/torque, already clipped) and
    ``_full_obs(state) -> (k, obs_size)`` float64. Warm-start impulses live in ``warm_names``
    extras that persist across autoresets like rllab's long-lived Box2D world, and are zeroed by
    a seeded reset (a fresh world) and by an SI reset (rllab builds a new world).

    Subclasses with ``has_kernels = True`` also implement ``_kernel_step`` (and, if their reset
    can be drawn in a kernel, ``_kernel_reset``), used when ``backend`` resolves to ``"numba"``.
    """

    variant: ClassVar[str] = ""
    default_max_episode_steps: ClassVar[int | None] = 500
    param_names: ClassVar[tuple[str, ...]] = ()
    nominal_params: ClassVar[tuple[float, ...]] = ()
    param_ranges: ClassVar[dict[str, tuple[float, float]]] = {}
    body_names: ClassVar[tuple[str, ...]] = ()
    warm_names: ClassVar[tuple[str, ...]] = ()
    obs_size: ClassVar[int] = 0
    position_obs: ClassVar[tuple[int, ...]] = ()
    act_high: ClassVar[float] = 1.0
    reset_modes: ClassVar[tuple[str, ...]] = ("rllab",)
    has_kernels: ClassVar[bool] = False  # a Numba step in policylab.envs.rllab._kernels

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        reset_mode: str = "rllab",
        backend: str = "auto",
    ) -> None:
        if self.variant not in VARIANTS:
            raise EnvError(f"unknown variant {self.variant!r}; use one of {VARIANTS}")
        if reset_mode not in self.reset_modes:
            raise EnvError(
                f"{type(self).__name__} has no reset_mode {reset_mode!r}; pass one of "
                f"{', '.join(repr(m) for m in self.reset_modes)}"
            )
        self.reset_mode = reset_mode
        self.backend = self._resolve_backend(backend)
        self._rng_cache: tuple | None = None  # (rngs, kept refs, next_double, state addresses)
        self._nominal = np.array(self.nominal_params, dtype=np.float64)
        self.state_names = self.param_names + self.body_names  # type: ignore[misc]
        self.randomize_params = self.variant == "SI"
        self.obs_noise = NOISE_STD if self.variant == "NO" else 0.0
        self.action_delay = ACTION_DELAY if self.variant == "NO" else 0
        self._obs_idx = (
            np.array(self.position_obs) if self.variant == "LS" else np.arange(self.obs_size)
        )
        k = len(self._obs_idx)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (k,), np.float32)
        self.single_action_space = spaces.Box(-self.act_high, self.act_high, (1,), np.float32)
        self._noise_rng = np.random.default_rng()
        self._fifo_names = tuple(f"fifo{j}" for j in range(self.action_delay))
        super().__init__(num_envs, max_episode_steps, render_mode)

    def _alloc(self, n: int) -> None:
        super()._alloc(n)
        for name in self.warm_names + self._fifo_names:
            setattr(self, f"_{name}", np.zeros(n))
        self._rng_cache = None

    def _resolve_backend(self, backend: str) -> str:
        if backend not in BACKENDS:
            raise EnvError(f"unknown backend {backend!r}; pass one of {BACKENDS}")
        if backend == "numpy":
            return "numpy"
        if not self.has_kernels:
            if backend == "numba":
                raise EnvError(
                    f"{type(self).__name__} has no numba kernel; pass backend='auto' or 'numpy'"
                )
            return "numpy"
        if numba_kernels() is None:
            if backend == "numba":
                raise EnvError(
                    "backend='numba' needs the numba package: pip install numba "
                    "(or pass backend='numpy')"
                )
            return "numpy"
        return "numba"

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["_rng_cache"] = None  # raw addresses of this process's generators
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self.backend == "numba" and numba_kernels() is None:
            self.backend = "numpy"  # unpickled where numba is missing: the same steps in NumPy

    def _rng_pointers(self) -> tuple[Any, np.ndarray] | None:
        """NumPy's ``next_double`` and each copy's generator state address (for kernel resets).

        The tuple keeps the generators referenced, so the addresses stay valid; it is rebuilt
        whenever ``self.rngs`` is replaced (seeded reset, ``set_state``, ``subset``). None when the
        copies' bit generators are not all of one type.
        """
        assert self.rngs is not None
        c = self._rng_cache
        if c is None or c[0] is not self.rngs or len(c[1]) != len(self.rngs):
            bgs = [r.bit_generator for r in self.rngs]
            if any(type(b) is not type(bgs[0]) for b in bgs):
                return None
            faces = [b.ctypes for b in bgs]
            ptrs = np.array([f.state_address for f in faces], dtype=np.uint64)
            c = self._rng_cache = (self.rngs, tuple(self.rngs), faces[0].next_double, ptrs)
        return c[2], c[3]

    # --- system identification protocol (policylab.envs.wrappers) ---------------------------
    @property
    def physical_params(self) -> dict[str, np.ndarray]:
        """Current parameter values per copy, ``{name: (N,)}`` (copies)."""
        return {k: self.state[j].copy() for j, k in enumerate(self.param_names)}

    def _draw_params(self, rng: np.random.Generator) -> np.ndarray:
        lo = np.array([self.param_ranges[k][0] for k in self.param_names])
        hi = np.array([self.param_ranges[k][1] for k in self.param_names])
        return rng.uniform(lo, hi)

    def sample_params(self, rng: np.random.Generator, idx: Any) -> None:
        """Draw new parameters for the copies ``idx`` from ``rng`` (one draw per copy, in order)."""
        for i in np.atleast_1d(np.asarray(idx, dtype=np.int64)):
            self.state[: len(self.param_names), i] = self._draw_params(rng)

    # --- NativeVectorEnv hooks ----------------------------------------------------------------
    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        if self.randomize_params:
            params = self._draw_params(rng)  # rllab: the world is rebuilt before reset draws
        else:
            params = self._nominal
        return np.array([*params, *self._initial_bodies(rng, params)])

    def _on_reset(self, idx: np.ndarray) -> None:
        for name in self._fifo_names:
            getattr(self, f"_{name}")[idx] = 0.0
        if self.randomize_params:
            for name in self.warm_names:
                getattr(self, f"_{name}")[idx] = 0.0

    def _extra_state(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, f"_{k}").copy() for k in self.warm_names + self._fifo_names}

    def reset_arrays(self, seed: int | None = None) -> np.ndarray:
        if seed is not None or self.rngs is None:
            for name in self.warm_names:  # a fresh Box2D world
                getattr(self, f"_{name}")[:] = 0.0
            self._noise_rng = np.random.default_rng(None if seed is None else [seed, 0x6E6F])
        return super().reset_arrays(seed)

    def get_state_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays, meta = super().get_state_arrays()
        meta["noise_rng"] = self._noise_rng.bit_generator.state
        return arrays, meta

    def set_state_arrays(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        super().set_state_arrays(arrays, meta)
        if meta.get("noise_rng") is not None:
            self._noise_rng = np.random.default_rng()
            self._noise_rng.bit_generator.state = meta["noise_rng"]

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.asarray(actions, dtype=np.float64).reshape(self.num_envs)
        u = np.minimum(np.maximum(u, -self.act_high), self.act_high)  # rllab clips to bounds
        if self.action_delay:
            # rllab's DelayedActionEnv: run the oldest queued action, then enqueue this one
            fifo = [getattr(self, f"_{k}") for k in self._fifo_names]
            run = fifo[0].copy()
            for j in range(len(fifo) - 1):
                fifo[j][:] = fifo[j + 1]
            fifo[-1][:] = u
            u = run
        return self._physics(u)

    def step_arrays(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self.backend != "numba" or self.action_delay or self.obs_noise:
            return super().step_arrays(actions)
        # NativeVectorEnv.step_arrays, with the kernel doing dynamics, counting and observing
        n = self.num_envs
        u = np.ascontiguousarray(actions, dtype=np.float64).reshape(n)
        rew, term, trunc = np.empty(n), np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        obs = np.empty((n, len(self._obs_idx)), dtype=np.float32)
        horizon = -1 if self.max_episode_steps is None else self.max_episode_steps
        final_obs = obs
        if self._kernel_step(u, horizon, rew, term, trunc, obs):
            obs = obs.copy()
            idx = np.flatnonzero(term | trunc)
            if not self._kernel_reset(idx, obs):
                assert self.rngs is not None
                for i in idx:
                    self.state[:, i] = self._initial_state(self.rngs[i])
                self.steps[idx] = 0
                self._on_reset(idx)
                obs[idx] = self._observe(self.state[:, idx], reset=True)
        return obs, rew, term, trunc, final_obs

    def _kernel_step(self, u: np.ndarray, horizon: int, rew: np.ndarray, term: np.ndarray,
                     trunc: np.ndarray, obs: np.ndarray) -> int:
        """Clip ``u``, step, fill reward, flags and obs, count steps; return how many finished."""
        raise NotImplementedError

    def _kernel_reset(self, idx: np.ndarray, obs: np.ndarray) -> bool:
        """Reset the copies ``idx`` and write their obs rows in a kernel; False: not available."""
        return False

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        obs = self._full_obs(state)[:, self._obs_idx]
        if self.obs_noise:
            obs = obs + self.obs_noise * self._noise_rng.standard_normal(obs.shape)
        return obs.astype(np.float32)

    # --- subclass hooks -----------------------------------------------------------------------
    def _initial_bodies(self, rng: np.random.Generator, params: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _physics(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _full_obs(self, state: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class VectorCopyEnv(gym.Env):
    """Copy 0 of a native vector env as a plain ``gymnasium.Env``: the part the rllab single
    envs share (:class:`RllabSingleEnv` here, ``RllabMujocoEnv`` in ``mujoco_vec.py``): the
    render modes, the vector env drawing ``rgb_array`` frames underneath, the ``human`` window,
    :meth:`render` and :meth:`close`. Subclasses call :meth:`_attach` once ``self.venv`` exists
    and may override :meth:`_frame`."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"],
                                          "render_fps": 20}
    venv: Any

    def _check_render_mode(self, name: str, render_mode: str | None) -> str | None:
        """Refuse an unknown mode (one sentence); the vector env renders for either mode."""
        self.render_mode = check_render_mode(name, render_mode, self.metadata["render_modes"])
        return None if render_mode is None else "rgb_array"

    def _attach(self, window_title: str) -> None:
        """Spaces and frame rate from ``self.venv``; a window for ``render_mode='human'``."""
        self.metadata = {**self.metadata, "render_fps": self.venv.metadata["render_fps"]}
        self.observation_space = self.venv.single_observation_space
        self.action_space = self.venv.single_action_space
        self._window = Window(window_title) if self.render_mode == "human" else None

    def _frame(self) -> np.ndarray:
        return self.venv.render_copy(0)

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the current ``(H, W, 3)`` uint8 frame; ``human``: show it."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make the env with "
                            "render_mode='rgb_array' or 'human'")
            return None
        if self.venv.rngs is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        frame = self._frame()
        if self._window is None:
            return frame
        self._window.show(frame, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
        self.venv.close()


class RllabSingleEnv(VectorCopyEnv):
    """One copy of a native rllab task as a plain ``gymnasium.Env`` (the registered entry point).

    Copy 0 of the vector env underneath: ``reset(seed=s)`` replays copy ``i`` of a vector env
    seeded ``s - i`` (noise-free variants), and ``reset()`` after an episode ended continues with
    the state the vector env already reset to, so the draws follow the same stream.
    """

    def __init__(self, vector_cls: type[RllabVectorEnv], render_mode: str | None = None,
                 **kwargs: Any) -> None:
        kwargs.pop("max_episode_steps", None)  # gym.make adds the TimeLimit wrapper itself
        venv_mode = self._check_render_mode(vector_cls.__name__.replace("VectorEnv", "Env"),
                                            render_mode)
        self.venv = vector_cls(num_envs=1, max_episode_steps=None, render_mode=venv_mode,
                               **kwargs)
        self._attach(vector_cls.__name__)
        self._pending: np.ndarray | None = None  # reset obs the vector env already drew
        self._final_frame: np.ndarray | None = None  # the terminal state's picture

    @property
    def physical_params(self) -> dict[str, np.ndarray]:
        return self.venv.physical_params

    @property
    def param_ranges(self) -> dict[str, tuple[float, float]]:
        return self.venv.param_ranges

    @property
    def randomize_params(self) -> bool:
        return self.venv.randomize_params

    @randomize_params.setter
    def randomize_params(self, on: bool) -> None:
        self.venv.randomize_params = bool(on)

    def sample_params(self, rng: np.random.Generator, idx: Any) -> None:
        self.venv.sample_params(rng, idx)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None and self._pending is not None:
            obs = self._pending
        else:
            obs = self.venv.reset_arrays(seed)[0]
            if seed is not None:
                self._np_random = seeding.np_random(seed)[0]
        self._pending = None
        self._final_frame = None
        if self._window is not None:
            self.render()
        return obs, {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.venv.rngs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=np.float32).reshape(1, 1)
        before = None if self.render_mode is None else self.venv.get_state_arrays()
        obs, rew, terminated, _, final_obs = self.venv.step_arrays(a)
        done = bool(terminated[0])
        self._pending = obs[0] if done else None
        if before is not None:
            self._final_frame = self._terminal_frame(before, a) if done else None
            if self._window is not None:
                self.render()
        return final_obs[0], float(rew[0]), done, False, {}

    def _terminal_frame(self, before: tuple[dict[str, np.ndarray], dict[str, Any]],
                        a: np.ndarray) -> np.ndarray:
        """The picture of the state an episode ended in.

        The vector env underneath has already reset the copy in the same step, so the step's
        physics is run again from the state before it (deterministic: the same floats), drawn,
        and the reset state put back.
        """
        venv = self.venv
        after = venv.get_state_arrays()
        venv.set_state_arrays(*before)
        venv._dynamics(a.astype(np.float64).reshape(1))
        frame = venv.render_copy(0)
        venv.set_state_arrays(*after)
        return frame

    def _frame(self) -> np.ndarray:
        return self._final_frame if self._final_frame is not None else self.venv.render_copy(0)
