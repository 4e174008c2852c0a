"""N copies of a MuJoCo model stepped in one tight loop: the engine under the rllab MuJoCo tasks.

A :class:`MujocoVectorEnv` shares one ``mujoco.MjModel`` between ``N`` ``mujoco.MjData``. One
step runs, per copy, ``ctrl ← action``, ``mj_step`` × frame skip (the first one without the
position and velocity stages the previous step already computed for this state: see
:meth:`MujocoVectorEnv._substep`), then the post-step computation that rllab's
``forward_dynamics`` ends with (``model.forward()``): the full ``mj_forward`` (plus
``mj_rnePostConstraint`` where the task reads ``cfrc_ext``), or ``mj_step1`` — positions,
centre of mass frames, velocities: the stages ``mj_forward`` starts with, so the numbers are the
same — where the task reads nothing that depends on the controls (the next step's ``mj_step2``
reuses them), and ``mj_subtreeVel`` where it reads ``subtree_linvel``. What a task reads
(``fields``) is then copied into ``(N, ...)`` buffers — through read-out sensors named
``policylab:<field>`` where the model has them (one copy of ``sensordata``), through one
``mj_getState`` for qpos and qvel otherwise — and the observation, reward and termination are
computed for all copies at once in NumPy. None of the post-step work changes the dynamics
(tested bit for bit against plain ``mj_step``).

The agent acts in ``[-1, 1]`` (rllab's ``normalize()``): ``ctrl = lo + (a + 1)/2 (hi - lo)``,
clipped to the actuator's ``ctrlrange``. Copy ``i`` owns a generator seeded like
``gymnasium.utils.seeding.np_random(seed + i)``; finished copies reset in the same step
(``SAME_STEP``). ``get_state_arrays`` saves MuJoCo's ``mjSTATE_INTEGRATION`` (qpos, qvel, act,
time, warm start, controls, ...) of every copy with the step counters, generator states and the
task's extras, so a restored env continues bit for bit. MuJoCo's automatic reset on a diverging
simulation is switched off, so a NaN or infinite state raises
:class:`~policylab.errors.EnvError` instead of silently restarting the copy.

``mujoco`` is imported only when an env is built (:func:`import_mujoco`).
"""

from __future__ import annotations

import copy
import importlib.util
import os
import re
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from policylab.envs.classic import NativeVectorEnv
from policylab.envs.render import mujoco_renderer, pick_gl_backend
from policylab.envs.rllab.base import VectorCopyEnv
from policylab.errors import EnvError


def import_mujoco() -> Any:
    """The ``mujoco`` module, or an :class:`EnvError` saying how to install it."""
    pick_gl_backend()  # MuJoCo fixes its OpenGL backend on import: EGL / OSMesa headless
    try:
        import mujoco
    except ImportError as e:
        raise EnvError(
            "the rllab MuJoCo tasks need the mujoco package, which is not installed; install it "
            "with pip install policylab[mujoco]"
        ) from e
    return mujoco


def gymnasium_asset(name: str) -> str:
    """Path of one of the MuJoCo XML models Gymnasium ships (``gymnasium/envs/mujoco/assets``)."""
    spec = importlib.util.find_spec("gymnasium")
    assert spec is not None and spec.origin is not None
    path = os.path.join(os.path.dirname(spec.origin), "envs", "mujoco", "assets", name)
    if not os.path.exists(path):
        raise EnvError(
            f"Gymnasium's MuJoCo model {name!r} was not found at {path}; install a Gymnasium "
            "release that ships it (pip install 'gymnasium[mujoco]>=1.0')"
        )
    return path


