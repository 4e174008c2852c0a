"""rllab's MuJoCo locomotion tasks (Duan et al. 2016, §Locomotion), as N-copy vector envs.

Each task is rllab's ``envs/mujoco/<task>_env.py`` — its observation, reward, alive bonus,
termination, time step, frame skip and reset noise (qpos0 + N(0, 0.01²), qvel N(0, 0.1²)) — on
the MuJoCo model Gymnasium ships, edited after loading to rllab's time step, integrator, gears
and control ranges. Paths are at most 500 steps; the agent acts in [−1, 1] (rllab's
``normalize()``). "comvel" is rllab's ``get_body_comvel("torso")``: its mujoco_py sums
``body_mass · mj_objectVelocity(mjOBJ_BODY)`` over the torso's subtree and divides by the
subtree's mass; MuJoCo's ``mj_objectVelocity`` of a body is the velocity of its centre of mass,
so that is the subtree's centre-of-mass velocity, MuJoCo's ``subtree_linvel`` of the torso (the
tests check it against rllab's sum, body by body). "COM" is ``com_subtree`` of the torso.
``a/s`` is the control over half its range.

Differences from rllab that remain for every task: MuJoCo 3+/4 instead of MuJoCo 1.31 (a newer
soft-contact solver and integrators; trajectories differ numerically, not in kind); observation
bounds ±inf instead of ±1e6; a NaN or infinite state raises ``EnvError`` instead of ending the
episode (Hopper and Ant, whose rllab ``done`` also fires on a non-finite state); the model files
are Gymnasium's, so geometry that Gymnasium changed is Gymnasium's (listed per task).

Registered as ``rllab/Swimmer-v0``, ``rllab/Hopper-v0``, ``rllab/Walker2d-v0``,
``rllab/HalfCheetah-v0``, ``rllab/Ant-v0`` (and ``rllab/SimpleHumanoid-v0``,
``rllab/Humanoid-v0`` from :mod:`.humanoid`, ``rllab/DoubleInvertedPendulum-v0`` and its
``-LS``/``-NO``/``-SI`` variants from :mod:`.double_pendulum`); ``mujoco`` is imported only
when one is made.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from policylab.envs.rllab.mujoco_vec import (
    MujocoVectorEnv,
    RllabMujocoEnv,
    import_mujoco,
    load_model,
    set_motors,
)

NAMESPACE = "rllab"
HORIZON = 500


class _Locomotion(MujocoVectorEnv):
    """Shared parts: torso COM and rllab's comvel; ``perm`` maps Gymnasium's joint order to
    rllab's (Hopper and Walker2d list rootz before rootx in rllab's models)."""

    fields: ClassVar[tuple[str, ...]] = ("qpos", "qvel", "subtree_com", "subtree_linvel")
    full_forward = False
    subtree_vel = True
    perm: ClassVar[tuple[int, ...] | None] = None

    has_scene: ClassVar[bool] = False  # add_scene edits the model (gather walls, maze)

    @classmethod
    def add_scene(cls, spec: Any) -> None:
        """Add to the task's ``mujoco.MjSpec`` before compiling (hierarchical tasks)."""

    @classmethod
    def add_sensors(cls, spec: Any) -> None:
        """Sensors that deliver what the task reads in one copy per step (frame skip 1 only:
        sensors are evaluated in every ``mj_step``): the torso's subtree COM and velocity, and
        every joint's position and velocity where all joints are hinges or slides."""
        if cls.frame_skip != 1:
            return
        mj = import_mujoco()
        body, joint = mj.mjtObj.mjOBJ_BODY, mj.mjtObj.mjOBJ_JOINT
        for field, kind in (("subtree_com", "SUBTREECOM"), ("subtree_linvel", "SUBTREELINVEL")):
            spec.add_sensor(
                name=f"policylab:{field}", type=getattr(mj.mjtSensor, f"mjSENS_{kind}"),
                objtype=body, objname="torso",
            )  # fmt: skip
        joints = list(spec.joints)
        if not all(j.type in (mj.mjtJoint.mjJNT_HINGE, mj.mjtJoint.mjJNT_SLIDE) for j in joints):
            return
        for field, kind in (("qpos", "JOINTPOS"), ("qvel", "JOINTVEL")):
            for k, j in enumerate(joints):
                spec.add_sensor(
                    name=f"policylab:{field}:{k}", type=getattr(mj.mjtSensor, f"mjSENS_{kind}"),
                    objtype=joint, objname=j.name,
                )  # fmt: skip

    @classmethod
    def load(cls, name: str) -> Any:
        """Gymnasium's model ``name`` with :meth:`add_sensors` (and :meth:`add_scene` where
        ``has_scene``) applied."""

        def edit(spec: Any) -> None:
            cls.add_sensors(spec)
            if cls.has_scene:
                cls.add_scene(spec)

        m = load_model(name, edit)
        jp = [i for i in range(m.nsensor) if m.sensor(i).name.startswith("policylab:qpos:")]
        if jp and list(m.sensor_objid[jp]) != list(range(m.njnt)):  # qpos order = joint order
            raise AssertionError(f"{cls.__name__}: joint sensors out of qpos order")
        return m

    def setup(self) -> None:
        m = self.model
        self.torso = self.mujoco.mj_name2id(m, self.mujoco.mjtObj.mjOBJ_BODY, "torso")
        self.qperm = np.arange(m.nq) if self.perm is None else np.array(self.perm)
        self.vperm = np.arange(m.nv) if self.perm is None else np.array(self.perm)

    def _field_view(self, d: Any, name: str) -> np.ndarray:
        if name in ("subtree_com", "subtree_linvel", "xmat"):  # only the torso's row is read
            return getattr(d, name)[self.torso]
        return getattr(d, name)

    def comvel(self, f: dict[str, np.ndarray]) -> np.ndarray:
        """(N, 3) rllab's ``get_body_comvel("torso")``."""
        return f["subtree_linvel"]

    def com(self, f: dict[str, np.ndarray]) -> np.ndarray:
        """(N, 3) ``com_subtree`` of the torso."""
        return f["subtree_com"]

    def sensor_columns(self, parts: list[tuple[str, Any]]) -> np.ndarray | None:
        """Columns of ``f["sensordata"]`` holding ``[(field, index within it), ...]`` in order,
        or None where the sensors do not carry every one of those fields."""
        sensed = self._sensed()
        if not all(k in sensed for k, _ in parts):
            return None
        cols = [np.arange(sensed[k].start, sensed[k].stop)[sel] for k, sel in parts]
        return np.concatenate(cols)

    def ctrl_cost(self, ctrl: np.ndarray, coeff: float) -> np.ndarray:
        """``0.5 · coeff · ‖a / s‖²`` with rllab's scaling ``s = (ub − lb)/2``."""
        return 0.5 * coeff * np.square(ctrl / self.ctrl_half).sum(axis=1)


