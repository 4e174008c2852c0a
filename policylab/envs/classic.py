"""Native NumPy-vectorized classic-control tasks, step-for-step identical to Gymnasium 1.4.

Each class steps all ``N`` copies with one set of array operations and reproduces Gymnasium's
single-env arithmetic exactly: the same float32 / float64 mix (NumPy 2's weak Python scalars), the
same libm ``pow`` where the scalar code writes ``x ** 2``, the same RK4 for Acrobot. Copy ``i``
keeps its own ``np.random.Generator`` seeded like ``gymnasium.utils.seeding.np_random(seed + i)``
and draws its initial state from it on every reset, so copy ``i`` replays the Gymnasium env
seeded ``seed + i``. The time limit lives here too (``max_episode_steps``, as Gymnasium
registers it), and finished copies reset in the same step (Gymnasium's ``SAME_STEP`` mode).

They are ``gymnasium.vector.VectorEnv`` subclasses registered as ``policylab/<Task>``
(``gymnasium.make_vec("policylab/Pendulum-v1", 8)`` works); :mod:`policylab.envs.vector` uses the
faster array methods :meth:`NativeVectorEnv.step_arrays` / :meth:`NativeVectorEnv.reset_arrays`.
"""

from __future__ import annotations

import copy
import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from policylab.envs.render import check_render_mode, import_pygame
from policylab.errors import EnvError

F32 = np.float32


def _f32(x: np.ndarray) -> np.ndarray:
    """Round float64 values to the nearest float32 (kept as float64)."""
    return x.astype(F32).astype(np.float64)


def _pow2(x: np.ndarray) -> np.ndarray:
    """``np.float64(v) ** 2`` elementwise: libm ``pow``, which the scalar code calls.

    NumPy's array ``x ** 2`` is ``x * x``, which differs from ``pow(x, 2)`` in the last bit for
    ~0.1% of inputs; Acrobot's chaotic dynamics would amplify that.
    """
    return np.float_power(x, 2.0)


