"""rllab's Double Inverted Pendulum Balancing (MuJoCo) and its partially observable variants.

rllab's ``inverted_double_pendulum_env.py`` on Gymnasium's ``inverted_double_pendulum.xml``
(the same model family: a cart on a rail with two 0.6 m poles, gear 500, RK4 at 0.01 s with
frame skip 2, so 0.02 s per step).

- Observation (11): cart x, sin and cos of both link angles, ``clip(qvel, ±10)`` (3),
  ``clip(qfrc_constraint, ±10)`` (3).
- Action: the slider in [−1, 1] (ctrlrange ±1, gear 500).
- Reward ``10 − 0.01 x_tip² − (y_tip − 2)² − 1e-3 v1² − 5e-3 v2²`` with ``(x_tip, _, y_tip)``
  the tip site's position and ``v1, v2`` the hinge velocities; ends when ``y_tip ≤ 1``.
- Reset: qpos0 with the first link at ``(U − 0.5) · 40°`` (rllab's ``random_start``), qvel 0 —
  no Gaussian noise (rllab overrides ``reset_mujoco`` here). Horizon 500.

Differences from rllab: Gymnasium's slider range is ±1 m, rllab's ±10 m (set back to ±10 here);
MuJoCo 3+/4 instead of 1.31; observation bounds ±inf instead of ±1e6.

Partially observable variants (horizon 100, Duan et al. §PO), built into the array step so
copy ``i`` still replays the single env seeded ``seed + i``:

- ``-LS``: positions only — x, sin θ1, sin θ2, cos θ1, cos θ2 (the first 5 entries), what
  :class:`policylab.envs.wrappers.LimitedSensors` with ``keep=range(5)`` returns;
- ``-NO``: N(0, 0.1²) on every observed entry, drawn from each copy's own generator after its
  step, and actions applied 3 steps late (a zero-filled FIFO per copy, cleared at reset), as
  :class:`~policylab.envs.wrappers.NoisyDelayed` does;
- ``-SI``: both pole lengths re-drawn as 0.6 + U(−0.1, 0.4) at every reset (rllab's ``noise``
  template option), through the system-identification protocol of
  :mod:`policylab.envs.wrappers` (``param_ranges``, ``physical_params``, ``randomize_params``,
  ``sample_params``). Each copy that re-draws owns a copy of the model, and a draw rewrites it
  in place (:func:`set_pole_lengths`): the pole capsules, the second pole's offset and the tip
  site move, and masses and inertias follow from the capsules as in rllab's template — the same
  numbers as compiling the edited XML (tested field by field), at ~10 µs instead of the ~0.7 ms
  compile and ~0.3 ms ``MjData`` allocation a rebuild costs.
"""

from __future__ import annotations

import copy
import math
from typing import Any, ClassVar

import numpy as np

from policylab.envs.rllab.mujoco_vec import (
    MujocoVectorEnv,
    RllabMujocoEnv,
    gymnasium_asset,
    import_mujoco,
    load_model,
)
from policylab.errors import ConfigError

XML = "inverted_double_pendulum.xml"
NOMINAL = 0.6
SI_RANGE = (NOMINAL - 0.1, NOMINAL + 0.4)
POSITIONS = 5  # x, sin θ1, sin θ2, cos θ1, cos θ2


def _edit(m: Any) -> Any:
    slider = import_mujoco().mj_name2id(m, import_mujoco().mjtObj.mjOBJ_JOINT, "slider")
    m.jnt_range[slider] = (-10.0, 10.0)  # rllab's template; Gymnasium's is ±1
    return m


def build_pendulum(pole1: float = NOMINAL, pole2: float = NOMINAL) -> Any:
    """The model with poles of the given lengths (rllab's template for ``noise=True``)."""
    mj = import_mujoco()
    if pole1 == NOMINAL and pole2 == NOMINAL:
        return _edit(load_model(XML))
    spec = mj.MjSpec.from_file(gymnasium_asset(XML))
    for geom, length in (("cpole", pole1), ("cpole2", pole2)):
        g = spec.geom(geom)
        g.fromto = [0, 0, 0, 0, 0, length]
        g.size = [0.045, length / 2, 0]
    spec.body("pole2").pos = [0, 0, pole1]
    spec.site("tip").pos = [0, 0, pole2]
    return _edit(spec.compile())


def _capsule(radius: float, half: float, density: float) -> tuple[float, tuple[float, ...]]:
    """Mass and principal inertia (about the centre, axis z) of a solid capsule, as MuJoCo's
    compiler computes them for a capsule geom: a cylinder of length 2·half plus two half-balls
    whose centres of mass sit 3r/8 beyond the cylinder's ends."""
    h, r2 = 2.0 * half, radius * radius
    m_ball = density * 4.0 * math.pi * radius * r2 / 3.0
    m_cyl = density * math.pi * r2 * h
    i_ball = 2.0 * m_ball * r2 / 5.0
    # the half-balls' centres of mass 3r/8 beyond the cylinder's ends (parallel-axis term)
    shift = h * h / 4.0 + 3.0 * h * radius / 8.0
    i_xy = m_cyl * (3.0 * r2 + h * h) / 12.0 + i_ball + m_ball * shift
    return m_ball + m_cyl, (i_xy, i_xy, m_cyl * r2 / 2.0 + i_ball)