class SwimmerVectorEnv(_Locomotion):
    """Swimmer: obs qpos 5 + qvel 5 + COM 3 = 13; 2 motors ±50; 0.001 s Euler × 50.

    Reward ``comvel_x − 0.5·1e-2‖a/s‖²``; never terminates. From Gymnasium's ``swimmer.xml``:
    time step 0.01 → 0.001, RK4 → Euler, joint armature 0.1 → 0, gear 150 with ctrl ±1 → gear 1
    with ctrl ±50, solver warm start off and 1000 iterations (rllab's options; the model has no
    contacts or limits active, so the solver settings change nothing). Remaining difference:
    Gymnasium's geoms have no contacts at all, rllab's had ``collision="predefined"`` with no
    pairs defined — also none.
    """

    frame_skip = 50
    obs_dim = 13
    camera: ClassVar[dict[str, Any]] = {**_Locomotion.camera, "elevation": -60.0}  # it swims flat

    @classmethod
    def build_model(cls) -> Any:
        mj = import_mujoco()
        m = cls.load("swimmer.xml")
        m.opt.timestep = 0.001
        m.opt.integrator = int(mj.mjtIntegrator.mjINT_EULER)
        m.opt.disableflags |= int(mj.mjtDisableBit.mjDSBL_WARMSTART)
        m.opt.iterations = 1000
        m.dof_armature[:] = 0.0
        set_motors(m, (-50.0, 50.0))
        return m

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        return np.concatenate([f["qpos"], f["qvel"], self.com(f)], axis=1)

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.comvel(f)[:, 0] - self.ctrl_cost(ctrl, 1e-2), self._never