def load_model(name: str, edit_spec: Any = None) -> Any:
    """Compile one of Gymnasium's models, after ``edit_spec(spec)`` when given (a callable
    that adds to the ``mujoco.MjSpec``: walls, maze blocks, contact pairs).

    ``settotalmass`` (half_cheetah.xml) is deprecated in MuJoCo 3.3+, which warns and writes
    ``MUJOCO_LOG.TXT`` into the working directory on every load; it is applied after compiling
    instead (``mj_setTotalmass`` + ``mj_setConst``, the replacement the warning names — the
    masses and inertias come out identical).
    """
    mujoco = import_mujoco()
    path = gymnasium_asset(name)
    with open(path) as fh:
        text = fh.read()
    total = re.search(r'settotalmass\s*=\s*"([^"]+)"', text)
    if total is None and edit_spec is None:
        return mujoco.MjModel.from_xml_path(path)
    if total is not None:
        text = text.replace(total.group(0), "")
    if edit_spec is None:
        m = mujoco.MjModel.from_xml_string(text)
    else:
        spec = mujoco.MjSpec.from_string(text)
        edit_spec(spec)
        m = spec.compile()
    if total is not None:
        mujoco.mj_setTotalmass(m, float(total.group(1)))
        mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def set_motors(model: Any, ctrlrange: Any, gear: float = 1.0) -> None:
    """Give every motor rllab's ``ctrlrange`` (``(nu, 2)`` or ``(2,)``) and gear."""
    model.actuator_ctrlrange[:] = np.broadcast_to(np.asarray(ctrlrange, float), (model.nu, 2))
    model.actuator_gear[:, 0] = gear
    model.actuator_ctrllimited[:] = 1


class _Rows(dict):  # type: ignore[type-arg]
    """The rows ``idx`` of every field of ``f``, each indexed when first read."""

    def __init__(self, f: dict[str, np.ndarray], idx: np.ndarray) -> None:
        super().__init__()
        self.src, self.idx = f, idx

    def __missing__(self, key: str) -> np.ndarray:
        value = self[key] = self.src[key][self.idx]
        return value