def _clip(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``np.clip`` (same values, NaN propagates) without its ~3 us of Python overhead."""
    return np.minimum(np.maximum(x, lo), hi)


# float32 ``v ** 2`` on a NumPy scalar is libm ``powf``, which is not always correctly rounded.
# An exhaustive check of every float32 in [0, 2] (glibc 2.36) found all its misroundings within a
# relative distance 2**-33.2 of a float32 rounding midpoint. Away from midpoints the correctly
# rounded ``x * x`` is exact, so only the rare near-midpoint inputs (~1.6%) go through powf. In
# the exact float64 square q, the 29 mantissa bits below float32 precision read 2**28 at a
# midpoint; "near" is within 2**22 of that (relative distance >= 2**-31, 4x the observed worst).
_LOW29 = np.int64(2**29 - 1)
_MID29 = np.int64(2**28)
_NEAR = np.int64(2**22)
_F32_TINY = float(np.finfo(np.float32).tiny)  # below it float32 is subnormal: always use powf


def _powf2(x: np.ndarray) -> np.ndarray:
    """``np.float32(v) ** 2`` elementwise for float32 ``x`` (Pendulum's torque cost)."""
    q = x.astype(np.float64)
    q *= q  # exact: a 24-bit mantissa squared fits in 53 bits
    r = q.astype(F32)
    near = np.abs((q.view(np.int64) & _LOW29) - _MID29) <= _NEAR
    near |= (q < _F32_TINY) & (q > 0)
    if near.any():
        for i in np.flatnonzero(near):
            r[i] = x[i] ** 2
    return r


class NativeVectorEnv(gym.vector.VectorEnv):
    """Base class: ``N`` copies of a task, physics in ``self.state`` ``(S, N)`` float64.

    Subclasses define the spaces, ``state_names``, ``_initial_state(rng) -> (S,)``,
    ``_dynamics(actions) -> (reward (N,) float64, terminated (N,) bool)`` (updating
    ``self.state``) and ``_observe(state, reset) -> (k, *obs_shape)`` float32.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.SAME_STEP,
        "render_modes": ["rgb_array"],
        "render_fps": 50,
    }
    state_names: ClassVar[tuple[str, ...]] = ()
    default_max_episode_steps: ClassVar[int | None] = None

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        # only remembered: nothing is drawn (or imported) until render() is called
        if render_mode == "human":
            raise EnvError(
                f"{type(self).__name__} (N copies) draws frames only; pass "
                "render_mode='rgb_array', or watch one copy with "
                "gymnasium.make(env_id, render_mode='human')"
            )
        self.render_mode = check_render_mode(type(self).__name__, render_mode,
                                             self.metadata["render_modes"])
        self.max_episode_steps = (
            self.default_max_episode_steps if max_episode_steps is None else max_episode_steps
        )
        self.rngs: list[np.random.Generator] | None = None  # one per copy, made on first reset
        self._alloc(int(num_envs))

    def _alloc(self, n: int) -> None:
        """Size every per-copy array for ``n`` copies (subclasses add their own)."""
        self.num_envs = n
        self._batched_spaces: dict[str, gym.Space] = {}  # built on first use (see below)
        self.state = np.zeros((len(self.state_names), n))  # (S, N)
        self.steps = np.zeros(n, dtype=np.int64)  # steps into the current episode
        # read-only constants returned by steps that never terminate / have a constant reward
        self._never = np.zeros(n, dtype=bool)
        self._never.flags.writeable = False
        self._minus_one = np.full(n, -1.0)
        self._minus_one.flags.writeable = False

    # Gymnasium's batched spaces, built when first read: batch_space deep-copies the space's
    # generator (~0.25 ms), which population evaluation would pay on every subset()
    @property
    def observation_space(self) -> gym.Space:  # type: ignore[override]
        if "obs" not in self._batched_spaces:
            self._batched_spaces["obs"] = batch_space(self.single_observation_space,
                                                      self.num_envs)
        return self._batched_spaces["obs"]

    @observation_space.setter
    def observation_space(self, space: gym.Space) -> None:
        self._batched_spaces["obs"] = space

    @property
    def action_space(self) -> gym.Space:  # type: ignore[override]
        if "act" not in self._batched_spaces:
            self._batched_spaces["act"] = batch_space(self.single_action_space, self.num_envs)
        return self._batched_spaces["act"]

    @action_space.setter
    def action_space(self, space: gym.Space) -> None:
        self._batched_spaces["act"] = space

    def subset(self, idx: np.ndarray) -> NativeVectorEnv:
        """A new env of the copies ``idx`` in their current state, sharing their generators.

        Stepping it continues those copies' episodes exactly as stepping this env would (their
        generators advance in both); this env is left as it was. Population evaluation uses it
        to stop stepping copies whose episode has already ended.
        """
        if self.rngs is None:
            raise gym.error.ResetNeeded(f"call {type(self).__name__}.reset() before subset()")
        idx = np.asarray(idx, dtype=np.int64)
        extra = self._extra_state()
        new = copy.copy(self)
        new.__dict__.pop("_render_cache", None)  # its own drawing state, made when used
        new._alloc(len(idx))
        new.state = self.state[:, idx].copy()
        new.steps = self.steps[idx].copy()
        new.rngs = [self.rngs[i] for i in idx]
        for k, v in extra.items():
            setattr(new, f"_{k}", np.asarray(v)[idx].copy())
        return new

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_render_cache", None)  # pygame surfaces, GL contexts: remade when drawn
        return state

    # --- rendering (render_mode="rgb_array"; never touched by the step) ----------------------
    def render(self) -> tuple[np.ndarray, ...] | None:
        """One ``(H, W, 3)`` uint8 frame per copy, as Gymnasium's vector envs return them."""
        if self.render_mode is None:
            gym.logger.warn(f"{type(self).__name__}.render() called without a render_mode; "
                            "make the env with render_mode='rgb_array'")
            return None
        if self.rngs is None:
            raise gym.error.ResetNeeded(f"call {type(self).__name__}.reset() before render()")
        return tuple(self.render_copy(i) for i in range(self.num_envs))

    def render_copy(self, i: int) -> np.ndarray:
        """The frame ``(H, W, 3)`` uint8 of copy ``i`` in its current state.

        The classic tasks set the copy's state on Gymnasium's own env of the task and let its
        pygame renderer draw it, so the pictures are Gymnasium's.
        """
        cache = self.__dict__.setdefault("_render_cache", {})
        view = cache.get("gymnasium")
        if view is None:
            import_pygame()  # Gymnasium's renderer needs it: say which extra brings it
            view = cache["gymnasium"] = _gymnasium_view(type(self))
        self._set_view(view, i)
        return view.render()

    def _set_view(self, view: gym.Env, i: int) -> None:
        """Put copy ``i``'s state on Gymnasium's env ``view`` (what its renderer reads)."""
        view.state = self.state[:, i].copy()  # type: ignore[attr-defined]

    def close_extras(self, **kwargs: Any) -> None:
        cache = self.__dict__.pop("_render_cache", None) or {}
        for obj in cache.values():
            close = getattr(obj, "close", None)
            if close is not None:
                close()

    # --- hooks -------------------------------------------------------------------------------
    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        raise NotImplementedError

    def _on_reset(self, idx: np.ndarray) -> None:
        """Extra bookkeeping for the copies ``idx`` that were just reset."""

    def _extra_state(self) -> dict[str, np.ndarray]:
        return {}

    # --- array API (used by policylab.envs.vector) -------------------------------------------
    def reset_arrays(self, seed: int | None = None) -> np.ndarray:
        """Reset every copy; ``seed`` re-seeds copy ``i`` with ``seed + i``. obs (N, *obs_shape)."""
        if seed is not None or self.rngs is None:
            self.rngs = [
                seeding.np_random(None if seed is None else seed + i)[0]
                for i in range(self.num_envs)
            ]
        for i, rng in enumerate(self.rngs):
            self.state[:, i] = self._initial_state(rng)
        self.steps[:] = 0
        idx = np.arange(self.num_envs)
        self._on_reset(idx)
        return self._observe(self.state, reset=True)

    def step_arrays(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step all copies; finished copies reset at once.

        Returns ``(obs, rew, terminated, truncated, final_obs)``: obs and final_obs
        ``(N, *obs_shape)`` float32 (the same array where no copy finished), rew ``(N,)`` float64.
        ``truncated`` is Gymnasium's ``TimeLimit`` flag (it can be True with ``terminated``).
        """
        rew, terminated = self._dynamics(actions)
        self.steps += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self.steps >= self.max_episode_steps
        obs = self._observe(self.state, reset=False)
        done = terminated | truncated
        final_obs = obs
        if done.any():  # rare path: per-copy draws from each copy's own generator
            assert self.rngs is not None
            obs = obs.copy()
            idx = np.flatnonzero(done)
            for i in idx:
                self.state[:, i] = self._initial_state(self.rngs[i])
            self.steps[idx] = 0
            self._on_reset(idx)
            obs[idx] = self._observe(self.state[:, idx], reset=True)
        return obs, rew, terminated, truncated, final_obs

    def get_state_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Exact state: arrays (physics, step counters) and JSON-able generator states."""
        arrays = {"state": self.state.copy(), "steps": self.steps.copy(), **self._extra_state()}
        rngs = None if self.rngs is None else [r.bit_generator.state for r in self.rngs]
        return arrays, {"rng_states": rngs}

    def set_state_arrays(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore what :meth:`get_state_arrays` returned."""
        self.state = np.array(arrays["state"], dtype=np.float64).reshape(self.state.shape)
        self.steps = np.array(arrays["steps"], dtype=np.int64).reshape(self.num_envs)
        for k, v in arrays.items():
            if k not in ("state", "steps"):
                setattr(self, f"_{k}", np.array(v).reshape(self.num_envs))
        if meta.get("rng_states") is None:
            self.rngs = None
        else:
            self.rngs = []
            for st in meta["rng_states"]:
                rng = seeding.np_random(0)[0]
                rng.bit_generator.state = st
                self.rngs.append(rng)

    # --- Gymnasium VectorEnv API -------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if options:
            raise gym.error.Error(f"{type(self).__name__}.reset takes no options")
        return self.reset_arrays(seed), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self.rngs is None:
            raise gym.error.ResetNeeded(f"call {type(self).__name__}.reset() before step()")
        obs, rew, terminated, truncated, final_obs = self.step_arrays(np.asarray(actions))
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(terminated | truncated):  # Gymnasium's SAME_STEP info layout
            infos = self._add_info(infos, {"final_obs": final_obs[i], "final_info": {}}, i)
        # copies: step_arrays may return shared read-only constants
        return obs, np.array(rew), np.array(terminated), truncated, infos


class CartPoleVectorEnv(NativeVectorEnv):
    """CartPole-v1 (push left / right, +1 per step, Barto et al. 1983); truncates at 500 steps.

    Euler integration in float64 as in Gymnasium's ``CartPoleEnv``, one copy per column.
    ``sutton_barto_reward`` gives 0 per step and -1 on failure instead.
    """

    metadata: ClassVar[dict[str, Any]] = {**NativeVectorEnv.metadata, "render_fps": 50}
    state_names = ("x", "x_dot", "theta", "theta_dot")
    default_max_episode_steps = 500

    gravity = 9.8
    masscart = 1.0
    masspole = 0.1
    total_mass = masspole + masscart
    length = 0.5  # half the pole's length
    polemass_length = masspole * length
    force_mag = 10.0
    tau = 0.02  # seconds per step
    theta_threshold_radians = 12 * 2 * math.pi / 360
    x_threshold = 2.4

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        sutton_barto_reward: bool = False,
    ) -> None:
        self.sutton_barto_reward = bool(sutton_barto_reward)
        high = np.array(
            [self.x_threshold * 2, np.inf, self.theta_threshold_radians * 2, np.inf],
            dtype=np.float32,
        )
        self.single_observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.single_action_space = spaces.Discrete(2)
        super().__init__(num_envs, max_episode_steps, render_mode)

    def _alloc(self, n: int) -> None:
        super()._alloc(n)
        self._ones = np.ones(n)
        self._ones.flags.writeable = False
        self._deriv = np.empty((4, n))  # (4, N) scratch for the Euler step

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low=-0.05, high=0.05, size=(4,))

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, x_dot, theta, theta_dot = self.state
        force = np.where(np.asarray(actions).reshape(self.num_envs) == 1,
                         self.force_mag, -self.force_mag)
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        # the scalar code's expressions, operation for operation
        temp = (force + self.polemass_length * np.square(theta_dot) * sintheta) / self.total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * np.square(costheta) / self.total_mass)
        )
        xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass
        # Euler: x += τ ẋ, ẋ += τ ẍ, θ += τ θ̇, θ̇ += τ θ̈ (one array op for the four rows)
        d = self._deriv
        d[0], d[1], d[2], d[3] = x_dot, xacc, theta_dot, thetaacc
        d *= self.tau
        self.state += d
        x, theta = self.state[0], self.state[2]
        terminated = (np.abs(x) > self.x_threshold) | (np.abs(theta) > self.theta_threshold_radians)
        if self.sutton_barto_reward:
            return np.where(terminated, -1.0, 0.0), terminated
        return self._ones, terminated

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        return state.T.astype(np.float32)


class PendulumVectorEnv(NativeVectorEnv):
    """Pendulum-v1 (swing-up, torque in [-2, 2]); truncates at 200 steps."""

    metadata: ClassVar[dict[str, Any]] = {**NativeVectorEnv.metadata, "render_fps": 30}
    state_names = ("theta", "theta_dot")
    default_max_episode_steps = 200

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        g: float = 10.0,
    ) -> None:
        self.max_speed = 8
        self.max_torque = 2.0
        self.dt = 0.05
        self.g = g
        self.m = 1.0
        self.l = 1.0
        high = np.array([1.0, 1.0, self.max_speed], dtype=np.float32)
        self.single_observation_space = spaces.Box(low=-high, high=high, dtype=np.float32)
        self.single_action_space = spaces.Box(
            low=-self.max_torque, high=self.max_torque, shape=(1,), dtype=np.float32
        )
        super().__init__(num_envs, max_episode_steps, render_mode)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        high = np.array([np.pi, 1.0])
        return rng.uniform(low=-high, high=high)

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        th, thdot = self.state
        g, m, l, dt = self.g, self.m, self.l, self.dt
        u = _clip(np.asarray(actions, dtype=np.float32).reshape(self.num_envs), -2.0, 2.0)
        # u is float32, so 0.001 * u**2 and 3.0 * u are float32 products, as in the scalar code
        costs = _pow2(_angle_normalize(th)) + 0.1 * _pow2(thdot) + 0.001 * _powf2(u)
        newthdot = thdot + (3 * g / (2 * l) * np.sin(th) + 3.0 / (m * l**2) * u) * dt
        newthdot = _clip(newthdot, -self.max_speed, self.max_speed)
        newth = th + newthdot * dt
        self.state[0] = newth
        self.state[1] = newthdot
        return -costs, self._never

    def _set_view(self, view: gym.Env, i: int) -> None:
        super()._set_view(view, i)
        view.last_u = None  # type: ignore[attr-defined]  (the torque arrow: not kept here)

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        th, thdot = state
        obs = np.empty((th.shape[0], 3), dtype=np.float32)
        obs[:, 0] = np.cos(th)
        obs[:, 1] = np.sin(th)
        obs[:, 2] = thdot
        return obs


def _angle_normalize(x: np.ndarray) -> np.ndarray:
    return ((x + np.pi) % (2 * np.pi)) - np.pi


class MountainCarVectorEnv(NativeVectorEnv):
    """MountainCar-v0 (3 discrete pushes, -1 per step); truncates at 200 steps."""

    metadata: ClassVar[dict[str, Any]] = {**NativeVectorEnv.metadata, "render_fps": 30}
    state_names = ("position", "velocity")
    default_max_episode_steps = 200

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        goal_velocity: float = 0,
    ) -> None:
        self.min_position = -1.2
        self.max_position = 0.6
        self.max_speed = 0.07
        self.goal_position = 0.5
        self.goal_velocity = goal_velocity
        self.force = 0.001
        self.gravity = 0.0025
        low = np.array([self.min_position, -self.max_speed], dtype=np.float32)
        high = np.array([self.max_position, self.max_speed], dtype=np.float32)
        self.single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self.single_action_space = spaces.Discrete(3)
        super().__init__(num_envs, max_episode_steps, render_mode)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(low=-0.6, high=-0.4), 0])

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        position, velocity = self.state  # float64 throughout, as in the scalar code
        a = np.asarray(actions).reshape(self.num_envs)
        velocity = velocity + ((a - 1) * self.force + np.cos(3 * position) * (-self.gravity))
        velocity = _clip(velocity, -self.max_speed, self.max_speed)
        position = _clip(position + velocity, self.min_position, self.max_position)
        velocity[(position == self.min_position) & (velocity < 0)] = 0.0
        terminated = (position >= self.goal_position) & (velocity >= self.goal_velocity)
        self.state[0] = position
        self.state[1] = velocity
        return self._minus_one, terminated

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        return state.T.astype(np.float32)


class MountainCarContinuousVectorEnv(NativeVectorEnv):
    """MountainCarContinuous-v0 (force in [-1, 1], +100 at the goal); truncates at 999 steps.

    Gymnasium keeps this state in float64 for the first step after a reset and in float32
    afterwards, and switches between float32 and float64 arithmetic depending on whether the
    force or the velocity was clipped; ``_fresh`` (N,) marks the float64 step and each branch
    below rounds where the scalar code computes in float32.
    """

    metadata: ClassVar[dict[str, Any]] = {**NativeVectorEnv.metadata, "render_fps": 30}
    state_names = ("position", "velocity")
    default_max_episode_steps = 999

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        goal_velocity: float = 0,
    ) -> None:
        self.min_action = -1.0
        self.max_action = 1.0
        self.min_position = -1.2
        self.max_position = 0.6
        self.max_speed = 0.07
        self.goal_position = 0.45
        self.goal_velocity = goal_velocity
        self.power = 0.0015
        low = np.array([self.min_position, -self.max_speed], dtype=np.float32)
        high = np.array([self.max_position, self.max_speed], dtype=np.float32)
        self.single_observation_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self.single_action_space = spaces.Box(
            low=self.min_action, high=self.max_action, shape=(1,), dtype=np.float32
        )
        super().__init__(num_envs, max_episode_steps, render_mode)

    def _alloc(self, n: int) -> None:
        super()._alloc(n)
        self._fresh = np.ones(n, dtype=bool)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(low=-0.6, high=-0.4), 0])

    def _on_reset(self, idx: np.ndarray) -> None:
        self._fresh[idx] = True

    def _extra_state(self) -> dict[str, np.ndarray]:
        return {"fresh": self._fresh.copy()}

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        position, velocity = self.state
        fresh = self._fresh
        a = np.asarray(actions, dtype=np.float32).reshape(self.num_envs)
        a64 = a.astype(np.float64)
        # force = min(max(a, -1.0), 1.0): a Python float where clipped, else the float32 action
        clip_lo, clip_hi = a < self.min_action, a > self.max_action
        clipped = clip_lo | clip_hi
        x3 = 3 * position
        x3 = np.where(fresh, x3, _f32(x3))  # 3 * float32 position is a float32 product
        c = 0.0025 * np.cos(x3)
        term32 = (a * self.power) - c.astype(F32)  # float32 force: float32 arithmetic
        force = np.where(clip_lo, self.min_action, self.max_action)
        term = np.where(clipped, force * self.power - c, term32.astype(np.float64))
        v = np.where(fresh, velocity + term, _f32(velocity + _f32(term)))
        # comparisons against Python floats happen in float32 once the state is float32
        vmax = np.where(fresh, self.max_speed, float(F32(self.max_speed)))
        v_py = (v > vmax) | (v < -vmax)  # velocity replaced by a Python float
        v = np.where(v > vmax, self.max_speed, v)
        v = np.where(v < -vmax, -self.max_speed, v)
        p = np.where(fresh, position + v, _f32(position + _f32(v)))
        pmax = np.where(fresh, self.max_position, float(F32(self.max_position)))
        pmin = np.where(fresh, self.min_position, float(F32(self.min_position)))
        p = np.where(p > pmax, self.max_position, p)
        p = np.where(p < pmin, self.min_position, p)
        at_wall = np.where(fresh, p == self.min_position, _f32(p) == pmin) & (v < 0)
        v = np.where(at_wall, 0.0, v)
        v_py |= at_wall
        gv = self.goal_velocity
        gv_f32 = float(F32(gv))
        at_goal = np.where(fresh, p >= self.goal_position, _f32(p) >= F32(self.goal_position))
        fast = np.where(fresh | v_py, v >= gv, v >= gv_f32)
        terminated = at_goal & fast
        reward = np.where(terminated, 100.0, 0.0) - (a64 * a64) * 0.1
        self.state[0] = _f32(p)
        self.state[1] = _f32(v)
        self._fresh[:] = False
        return reward, terminated

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        return state.T.astype(np.float32)


class AcrobotVectorEnv(NativeVectorEnv):
    """Acrobot-v1 (book dynamics, RK4, dt=0.2, -1 per step); truncates at 500 steps."""

    metadata: ClassVar[dict[str, Any]] = {**NativeVectorEnv.metadata, "render_fps": 15}
    state_names = ("theta1", "theta2", "dtheta1", "dtheta2")
    default_max_episode_steps = 500

    dt = 0.2
    LINK_LENGTH_1 = 1.0
    LINK_LENGTH_2 = 1.0
    LINK_MASS_1 = 1.0
    LINK_MASS_2 = 1.0
    LINK_COM_POS_1 = 0.5
    LINK_COM_POS_2 = 0.5
    LINK_MOI = 1.0
    MAX_VEL_1 = 4 * np.pi
    MAX_VEL_2 = 9 * np.pi
    AVAIL_TORQUE = np.array([-1.0, 0.0, +1])
    torque_noise_max = 0.0
    book_or_nips = "book"

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        high = np.array([1.0, 1.0, 1.0, 1.0, self.MAX_VEL_1, self.MAX_VEL_2], dtype=np.float32)
        self.single_observation_space = spaces.Box(low=-high, high=high, dtype=np.float32)
        self.single_action_space = spaces.Discrete(3)
        super().__init__(num_envs, max_episode_steps, render_mode)

    def _initial_state(self, rng: np.random.Generator) -> np.ndarray:
        # float32 like Gymnasium; the first step promotes it to float64 exactly
        return rng.uniform(low=-0.1, high=0.1, size=(4,)).astype(np.float32)

    def _dynamics(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.asarray(actions).reshape(self.num_envs)
        torque = self.AVAIL_TORQUE[a]
        if self.torque_noise_max > 0:  # off by default; per-copy draws as in Gymnasium
            assert self.rngs is not None
            torque = torque.copy()
            for i, rng in enumerate(self.rngs):
                torque[i] += rng.uniform(-self.torque_noise_max, self.torque_noise_max)
        ns = self._rk4(self.state, torque)
        ns[0] = _wrap(ns[0], -np.pi, np.pi)
        ns[1] = _wrap(ns[1], -np.pi, np.pi)
        ns[2] = _clip(ns[2], -self.MAX_VEL_1, self.MAX_VEL_1)
        ns[3] = _clip(ns[3], -self.MAX_VEL_2, self.MAX_VEL_2)
        self.state = ns
        terminated = -np.cos(ns[0]) - np.cos(ns[1] + ns[0]) > 1.0
        return np.where(terminated, 0.0, -1.0), terminated

    def _rk4(self, y0: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """One RK4 step of length dt over (4, N) states (Gymnasium's ``rk4`` with t=[0, dt]).

        The torque is the constant fifth component of Gymnasium's augmented state; its
        derivative is 0, so it is passed unchanged to each stage.
        """
        dt = self.dt - 0
        dt2 = dt / 2.0
        k1 = self._dsdt(y0, torque)
        k2 = self._dsdt(y0 + dt2 * k1, torque)
        k3 = self._dsdt(y0 + dt2 * k2, torque)
        k4 = self._dsdt(y0 + dt * k3, torque)
        return y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    def _dsdt(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        # Same expressions, in the same order, as Gymnasium's AcrobotEnv._dsdt
        m1 = self.LINK_MASS_1
        m2 = self.LINK_MASS_2
        l1 = self.LINK_LENGTH_1
        lc1 = self.LINK_COM_POS_1
        lc2 = self.LINK_COM_POS_2
        I1 = self.LINK_MOI
        I2 = self.LINK_MOI
        g = 9.8
        pi = np.pi
        cos, sin = np.cos, np.sin
        theta1, theta2, dtheta1, dtheta2 = s
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos(theta2)) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos(theta2)) + I2
        phi2 = m2 * lc2 * g * cos(theta1 + theta2 - pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * _pow2(dtheta2) * sin(theta2)
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin(theta2)
            + (m1 * lc1 + m2 * l1) * g * cos(theta1 - pi / 2)
            + phi2
        )
        if self.book_or_nips == "nips":
            ddtheta2 = (a + d2 / d1 * phi1 - phi2) / (m2 * lc2**2 + I2 - _pow2(d2) / d1)
        else:
            ddtheta2 = (
                a + d2 / d1 * phi1 - m2 * l1 * lc2 * _pow2(dtheta1) * sin(theta2) - phi2
            ) / (m2 * lc2**2 + I2 - _pow2(d2) / d1)
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return np.stack((dtheta1, dtheta2, ddtheta1, ddtheta2))

    def _observe(self, state: np.ndarray, reset: bool) -> np.ndarray:
        # After a reset Gymnasium's state is float32, so cos/sin run in float32 there
        s = state.astype(np.float32) if reset else state
        obs = np.empty((s.shape[1], 6), dtype=np.float32)
        obs[:, 0] = np.cos(s[0])
        obs[:, 1] = np.sin(s[0])
        obs[:, 2] = np.cos(s[1])
        obs[:, 3] = np.sin(s[1])
        obs[:, 4] = s[2]
        obs[:, 5] = s[3]
        return obs


def _wrap(x: np.ndarray, m: float, M: float) -> np.ndarray:
    """Gymnasium's ``wrap``: repeated subtraction / addition of ``M - m`` (not a modulo)."""
    diff = M - m
    while True:
        over = x > M
        if not over.any():
            break
        x = np.where(over, x - diff, x)
    while True:
        under = x < m
        if not under.any():
            break
        x = np.where(under, x + diff, x)
    return x


# id -> (vector class, Gymnasium's single-env entry point, max_episode_steps as Gymnasium registers)
NATIVE_ENVS: dict[str, tuple[type[NativeVectorEnv], str, int]] = {
    "CartPole-v1": (
        CartPoleVectorEnv,
        "gymnasium.envs.classic_control.cartpole:CartPoleEnv",
        500,
    ),
    "CartPole-v0": (
        CartPoleVectorEnv,
        "gymnasium.envs.classic_control.cartpole:CartPoleEnv",
        200,
    ),
    "Pendulum-v1": (
        PendulumVectorEnv,
        "gymnasium.envs.classic_control.pendulum:PendulumEnv",
        200,
    ),
    "MountainCar-v0": (
        MountainCarVectorEnv,
        "gymnasium.envs.classic_control.mountain_car:MountainCarEnv",
        200,
    ),
    "MountainCarContinuous-v0": (
        MountainCarContinuousVectorEnv,
        "gymnasium.envs.classic_control.continuous_mountain_car:Continuous_MountainCarEnv",
        999,
    ),
    "Acrobot-v1": (
        AcrobotVectorEnv,
        "gymnasium.envs.classic_control.acrobot:AcrobotEnv",
        500,
    ),
}
NAMESPACE = "policylab"


def register_native_envs() -> None:
    """Register ``policylab/<id>`` for every native task; safe to call more than once."""
    for name, (cls, entry_point, max_steps) in NATIVE_ENVS.items():
        env_id = f"{NAMESPACE}/{name}"
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=entry_point,
            vector_entry_point=f"{__name__}:{cls.__name__}",
            max_episode_steps=max_steps,
        )


def _gymnasium_view(cls: type[NativeVectorEnv]) -> gym.Env:
    """Gymnasium's single env of the task ``cls`` steps, made to draw (``rgb_array``)."""
    from gymnasium.envs.registration import load_env_creator

    for klass in cls.__mro__:
        entry = next((ep for c, ep, _ in NATIVE_ENVS.values() if c is klass), None)
        if entry is not None:
            return load_env_creator(entry)(render_mode="rgb_array")
    raise NotImplementedError(f"{cls.__name__} has no frame to draw; implement render_copy")


def native_class(env_id: str) -> type[NativeVectorEnv] | None:
    """The native class for ``"Pendulum-v1"`` or ``"policylab/Pendulum-v1"``, else None."""
    name = env_id.removeprefix(f"{NAMESPACE}/")
    entry = NATIVE_ENVS.get(name)
    return None if entry is None else entry[0]