class HopperVectorEnv(_Locomotion):
    """Hopper: obs z + qpos[2:] 4 + clip(qvel, ±10) 6 + clip(qfrc_constraint, ±10) 6 + COM 3 = 20.

    3 motors ±200; 0.02 s RK4, frame skip 1. Reward ``comvel_x + 1 − 0.5·0.01‖a/s‖²`` (the alive
    bonus on every step, the last included). Ends unless the state (qpos, qvel in rllab's order
    z, x, pitch, joints) has ``|state[3:]| < 100``, ``z > 0.7`` and ``|pitch| < 0.2``.
    Observation entries follow rllab's joint order (rootz, rootx, rooty, thigh, leg, foot).
    From Gymnasium's ``hopper.xml``: time step 0.002 → 0.02, gear 200 with ctrl ±1 → gear 1 with
    ctrl ±200. Remaining differences: Gymnasium's floor is a 20 × 20 plane (rllab's 40 × 40;
    only the drawing size differs) and its joints are listed rootx before rootz (reordered here).
    """

    fields = ("qpos", "qvel", "qfrc_constraint", "subtree_com", "subtree_linvel")
    full_forward = True
    perm = (1, 0, 2, 3, 4, 5)
    obs_dim = 20

    @classmethod
    def build_model(cls) -> Any:
        m = cls.load("hopper.xml")
        m.opt.timestep = 0.02
        set_motors(m, (-200.0, 200.0))
        return m

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        q = f["qpos"][:, self.qperm]
        return np.concatenate(
            [
                q[:, 0:1],
                q[:, 2:],
                np.clip(f["qvel"][:, self.vperm], -10, 10),
                np.clip(f["qfrc_constraint"][:, self.vperm], -10, 10),
                self.com(f),
            ],
            axis=1,
        )

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        rew = self.comvel(f)[:, 0] + 1.0 - self.ctrl_cost(ctrl, 0.01)
        state = np.concatenate([f["qpos"][:, self.qperm], f["qvel"][:, self.vperm]], axis=1)
        alive = (
            np.isfinite(state).all(axis=1)
            & (np.abs(state[:, 3:]) < 100).all(axis=1)
            & (state[:, 0] > 0.7)
            & (np.abs(state[:, 2]) < 0.2)
        )
        return rew, ~alive


class Walker2dVectorEnv(_Locomotion):
    """Walker2d: obs qpos 9 (x included) + qvel 9 + COM 3 = 21; 6 motors (±150 thighs, ±100).

    0.005 s Euler, frame skip 1. Reward ``comvel_x − 0.5·1e-2‖a/s‖²`` (no alive bonus). Ends
    unless ``0.8 < z < 2`` and ``−1 < pitch < 1``. Observation entries follow rllab's joint order
    (rootz, rootx, rooty, right leg, left leg). From Gymnasium's ``walker2d.xml`` (the pre-v5
    model: right foot friction 0.9, left 1.9, as rllab's): time step 0.002 → 0.005, RK4 →
    Euler, gear 100 with ctrl ±1 → gear 1 with rllab's ranges. Remaining difference: the joint
    order (reordered here).
    """

    perm = (1, 0, 2, 3, 4, 5, 6, 7, 8)
    obs_dim = 21

    @classmethod
    def build_model(cls) -> Any:
        mj = import_mujoco()
        m = cls.load("walker2d.xml")
        m.opt.timestep = 0.005
        m.opt.integrator = int(mj.mjtIntegrator.mjINT_EULER)
        hi = np.array([150.0, 100.0, 100.0, 150.0, 100.0, 100.0])
        set_motors(m, np.stack([-hi, hi], axis=1))
        return m

    def setup(self) -> None:
        super().setup()
        parts = [("qpos", self.qperm), ("qvel", self.vperm), ("subtree_com", slice(None))]
        self._obs_cols = self.sensor_columns(parts)

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        if self._obs_cols is not None:  # one gather from the sensor read-out
            return f["sensordata"][:, self._obs_cols]
        return np.concatenate(
            [f["qpos"][:, self.qperm], f["qvel"][:, self.vperm], self.com(f)], axis=1
        )

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        rew = self.comvel(f)[:, 0] - self.ctrl_cost(ctrl, 1e-2)
        z, pitch = f["qpos"][:, 1], f["qpos"][:, 2]
        alive = (z > 0.8) & (z < 2.0) & (pitch > -1.0) & (pitch < 1.0)
        return rew, ~alive