class MujocoVectorEnv(NativeVectorEnv):
    """Base class: ``N`` copies of one MuJoCo model, rllab's step, same-step autoreset.

    Subclasses set ``frame_skip``, ``fields`` (``MjData`` attributes read after a step),
    ``full_forward`` / ``rne_post`` (what the post-step computation must include) and define
    ``build_model()``, ``_initial_qpos_qvel(rng)``, ``_observe_fields(f, idx)`` and
    ``_reward_done(f, ctrl)``; ``f`` maps each field to its ``(N, ...)`` buffer.
    """

    frame_skip: ClassVar[int] = 1
    default_max_episode_steps: ClassVar[int | None] = 500
    fields: ClassVar[tuple[str, ...]] = ("qpos", "qvel")
    full_forward: ClassVar[bool] = True  # constraint forces (qfrc_constraint, cfrc_ext) read
    rne_post: ClassVar[bool] = False  # cfrc_ext read (mj_rnePostConstraint)
    subtree_vel: ClassVar[bool] = False  # subtree_linvel read (mj_subtreeVel)
    obs_dim: ClassVar[int] = 0
    _models: ClassVar[dict[type, Any]] = {}
    # rendering: frame size (Gymnasium's MuJoCo default) and camera; "track" follows
    # ``camera_body`` from the side (azimuth 90: looking along +y), "fixed" looks at ``lookat``
    frame_size: ClassVar[tuple[int, int]] = (480, 480)  # (height, width)
    camera: ClassVar[dict[str, Any]] = {"type": "track", "body": "torso", "distance": 4.0,
                                        "elevation": -20.0, "azimuth": 90.0}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        autoreset: bool = True,
    ) -> None:
        self.mujoco = import_mujoco()
        self.model = self.shared_model()
        self.autoreset = bool(autoreset)
        self.ctrl_low = self.model.actuator_ctrlrange[:, 0].copy()  # (nu,)
        self.ctrl_high = self.model.actuator_ctrlrange[:, 1].copy()
        self.ctrl_half = (self.ctrl_high - self.ctrl_low) * 0.5  # rllab's ``scaling``
        nu = self.model.nu
        self.single_action_space = spaces.Box(-1.0, 1.0, (nu,), np.float32)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float64)
        self._euler = int(self.mujoco.mjtIntegrator.mjINT_EULER)
        self._skip_vel = int(self.mujoco.mjtStage.mjSTAGE_VEL)
        if int(self.model.opt.integrator) not in (
            self._euler,
            int(self.mujoco.mjtIntegrator.mjINT_RK4),
        ):
            raise EnvError(f"{type(self).__name__} steps Euler or RK4 models only")
        self._state_sig = self.mujoco.mjtState.mjSTATE_INTEGRATION
        self._nstate = self.mujoco.mj_stateSize(self.model, self._state_sig)
        fresh = self.mujoco.MjData(self.model)  # what mj_resetData leaves
        self._reset_template = np.empty(self._nstate)
        self.mujoco.mj_getState(self.model, fresh, self._reset_template, self._state_sig)
        nq, nv = self.model.nq, self.model.nv  # INTEGRATION starts with time, qpos, qvel
        self._qpos_slice, self._qvel_slice = slice(1, 1 + nq), slice(1 + nq, 1 + nq + nv)
        self._noise_scale = np.concatenate([np.full(nq, 0.01), np.full(nv, 0.1)])
        self.setup()
        super().__init__(num_envs, max_episode_steps, render_mode)
        # one env step is frame_skip MuJoCo steps
        fps = 1.0 / (float(self.model.opt.timestep) * self.frame_skip)
        self.metadata = {**self.metadata, "render_fps": fps}

    # --- model ------------------------------------------------------------------------------
    @classmethod
    def build_model(cls) -> Any:
        """The task's ``MjModel`` (loaded from Gymnasium's XML and edited)."""
        raise NotImplementedError

    @classmethod
    def shared_model(cls) -> Any:
        """One compiled model per class, shared by every env of it (read-only by convention)."""
        if cls not in MujocoVectorEnv._models:
            m = cls.build_model()
            mujoco = import_mujoco()
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
            MujocoVectorEnv._models[cls] = m
        return MujocoVectorEnv._models[cls]

    def setup(self) -> None:
        """Per-env constants derived from the model (body ids, weights); after the model."""

    # --- hooks -------------------------------------------------------------------------------
    def _initial_qpos_qvel(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """rllab's ``reset_mujoco``: qpos0 + N(0, 0.01²), qvel N(0, 0.1²) (in that order).

        One draw of nq + nv standard normals: the same numbers as rllab's two calls.
        """
        nq, nv = self.model.nq, self.model.nv
        x = rng.standard_normal(nq + nv)
        x *= self._noise_scale
        x[:nq] += self.init_qpos
        return x[:nq], x[nq:]

    @property
    def init_qpos(self) -> np.ndarray:
        return self.model.qpos0

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        """Observations ``(len(idx), obs_dim)`` of the copies ``idx`` from their fields ``f``."""
        raise NotImplementedError

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    # --- per-copy storage -------------------------------------------------------------------
    def _alloc(self, n: int) -> None:
        super()._alloc(n)
        mj, m = self.mujoco, self.model
        self.models = [m] * n  # per copy: one shared model unless a task re-draws its physics
        self.datas = [mj.MjData(m) for _ in range(n)]
        for d in self.datas:
            mj.mj_forward(m, d)
        self._bind(n)

    def _rebind_copy(self, i: int, model: Any) -> None:
        """Give copy ``i`` its own model (and a fresh ``MjData`` for it)."""
        self.models[i] = model
        self.datas[i] = d = self.mujoco.MjData(model)
        self._views[i] = [self._field_view(d, k) for k in self._names]
        self._ctrl_views[i] = d.ctrl
        self._loop[i] = self._loop_entry(i)

    def _loop_entry(self, i: int) -> tuple[Any, ...]:
        d = self.datas[i]
        # the copy's ctrl row and (buffer row, field view) pairs made once: ``row[...] = view``
        # on ready views is the cheapest per-copy copy (half of ``buf[i] = view``'s cost)
        pairs = [(b[i, ...], v) for b, v in zip(self._bufs, self._views[i], strict=True)]
        return (self.models[i], d, d.ctrl, self._ctrl[i], self._qpv_rows[i], pairs)

    def _field_view(self, d: Any, name: str) -> np.ndarray:
        """The part of ``d.<name>`` the task reads (subclasses narrow it to one body's row)."""
        return getattr(d, name)

    def _sensed(self) -> dict[str, slice]:
        """Fields the model's sensors deliver: sensors named ``policylab:<field>[:<k>]`` (one
        contiguous run per field) give ``f[<field>]`` as columns of ``f["sensordata"]``."""
        m, out = self.model, {}
        for i in range(m.nsensor):
            parts = m.sensor(i).name.split(":")
            if parts[0] != "policylab":
                continue
            lo, hi = int(m.sensor_adr[i]), int(m.sensor_adr[i] + m.sensor_dim[i])
            prev = out.get(parts[1])
            if prev is not None and prev.stop != lo:
                raise EnvError(f"sensors for {parts[1]!r} must be contiguous in {type(self)}")
            out[parts[1]] = slice(lo if prev is None else prev.start, hi)
        return out

    def _bind(self, n: int) -> None:
        """(Re)build the per-copy views and the ``(N, ...)`` field buffers.

        Fields the model's sensors deliver (:meth:`_sensed`) are column views of one
        ``(N, nsensordata)`` copy; qpos and qvel otherwise come out of one ``mj_getState`` call
        per copy into ``(N, nq + nv)`` (``f["qpos"]``, ``f["qvel"]`` are column views of it);
        the other fields are copied one by one.
        """
        m, d0 = self.model, self.datas[0]
        sensed = self._sensed()
        self._qpv = np.zeros((n, m.nq + m.nv))
        self._qpv_rows: list[Any] = list(self._qpv)
        self._qpv_sig = int(self.mujoco.mjtState.mjSTATE_QPOS | self.mujoco.mjtState.mjSTATE_QVEL)
        names = [k for k in self.fields if k not in ("qpos", "qvel") and k not in sensed]
        if sensed:
            names.append("sensordata")
        self.f = {k: np.zeros((n, *self._field_view(d0, k).shape)) for k in names}
        self.f["qpos"], self.f["qvel"] = self._qpv[:, : m.nq], self._qpv[:, m.nq :]
        for k, cols in sensed.items():
            self.f[k] = self.f["sensordata"][:, cols]
        if "qpos" in sensed and "qvel" in sensed:
            self._qpv_rows = [None] * n  # no mj_getState call: the sensors carry them
        self._bufs = [self.f[k] for k in names]
        self._names = names
        self._fns = self._step_fns()
        self._views = [[self._field_view(d, k) for k in names] for d in self.datas]
        self._ctrl_views = [d.ctrl for d in self.datas]
        self._ctrl = np.zeros((n, self.model.nu))
        self._loop = [self._loop_entry(i) for i in range(n)]
        self._all = np.arange(n)

    def _substep(self, m: Any, d: Any) -> None:
        """The first ``mj_step`` of a step, reusing the position and velocity stages that the
        previous post-step computation (or the reset's ``mj_forward``) left for this state.

        Euler: ``mj_step2``; RK4: ``mj_forwardSkip(mjSTAGE_VEL)``, ``mj_checkAcc``,
        ``mj_RungeKutta(4)`` — what ``mj_step`` runs minus the stages already computed (tested
        bit for bit against plain ``mj_step``). The controls only enter after those stages.
        """
        mj = self.mujoco
        if m.opt.integrator == self._euler:
            mj.mj_step2(m, d)
        else:
            mj.mj_forwardSkip(m, d, self._skip_vel, 0)
            mj.mj_checkAcc(m, d)
            mj.mj_RungeKutta(m, d, 4)

    def _step_fns(self) -> tuple[Any, tuple[Any, ...]]:
        """(first substep, post-step MuJoCo calls in order), fixed per env (see :meth:`_bind`)."""
        mj = self.mujoco
        first = mj.mj_step2 if int(self.model.opt.integrator) == self._euler else self._substep
        if self.full_forward:
            fns = [mj.mj_forward] + ([mj.mj_rnePostConstraint] if self.rne_post else [])
        else:  # positions, COM frames, velocities (mj_step1: the next step reuses them)
            fns = [mj.mj_step1]
        vel = self.subtree_vel and "subtree_linvel" not in self._sensed()
        return first, tuple(fns + ([mj.mj_subtreeVel] if vel else []))

    def _gather(self, i: int) -> None:
        if self._qpv_rows[i] is not None:
            self.mujoco.mj_getState(self.models[i], self.datas[i], self._qpv_rows[i], self._qpv_sig)
        for b, v in zip(self._bufs, self._views[i]):
            b[i] = v

    def _reset_copy(self, i: int) -> None:
        assert self.rngs is not None
        self._new_physics(i)
        mj, m, d = self.mujoco, self.models[i], self.datas[i]
        qpos, qvel = self._initial_qpos_qvel(self.rngs[i])
        # mj_resetData's integration state (time, act, warm start, controls, applied forces 0)
        # with the drawn qpos, qvel: one mj_setState instead of clearing the whole arena
        state = self._reset_template.copy()
        state[self._qpos_slice] = qpos
        state[self._qvel_slice] = qvel
        mj.mj_setState(m, d, state, self._state_sig)
        mj.mj_forward(m, d)  # rllab's reset ends with model.forward()
        self._post_extras(m, d)
        self._gather(i)

    # --- array API ---------------------------------------------------------------------------
    def reset_arrays(self, seed: int | None = None) -> np.ndarray:
        """Reset every copy; ``seed`` re-seeds copy ``i`` with ``seed + i``. obs (N, obs_dim)."""
        if seed is not None or self.rngs is None:
            self.rngs = [
                seeding.np_random(None if seed is None else seed + i)[0]
                for i in range(self.num_envs)
            ]
        idx = np.arange(self.num_envs)
        self._on_reset(idx)
        for i in idx:
            self._reset_copy(int(i))
        self.steps[:] = 0
        return self._checked_obs(idx)

    def step_arrays(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step all copies; finished copies reset at once (unless ``autoreset`` is off).

        Returns ``(obs, rew, terminated, truncated, final_obs)`` like
        :meth:`NativeVectorEnv.step_arrays`; obs ``(N, obs_dim)`` float64.
        """
        if self.rngs is None:
            raise gym.error.ResetNeeded(f"call {type(self).__name__}.reset() before step()")
        n, nu = self.num_envs, self.model.nu
        a = np.asarray(actions, dtype=np.float64).reshape(n, nu)
        if not np.isfinite(a).all():
            i = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
            raise EnvError(
                f"the action for environment copy {i} is NaN or infinite; check the policy's "
                "outputs (e.g. a diverged network)"
            )
        # rllab's normalize(): lb + (a + 1) (ub - lb) / 2, clipped to the bounds
        ctrl = self._ctrl
        np.add(a, 1.0, out=ctrl)
        ctrl *= self.ctrl_half
        ctrl += self.ctrl_low
        np.maximum(ctrl, self.ctrl_low, out=ctrl)
        np.minimum(ctrl, self.ctrl_high, out=ctrl)
        mj_step, get_state, k, sig = (
            self.mujoco.mj_step,
            self.mujoco.mj_getState,
            self.frame_skip - 1,
            self._qpv_sig,
        )
        first, post = self._fns
        # one tuple per copy (model, data, d.ctrl, its ctrl row, its qpos|qvel row, its
        # (buffer row, field view) pairs)
        for m, d, cv, c, qrow, pairs in self._loop:
            cv[...] = c
            first(m, d)
            if k:
                mj_step(m, d, k)
            for fn in post:
                fn(m, d)
            if qrow is not None:
                get_state(m, d, qrow, sig)
            for row, v in pairs:
                row[...] = v
        self._check_finite()
        rew, terminated = self._reward_done(self.f, ctrl)
        self.steps += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(n, dtype=bool)
        else:
            truncated = self.steps >= self.max_episode_steps
        obs = self._finish_obs(self._observe_fields(self.f, self._all), self._all)
        done = terminated | truncated
        final_obs = obs
        if self.autoreset and done.any():
            obs = obs.copy()
            idx = np.flatnonzero(done)
            self._on_reset(idx)
            for i in idx:
                self._reset_copy(int(i))
            self.steps[idx] = 0
            obs[idx] = self._checked_obs(idx)
        return obs, rew, terminated, truncated, final_obs

    def _checked_obs(self, idx: np.ndarray) -> np.ndarray:
        obs = self._observe_fields(_Rows(self.f, idx), idx)
        if not np.isfinite(obs).all():
            i = int(idx[np.flatnonzero(~np.isfinite(obs).all(axis=1))[0]])
            raise EnvError(
                f"environment copy {i} returned a NaN or infinite observation when it reset; "
                "check the task's initial state"
            )
        return self._finish_obs(obs, idx)

    def _finish_obs(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Last touch on the observations of copies ``idx`` (observation noise)."""
        return obs

    def _check_finite(self) -> None:
        """Raise where a copy's physics became NaN or infinite (MuJoCo's autoreset is off)."""
        arrays = self._bufs if self._qpv_rows[0] is None else [self._qpv, *self._bufs]
        for x in arrays:  # contiguous buffers: one cheap reduction each
            if not np.isfinite(x).all():
                self._raise_nonfinite()

    def _raise_nonfinite(self) -> None:
        for k in ("qpos", "qvel", *self._names):
            x = self.f[k].reshape(self.num_envs, -1)
            if not np.isfinite(x).all():
                i = int(np.flatnonzero(~np.isfinite(x).all(axis=1))[0])
                raise EnvError(
                    f"environment copy {i} returned a NaN or infinite {k} at step "
                    f"{int(self.steps[i]) + 1} of its episode (the simulation diverged); check "
                    "the actions, or lower the time step of the task's model"
                )

    # --- exact state --------------------------------------------------------------------------
    def get_state_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Every copy's ``mjSTATE_INTEGRATION`` ``(N, nstate)``, step counters, generators."""
        mj = self.mujoco
        phys = np.empty((self.num_envs, self._nstate))
        for i, d in enumerate(self.datas):
            mj.mj_getState(self.models[i], d, phys[i], self._state_sig)
        arrays = {"mujoco": phys, "steps": self.steps.copy(), **self._extra_state()}
        rngs = None if self.rngs is None else [r.bit_generator.state for r in self.rngs]
        return arrays, {"rng_states": rngs, "mujoco_state_size": int(self._nstate)}

    def set_state_arrays(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore what :meth:`get_state_arrays` returned (same task, same ``num_envs``)."""
        phys = np.asarray(arrays["mujoco"], dtype=np.float64)
        if phys.shape != (self.num_envs, self._nstate):
            raise EnvError(
                f"the saved MuJoCo state has shape {phys.shape} but this env needs "
                f"{(self.num_envs, self._nstate)}; restore it into the same task with the same "
                "num_envs"
            )
        for k, v in arrays.items():
            if k not in ("mujoco", "steps"):
                setattr(self, f"_{k}", np.array(v).reshape(self.num_envs, *np.shape(v)[1:]))
        self._restore_models()
        mj = self.mujoco
        for i, d in enumerate(self.datas):
            mj.mj_setState(self.models[i], d, phys[i], self._state_sig)
            self._post_full(i)
        self.steps = np.array(arrays["steps"], dtype=np.int64).reshape(self.num_envs)
        if meta.get("rng_states") is None:
            self.rngs = None
        else:
            self.rngs = []
            for st in meta["rng_states"]:
                rng = seeding.np_random(0)[0]
                rng.bit_generator.state = st
                self.rngs.append(rng)

    def _new_physics(self, i: int) -> None:
        """Before copy ``i`` resets: re-draw its physical parameters (system identification)."""

    def _restore_models(self) -> None:
        """After a restore: rebuild per-copy models from the restored extra state."""

    def _post_full(self, i: int) -> None:
        mj, m, d = self.mujoco, self.models[i], self.datas[i]
        mj.mj_forward(m, d)
        self._post_extras(m, d)
        self._gather(i)

    def _post_extras(self, m: Any, d: Any) -> None:
        if self.rne_post:
            self.mujoco.mj_rnePostConstraint(m, d)
        if self.subtree_vel:  # (the subtree sensors, if any, already did it in mj_forward)
            self.mujoco.mj_subtreeVel(m, d)

    # --- rendering (render_mode="rgb_array"; the step never touches it) ----------------------
    def render_copy(self, i: int) -> np.ndarray:
        """The frame ``(H, W, 3)`` uint8 of copy ``i`` from ``mujoco.Renderer`` (see
        :func:`policylab.envs.render.pick_gl_backend` for the OpenGL backend)."""
        cache = self.__dict__.setdefault("_render_cache", {})
        m = self.models[i]
        held = cache.get("mujoco")
        if held is None or held[0] is not m:  # a copy with its own model (SI) needs its own
            if held is not None:
                held[1].close()
            h, w = self.frame_size
            held = cache["mujoco"] = (m, mujoco_renderer(self.mujoco, m, h, w),
                                      self._make_camera(m))
        _, renderer, cam = held
        renderer.update_scene(self.datas[i], camera=cam)
        flags = renderer.scene.flags
        # no shadows or floor reflections: software OpenGL (Mesa's llvmpipe, what EGL is on a
        # machine without a GPU) draws a 480 × 480 frame ~4x faster without them
        flags[self.mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[self.mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._decorate(i, renderer.scene)
        return renderer.render()

    def _make_camera(self, m: Any) -> Any:
        mj, c = self.mujoco, self.camera
        cam = mj.MjvCamera()
        mj.mjv_defaultFreeCamera(m, cam)
        if c["type"] == "track":
            cam.type = mj.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, c["body"])
        else:
            cam.lookat[:] = c["lookat"]
        cam.distance, cam.elevation, cam.azimuth = c["distance"], c["elevation"], c["azimuth"]
        return cam

    def _decorate(self, i: int, scene: Any) -> None:
        """Add task markers to copy ``i``'s scene before drawing (gather objects, maze goal)."""

    def close_extras(self, **kwargs: Any) -> None:
        cache = self.__dict__.pop("_render_cache", None) or {}
        if "mujoco" in cache:
            cache["mujoco"][1].close()

    # pickling (and deepcopy): the module and the views into each MjData are rebuilt
    _DERIVED = ("mujoco", "f", "_bufs", "_views", "_ctrl_views", "_loop", "_qpv", "_qpv_rows",
                "_fns", "_render_cache")  # fmt: skip

    def __getstate__(self) -> dict[str, Any]:
        state = {k: v for k, v in self.__dict__.items() if k not in self._DERIVED}
        state["_field_values"] = {k: np.array(v) for k, v in self.f.items()}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        values = state.pop("_field_values")
        self.__dict__.update(state)
        self.mujoco = import_mujoco()
        self._bind(self.num_envs)
        for k, v in values.items():
            self.f[k][...] = v

    def subset(self, idx: np.ndarray) -> MujocoVectorEnv:
        """A new env of the copies ``idx`` in their current state, sharing their generators."""
        if self.rngs is None:
            raise gym.error.ResetNeeded(f"call {type(self).__name__}.reset() before subset()")
        idx = np.asarray(idx, dtype=np.int64)
        extra = self._extra_state()
        new = copy.copy(self)
        new.__dict__.pop("_render_cache", None)  # its own renderer, made when used
        NativeVectorEnv._alloc(new, len(idx))
        new.models = [self.models[i] for i in idx]
        new.datas = [copy.copy(self.datas[i]) for i in idx]
        new._bind(len(idx))
        new._qpv[:] = self._qpv[idx]  # (unused where sensors carry qpos, qvel)
        for k in new._names:
            new.f[k][:] = self.f[k][idx]
        new.steps = self.steps[idx].copy()
        new.rngs = [self.rngs[i] for i in idx]
        for k, v in extra.items():
            setattr(new, f"_{k}", np.asarray(v)[idx].copy())
        return new


class RllabMujocoEnv(VectorCopyEnv):
    """One copy of a :class:`MujocoVectorEnv` as a plain ``gymnasium.Env`` (no autoreset).

    It replays copy ``i`` of the vector env when reset with ``seed + i``, episode after episode:
    the vector env's autoreset and this env's ``reset()`` draw from the same generator.
    Subclasses set ``vector_class``.
    """

    vector_class: ClassVar[type[MujocoVectorEnv]]

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        venv_mode = self._check_render_mode(type(self).__name__, render_mode)
        self.venv = self.vector_class(num_envs=1, max_episode_steps=None, autoreset=False,
                                      render_mode=venv_mode, **kwargs)
        self._attach(type(self).__name__)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise gym.error.Error(f"{type(self).__name__}.reset takes no options")
        obs = self.venv.reset_arrays(seed)[0].copy()
        if self._window is not None:
            self.render()
        return obs, {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, rew, terminated, _, _ = self.venv.step_arrays(np.asarray(action)[None])
        if self._window is not None:
            self.render()
        return obs[0].copy(), float(rew[0]), bool(terminated[0]), False, {}

    @property
    def data(self) -> Any:
        """The copy's ``mujoco.MjData`` (read it, do not step it)."""
        return self.venv.datas[0]