def set_pole_lengths(m: Any, pole1: float, pole2: float, scratch: Any, nominal: Any) -> None:
    """Rewrite a compiled pendulum model's poles in place (what :func:`build_pendulum` compiles).

    Each pole is one capsule from its body's origin up ``length`` along z, so its geom sits at
    ``length/2`` with half-length ``length/2``; the body's mass, centre of mass and inertia are
    that capsule's (its radius and density read from ``nominal``, the unedited model, so the
    result depends on the lengths alone, not on earlier draws); pole 2 hangs at
    ``(0, 0, pole1)`` and the tip site at ``(0, 0, pole2)``. ``mj_setConst`` (run on
    ``scratch``, any ``MjData`` of this model's sizes) then recomputes what the compiler derives
    at qpos0 (subtree masses, armature-free diagonal inertia, inverse weights).
    """
    mj = import_mujoco()
    obj = mj.mjtObj
    for geom, body, length in (("cpole", "pole", pole1), ("cpole2", "pole2", pole2)):
        g, b = mj.mj_name2id(m, obj.mjOBJ_GEOM, geom), mj.mj_name2id(m, obj.mjOBJ_BODY, body)
        r, old = float(nominal.geom_size[g, 0]), float(nominal.geom_size[g, 1])
        density = float(nominal.body_mass[b]) / (math.pi * r * r * (2.0 * old + 4.0 * r / 3.0))
        half = length / 2.0
        mass, inertia = _capsule(r, half, density)
        m.geom_size[g, 1] = half
        m.geom_pos[g] = (0.0, 0.0, half)
        m.geom_rbound[g] = r + half
        m.geom_aabb[g, 5] = r + half
        m.bvh_aabb[m.body_bvhadr[b], 5] = r + half
        m.body_mass[b] = mass
        m.body_ipos[b] = (0.0, 0.0, half)
        m.body_inertia[b] = inertia
    m.body_pos[mj.mj_name2id(m, obj.mjOBJ_BODY, "pole2")] = (0.0, 0.0, pole1)
    m.site_pos[mj.mj_name2id(m, obj.mjOBJ_SITE, "tip")] = (0.0, 0.0, pole2)
    mj.mj_setConst(m, scratch)