class HalfCheetahVectorEnv(_Locomotion):
    """Half-Cheetah: obs qpos[1:] 8 + qvel 9 + COM 3 = 20 (the COM keeps x); 6 motors ±1.

    0.01 s Euler, frame skip 1. Reward ``comvel_x − 0.05‖a‖²``; never terminates. Gymnasium's
    ``half_cheetah.xml`` is rllab's model (same gears, ranges, time step); only the frame skip
    (Gymnasium's 5) differs (its deprecated ``settotalmass`` is applied after compiling,
    :func:`~.mujoco_vec.load_model`).
    """

    obs_dim = 20
    camera: ClassVar[dict[str, Any]] = {**_Locomotion.camera, "distance": 5.0}

    @classmethod
    def build_model(cls) -> Any:
        return cls.load("half_cheetah.xml")

    def setup(self) -> None:
        super().setup()
        parts = [("qpos", slice(1, None)), ("qvel", slice(None)), ("subtree_com", slice(None))]
        self._obs_cols = self.sensor_columns(parts)

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        if self._obs_cols is not None:  # one gather from the sensor read-out
            return f["sensordata"][:, self._obs_cols]
        return np.concatenate([f["qpos"][:, 1:], f["qvel"], self.com(f)], axis=1)

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.comvel(f)[:, 0] - 0.05 * np.square(ctrl).sum(axis=1), self._never


class AntVectorEnv(_Locomotion):
    """Ant: obs qpos 15 + qvel 14 + clip(cfrc_ext, ±1) 84 + torso xmat 9 + COM 3 = 125.

    8 motors ±150; 0.02 s RK4, frame skip 1. Reward ``comvel_x − 0.5·1e-2‖a/s‖² −
    0.5·1e-3‖clip(cfrc_ext, ±1)‖² + 0.05`` (all 14 bodies, the world included). Ends unless
    ``0.2 ≤ z ≤ 1.0``. Resets from the model's ``init_qpos`` numeric (ankles bent ±1 rad, torso
    at 0.55). From Gymnasium's ``ant.xml``: time step 0.01 → 0.02, gear 150 with ctrl ±1 → gear 1
    with ctrl ±150, contact ``solimp`` (0.9, 0.95, 0.001) → rllab's (0.8, 0.8, 0.01).
    """

    fields = ("qpos", "qvel", "cfrc_ext", "xmat", "subtree_com", "subtree_linvel")
    full_forward = True
    rne_post = True
    obs_dim = 125
    camera: ClassVar[dict[str, Any]] = {**_Locomotion.camera, "distance": 6.0,
                                        "elevation": -30.0}

    @classmethod
    def build_model(cls) -> Any:
        m = cls.load("ant.xml")
        m.opt.timestep = 0.02
        set_motors(m, (-150.0, 150.0))
        m.geom_solimp[:, :3] = (0.8, 0.8, 0.01)
        m.geom_solref[:] = (0.02, 1.0)
        return m

    def setup(self) -> None:
        super().setup()
        self._init_qpos = np.array(self.model.numeric("init_qpos").data, dtype=np.float64)

    @property
    def init_qpos(self) -> np.ndarray:
        return self._init_qpos

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        n = f["qpos"].shape[0]
        return np.concatenate(
            [
                f["qpos"],
                f["qvel"],
                np.clip(f["cfrc_ext"], -1, 1).reshape(n, -1),
                f["xmat"],
                self.com(f),
            ],
            axis=1,
        )

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        n = ctrl.shape[0]
        contact = 0.5 * 1e-3 * np.square(np.clip(f["cfrc_ext"], -1, 1)).reshape(n, -1).sum(1)
        rew = self.comvel(f)[:, 0] - self.ctrl_cost(ctrl, 1e-2) - contact + 0.05
        z = f["qpos"][:, 2]
        return rew, ~((z >= 0.2) & (z <= 1.0))


# single-env views (Gymnasium entry points)
class SwimmerEnv(RllabMujocoEnv):
    vector_class = SwimmerVectorEnv


class HopperEnv(RllabMujocoEnv):
    vector_class = HopperVectorEnv


class Walker2dEnv(RllabMujocoEnv):
    vector_class = Walker2dVectorEnv


class HalfCheetahEnv(RllabMujocoEnv):
    vector_class = HalfCheetahVectorEnv


class AntEnv(RllabMujocoEnv):
    vector_class = AntVectorEnv


# id name -> (single-env class, vector class, horizon, constructor kwargs), in this package
_DIP = (
    "double_pendulum:DoubleInvertedPendulumEnv",
    "double_pendulum:DoubleInvertedPendulumVectorEnv",
)
PO_HORIZON = 100  # Duan et al.: the partially observable variants run 100 steps
TASKS: dict[str, tuple[str, str, int, dict[str, Any]]] = {
    "Swimmer": ("locomotion:SwimmerEnv", "locomotion:SwimmerVectorEnv", HORIZON, {}),
    "Hopper": ("locomotion:HopperEnv", "locomotion:HopperVectorEnv", HORIZON, {}),
    "Walker2d": ("locomotion:Walker2dEnv", "locomotion:Walker2dVectorEnv", HORIZON, {}),
    "HalfCheetah": ("locomotion:HalfCheetahEnv", "locomotion:HalfCheetahVectorEnv", HORIZON, {}),
    "Ant": ("locomotion:AntEnv", "locomotion:AntVectorEnv", HORIZON, {}),
    "SimpleHumanoid": (
        "humanoid:SimpleHumanoidEnv",
        "humanoid:SimpleHumanoidVectorEnv",
        HORIZON,
        {},
    ),
    "Humanoid": ("humanoid:HumanoidEnv", "humanoid:HumanoidVectorEnv", HORIZON, {}),
    "DoubleInvertedPendulum": (*_DIP, HORIZON, {}),
    "DoubleInvertedPendulum-LS": (*_DIP, PO_HORIZON, {"observe": "positions"}),
    "DoubleInvertedPendulum-NO": (*_DIP, PO_HORIZON, {"obs_noise": 0.1, "action_delay": 3}),
    "DoubleInvertedPendulum-SI": (*_DIP, PO_HORIZON, {"randomize_params": True}),
}


def register_tasks(tasks: dict[str, tuple[str, str, int, dict[str, Any]]]) -> None:
    """Register ``rllab/<name>-v0`` for each task (entry points are strings: no mujoco import)."""
    pkg = __name__.rsplit(".", 1)[0]
    for name, (single, vector, horizon, kwargs) in tasks.items():
        env_id = f"{NAMESPACE}/{name}-v0"
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=f"{pkg}.{single}",
            vector_entry_point=f"{pkg}.{vector}",
            max_episode_steps=horizon,
            kwargs=dict(kwargs),
        )


def register() -> None:
    """Register the MuJoCo locomotion ids and DoubleInvertedPendulum (with its -LS, -NO, -SI
    variants); safe to call twice."""
    register_tasks(TASKS)