class DoubleInvertedPendulumVectorEnv(MujocoVectorEnv):
    """N copies of rllab's double inverted pendulum (see the module docstring).

    ``observe="positions"`` keeps the LS entries; ``obs_noise`` / ``action_delay`` give the NO
    variant; ``randomize_params`` the SI variant.
    """

    frame_skip = 2
    fields = ("qpos", "qvel", "qfrc_constraint", "site_xpos")
    camera: ClassVar[dict[str, Any]] = {"type": "fixed", "lookat": (0.0, 0.0, 0.6),
                                        "distance": 4.0, "elevation": -10.0, "azimuth": 90.0}
    full_forward = True
    obs_dim = 11
    param_ranges: ClassVar[dict[str, tuple[float, float]]] = {
        "pole1_length": SI_RANGE,
        "pole2_length": SI_RANGE,
    }

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        autoreset: bool = True,
        observe: str = "all",
        obs_noise: float = 0.0,
        action_delay: int = 0,
        randomize_params: bool = False,
    ) -> None:
        if observe not in ("all", "positions"):
            raise ConfigError(f"observe must be 'all' or 'positions', got {observe!r}")
        if not (np.isfinite(obs_noise) and obs_noise >= 0):
            raise ConfigError(f"obs_noise must be a standard deviation >= 0, got {obs_noise}")
        if isinstance(action_delay, bool) or int(action_delay) != action_delay or action_delay < 0:
            raise ConfigError(f"action_delay must be a whole number >= 0, got {action_delay!r}")
        self.observe, self.obs_noise = observe, float(obs_noise)
        self.action_delay, self.randomize_params = int(action_delay), bool(randomize_params)
        if observe == "positions":
            self.obs_dim = POSITIONS
        super().__init__(num_envs, max_episode_steps, render_mode, autoreset)

    @classmethod
    def build_model(cls) -> Any:
        return build_pendulum()

    def _alloc(self, n: int) -> None:
        super()._alloc(n)
        self._pole1 = np.full(n, NOMINAL)
        self._pole2 = np.full(n, NOMINAL)
        self._fifo = np.zeros((n, self.action_delay, self.model.nu))  # oldest first
        # copy i's model is its own (safe to rewrite in place) once a draw has given it one
        self._owns_model = [False] * n

    def _extra_state(self) -> dict[str, np.ndarray]:
        return {"pole1": self._pole1.copy(), "pole2": self._pole2.copy(), "fifo": self._fifo.copy()}

    # --- system identification protocol (policylab.envs.wrappers) ----------------------------
    @property
    def physical_params(self) -> dict[str, np.ndarray]:
        return {"pole1_length": self._pole1.copy(), "pole2_length": self._pole2.copy()}

    def sample_params(self, rng: np.random.Generator, idx: Any) -> None:
        """Draw both pole lengths for copies ``idx`` (pole 1, then pole 2, per copy)."""
        for i in np.atleast_1d(np.asarray(idx, dtype=np.int64)):
            self._pole1[i] = NOMINAL + rng.uniform(-0.1, 0.4)
            self._pole2[i] = NOMINAL + rng.uniform(-0.1, 0.4)
            self._rebuild(int(i))

    def _rebuild(self, i: int) -> None:
        if not self._owns_model[i]:  # first draw: a private model (and data) for this copy
            self._rebind_copy(i, copy.copy(self.model))
            self._owns_model[i] = True
        # the copy's own data serves as scratch: its state is set right after (reset, restore)
        set_pole_lengths(self.models[i], float(self._pole1[i]), float(self._pole2[i]),
                         self.datas[i], self.model)  # fmt: skip

    def _new_physics(self, i: int) -> None:
        assert self.rngs is not None
        if self.randomize_params:
            self.sample_params(self.rngs[i], [i])
        self._fifo[i] = 0.0

    def _restore_models(self) -> None:
        for i in range(self.num_envs):
            if self._pole1[i] != NOMINAL or self._pole2[i] != NOMINAL:
                self._rebuild(i)
            elif self.models[i] is not self.model:
                self._rebind_copy(i, self.model)
                self._owns_model[i] = False

    def subset(self, idx: np.ndarray) -> DoubleInvertedPendulumVectorEnv:
        """The copies ``idx`` as their own env; they share their models with this one, so
        neither env rewrites those models in place any more (the next draw copies first)."""
        new = super().subset(idx)
        assert isinstance(new, DoubleInvertedPendulumVectorEnv)
        new._owns_model = [False] * new.num_envs
        for i in np.asarray(idx, dtype=np.int64):
            self._owns_model[int(i)] = False
        return new

    # --- the task ----------------------------------------------------------------------------
    def _initial_qpos_qvel(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        qpos = self.model.qpos0.copy()
        qpos[1] = (rng.random() - 0.5) * 40 / 180.0 * np.pi
        return qpos, np.zeros(self.model.nv)

    def step_arrays(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self.action_delay == 0:
            return super().step_arrays(actions)
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.model.nu)
        if not np.isfinite(a).all():
            return super().step_arrays(a)  # raises the clear error
        late = self._fifo[:, 0].copy()
        self._fifo[:, :-1] = self._fifo[:, 1:]
        self._fifo[:, -1] = a
        return super().step_arrays(late)

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        q = f["qpos"]
        parts = [q[:, :1], np.sin(q[:, 1:]), np.cos(q[:, 1:])]
        if self.observe == "all":
            parts += [np.clip(f["qvel"], -10, 10), np.clip(f["qfrc_constraint"], -10, 10)]
        return np.concatenate(parts, axis=1)

    def _finish_obs(self, obs: np.ndarray, idx: np.ndarray) -> np.ndarray:
        if self.obs_noise == 0.0:
            return obs
        assert self.rngs is not None
        for row, i in enumerate(idx):
            obs[row] += self.obs_noise * self.rngs[int(i)].standard_normal(obs.shape[1])
        return obs

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        tip = f["site_xpos"][:, 0]  # (N, 3)
        x, y = tip[:, 0], tip[:, 2]
        v1, v2 = f["qvel"][:, 1], f["qvel"][:, 2]
        rew = 10.0 - (0.01 * x**2 + (y - 2) ** 2) - (1e-3 * v1**2 + 5e-3 * v2**2)
        return rew, y <= 1


class DoubleInvertedPendulumEnv(RllabMujocoEnv):
    """Single-env view (Gymnasium entry point) of :class:`DoubleInvertedPendulumVectorEnv`."""

    vector_class = DoubleInvertedPendulumVectorEnv

    # the system-identification protocol, delegated to the one-copy vector env
    param_ranges = DoubleInvertedPendulumVectorEnv.param_ranges

    @property
    def physical_params(self) -> dict[str, np.ndarray]:
        return self.venv.physical_params

    @property
    def randomize_params(self) -> bool:
        return self.venv.randomize_params

    @randomize_params.setter
    def randomize_params(self, value: bool) -> None:
        self.venv.randomize_params = bool(value)

    def sample_params(self, rng: np.random.Generator, idx: Any) -> None:
        self.venv.sample_params(rng, idx)
