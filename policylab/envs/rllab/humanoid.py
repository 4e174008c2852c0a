"""rllab's Simple Humanoid and Full Humanoid (``simple_humanoid_env.py``, ``humanoid_env.py``).

Both use rllab's ``SimpleHumanoidEnv`` step: obs ``qpos + qvel + clip(cfrc_ext, ±1) + torso COM``,
reward ``comvel_x + 0.2 − 0.5·1e-3‖a/s‖² − 0.5·1e-5‖clip(cfrc_ext, ±1)‖² −
0.5·1e-2‖(comvel_y, comvel_z)‖²`` (alive bonus 0.2 on every step), ends when the torso's
``z < 0.8`` or ``z > 2.0``; resets qpos0 + N(0, 0.01²), qvel N(0, 0.1²); horizon 500.

Both models are built from Gymnasium's ``humanoid.xml`` with ``mujoco.MjSpec``:

**Full Humanoid** (rllab's ``humanoid.xml``: 0.002 s RK4 × frame skip 4, PGS, 21 motors ±0.4).
Edits: time step 0.003 → 0.002; ankle joints added to both feet (``ankle_y`` then ``ankle_x``,
rllab's axes, ranges ±50°, stiffness 4 and 1, armature 0.0008 and 0.0006), each foot's sphere
replaced by rllab's two 0.027 m capsules, the foot body at −0.39 m instead of −0.45 m; motors in
rllab's order with rllab's gears (abdomen 200, hip x/z 200, hip y 600, knee 400, ankles 100,
shoulders 100, elbows 200; Gymnasium: 100/300/200/25, no ankles); contact ``solimp`` (0.8, 0.8,
0.01) and the floor's MuJoCo-default friction (1, 0.005, 0.0001; Gymnasium 1, 0.1, 0.1). The
observation has rllab's 142 entries (qpos 28, qvel 27, 14 × 6 contact forces, COM 3).
Remaining differences: Gymnasium's 20 × 20 floor (rllab 40 × 40; drawing only).

**Simple Humanoid** has no Gymnasium model; rllab's is the full humanoid with the abdomen, the
hips' z rotation, the ankles and the lower arms removed (10 motors: hips x/y and knees ±100,
shoulders ±20, gear 1), 0.01 s RK4, frame skip 1 (rllab's ``simple_humanoid.xml`` declares no
frame skip; duan2016.md's table says 4), MuJoCo's default solver (the file names none). Built
here from Gymnasium's humanoid: the abdomen and hip-z joints and both lower-arm bodies deleted;
Gymnasium's pelvis fused into its lower waist (``MjsBody.to_frame``) so that one rigid
``pelvis`` holds the ``lwaist`` and ``butt`` capsules and the thighs, placed where rllab puts
it — 11 bodies as rllab's, so 66 contact-force entries and 102 observation entries; rllab's
explicit inertias for the torso, pelvis, thighs, shins and upper arms; its capsule sizes where
they differ (thighs 0.065 m, shins and upper arms longer, the upper waist centred); the knee
pivot at 0.05 m; the shoulders' axes in rllab's order; its joint ranges, stiffness, armature 1
and damping 1 on every hinge, joint margins 0.01, and its default geom class on every geom,
the floor included (condim 3, margin 0.1, friction 1 / 0.5 / 0.5, no self-collision).
Checked against rllab's own file compiled by the same MuJoCo (not shipped here): every model
array that enters the dynamics is equal, and 3 × 300 steps under random torques agree to 1e-13.
Remaining differences: the floor's size (drawing only) and the MuJoCo version (rllab ran 1.31).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from policylab.envs.rllab.locomotion import _Locomotion
from policylab.envs.rllab.mujoco_vec import (
    RllabMujocoEnv,
    gymnasium_asset,
    import_mujoco,
)

FULL_MOTORS = (  # rllab's humanoid.xml actuator order and gears
    ("abdomen_y", 200), ("abdomen_z", 200), ("abdomen_x", 200),
    ("right_hip_x", 200), ("right_hip_z", 200), ("right_hip_y", 600), ("right_knee", 400),
    ("right_ankle_x", 100), ("right_ankle_y", 100),
    ("left_hip_x", 200), ("left_hip_z", 200), ("left_hip_y", 600), ("left_knee", 400),
    ("left_ankle_x", 100), ("left_ankle_y", 100),
    ("right_shoulder1", 100), ("right_shoulder2", 100), ("right_elbow", 200),
    ("left_shoulder1", 100), ("left_shoulder2", 100), ("left_elbow", 200),
)  # fmt: skip
SIMPLE_MOTORS = (  # rllab's simple_humanoid.xml actuator order and control ranges (gear 1)
    ("right_hip_x", 100.0), ("right_hip_y", 100.0), ("right_knee", 100.0),
    ("left_hip_x", 100.0), ("left_hip_y", 100.0), ("left_knee", 100.0),
    ("right_shoulder1", 20.0), ("right_shoulder2", 20.0),
    ("left_shoulder1", 20.0), ("left_shoulder2", 20.0),
)  # fmt: skip
# joint -> (range low, high in radians, stiffness) of rllab's simple humanoid
SIMPLE_JOINTS = {
    "right_hip_x": (-0.15, 0.0872665, 10.0),
    "left_hip_x": (-0.15, 0.0872665, 10.0),
    "right_hip_y": (-1.91986, 0.174533, 20.0),
    "left_hip_y": (-1.91986, 0.174533, 20.0),
    "right_knee": (-1.3, -0.0349066, 0.0),
    "left_knee": (-1.3, -0.0349066, 0.0),
    "right_shoulder1": (-1.0472, 0.785398, 1.0),
    "left_shoulder1": (-1.0472, 0.785398, 1.0),
    "right_shoulder2": (-0.785398, 0.785398, 1.0),
    "left_shoulder2": (-0.785398, 0.785398, 1.0),
}


def _spec() -> Any:
    return import_mujoco().MjSpec.from_file(gymnasium_asset("humanoid.xml"))


def _set_motors(spec: Any, motors: tuple[tuple[str, float], ...], ctrl: Any) -> None:
    """Replace the actuators by motors on ``motors`` (joint, gear) with ranges ``ctrl``."""
    mj = import_mujoco()
    for a in list(spec.actuators):
        spec.delete(a)
    for (joint, gear), (lo, hi) in zip(motors, ctrl):
        spec.add_actuator(
            name=joint,
            target=joint,
            trntype=mj.mjtTrn.mjTRN_JOINT,
            gear=[gear, 0, 0, 0, 0, 0],
            ctrlrange=[lo, hi],
            ctrllimited=mj.mjtLimited.mjLIMITED_TRUE,
        )


def build_full_humanoid() -> Any:
    """Gymnasium's humanoid with rllab's ankles, feet, gears, time step and contact settings."""
    mj = import_mujoco()
    spec = _spec()
    spec.option.timestep = 0.002
    for side, sgn in (("right", -1.0), ("left", 1.0)):
        foot = spec.body(f"{side}_foot")
        for g in list(foot.geoms):
            spec.delete(g)
        foot.pos = [0, 0, -0.39]
        foot.add_joint(
            name=f"{side}_ankle_y", type=mj.mjtJoint.mjJNT_HINGE, pos=[0, 0, 0.08],
            axis=[0, 1, 0], range=[-50, 50], stiffness=4, armature=0.0008,
            limited=mj.mjtLimited.mjLIMITED_TRUE,
        )  # fmt: skip
        foot.add_joint(
            name=f"{side}_ankle_x", type=mj.mjtJoint.mjJNT_HINGE, pos=[0, 0, 0.04],
            axis=[1, 0, 0.5], range=[-50, 50], stiffness=1, armature=0.0006,
            limited=mj.mjtLimited.mjLIMITED_TRUE,
        )  # fmt: skip
        for y0, y1 in ((0.02 * sgn, 0.04 * sgn), (0.0, -0.02 * sgn)):
            foot.add_geom(
                name=f"{side}_foot_cap{1 if y0 else 2}", type=mj.mjtGeom.mjGEOM_CAPSULE,
                fromto=[-0.07, y0, 0, 0.14, y1, 0], size=[0.027, 0, 0],
            )  # fmt: skip
    _set_motors(spec, FULL_MOTORS, [(-0.4, 0.4)] * len(FULL_MOTORS))
    m = spec.compile()
    m.geom_solimp[:, :3] = (0.8, 0.8, 0.01)
    m.geom_solref[:] = (0.02, 1.0)
    floor = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "floor")
    m.geom_friction[floor] = (1.0, 0.005, 0.0001)
    return m


# rllab's simple_humanoid.xml states each body's inertia: body -> (mass, ipos, iquat, diaginertia)
SIMPLE_INERTIALS = {
    "torso": (8.32208, (0, 0, 0.0403624), (1, 0, 0, 0), (0.159056, 0.147471, 0.0330627)),
    "pelvis": (7.88854, (-0.0148387, 0, 0.0387097), (0.997805, 0, 0.0662273, 0),
               (0.0795697, 0.0619562, 0.0449816)),
    "right_thigh": (5.37761, (0, 0.005, -0.17), (0.999892, 0.0147011, 0, 0),
                    (0.0792387, 0.0792387, 0.0113602)),
    "left_thigh": (5.37761, (0, -0.005, -0.17), (0.999892, -0.0147011, 0, 0),
                   (0.0792387, 0.0792387, 0.0113602)),
    "right_shin": (3.10016, (0, 0, -0.181), (1, 0, 0, 0), (0.045501, 0.045501, 0.00372174)),
    "left_shin": (3.10016, (0, 0, -0.181), (1, 0, 0, 0), (0.045501, 0.045501, 0.00372174)),
    "right_upper_arm": (1.59406, (0.08, -0.08, -0.08), (0.888074, -0.325058, -0.325058, 0),
                        (0.0139972, 0.0139972, 0.00127525)),
    "left_upper_arm": (1.59406, (0.08, 0.08, -0.08), (0.888074, 0.325058, -0.325058, 0),
                       (0.0139972, 0.0139972, 0.00127525)),
}  # fmt: skip
# geoms whose shape or place differs from Gymnasium's: geom -> (size, pos, quat), rllab's values
SIMPLE_GEOMS = {
    "uwaist": ((0.06, 0.06), (0, 0, -0.12), (0.707107, 0.707107, 0, 0)),
    "lwaist": ((0.06, 0.06), (0, 0, 0.15), (0.707107, 0.707107, 0, 0)),
    "right_thigh1": ((0.065, 0.170074), (0, 0.005, -0.17), (0.999892, 0.0147011, 0, 0)),
    "left_thigh1": ((0.065, 0.170074), (0, -0.005, -0.17), (0.999892, -0.0147011, 0, 0)),
    "right_shin1": ((0.049, 0.181), (0, 0, -0.181), (1, 0, 0, 0)),
    "left_shin1": ((0.049, 0.181), (0, 0, -0.181), (1, 0, 0, 0)),
    "right_uarm1": ((0.04, 0.2), (0.08, -0.08, -0.08), (0.888074, -0.325058, -0.325058, 0)),
    "left_uarm1": ((0.04, 0.2), (0.08, 0.08, -0.08), (0.888074, 0.325058, -0.325058, 0)),
}  # fmt: skip


def _simple_body_tree(spec: Any) -> None:
    """Gymnasium's torso → lwaist → pelvis chain becomes rllab's torso → pelvis: the pelvis is
    fused into the lower waist (one rigid body holding the ``lwaist`` and ``butt`` capsules and
    the thighs, as rllab's pelvis does), renamed and placed where rllab puts its pelvis."""
    spec.delete(spec.joint("abdomen_x"))  # the pelvis's only joint: it must be static to fuse
    frame = spec.body("pelvis").to_frame()  # its geoms and children now hang in this frame
    frame.pos, frame.quat = [0, 0, 0], [1, 0, 0, 0]  # rllab's pelvis frame is the body's own
    pelvis = spec.body("lwaist")
    pelvis.name = "pelvis"
    pelvis.pos, pelvis.quat = [0, 0, -0.425], [0.999998, 0, -0.002, 0]  # relative to the torso


def build_simple_humanoid(add_sensors: Any = None) -> Any:
    """Gymnasium's humanoid cut down to rllab's simple humanoid (see the module docstring);
    ``add_sensors(spec)`` adds the engine's read-out sensors before compiling."""
    mj = import_mujoco()
    spec = _spec()
    if add_sensors is not None:
        add_sensors(spec)
    spec.option.timestep = 0.01
    spec.compiler.inertiafromgeom = mj.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO  # Gymnasium: true
    # rllab's file sets no solver: MuJoCo's defaults, as for its other models without one
    spec.option.solver = mj.mjtSolver.mjSOL_NEWTON
    spec.option.iterations = 100
    for j in ("abdomen_z", "abdomen_y", "right_hip_z", "left_hip_z"):
        spec.delete(spec.joint(j))
    for b in ("right_lower_arm", "left_lower_arm"):
        spec.delete(spec.body(b))
    _simple_body_tree(spec)
    for name, (mass, ipos, iquat, inertia) in SIMPLE_INERTIALS.items():
        body = spec.body(name)
        body.explicitinertial = True
        body.mass, body.ipos, body.iquat, body.inertia = mass, ipos, iquat, inertia
    for name, (size, pos, quat) in SIMPLE_GEOMS.items():
        geom = spec.geom(name)
        geom.fromto = [np.nan] * 6  # place it by size/pos/quat instead
        geom.size, geom.pos, geom.quat = [*size, 0], pos, quat
    for side, sgn in (("right", -1.0), ("left", 1.0)):
        spec.joint(f"{side}_knee").pos = [0, 0, 0.05]
        # Gymnasium's shoulder1 turns about rllab's shoulder2 axis and vice versa
        spec.joint(f"{side}_shoulder1").axis = [0, sgn * 0.707107, 0.707107]
        spec.joint(f"{side}_shoulder2").axis = [0.816497, -sgn * 0.408248, 0.408248]
    _set_motors(spec, tuple((j, 1.0) for j, _ in SIMPLE_MOTORS),
                [(-hi, hi) for _, hi in SIMPLE_MOTORS])  # fmt: skip
    m = spec.compile()
    for name, (lo, hi, k) in SIMPLE_JOINTS.items():
        j = mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, name)
        m.jnt_range[j] = (lo, hi)
        m.jnt_stiffness[j] = k
    m.jnt_margin[:] = 0.01
    hinges = m.jnt_type == mj.mjtJoint.mjJNT_HINGE
    dofs = m.jnt_dofadr[hinges]
    m.dof_armature[dofs] = 1.0
    m.dof_damping[dofs] = 1.0
    floor = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "floor")
    body_geoms = np.arange(m.ngeom) != floor
    m.geom_conaffinity[body_geoms] = 0
    m.geom_condim[:] = 3  # rllab's default geom class applies to its floor too
    m.geom_margin[:] = 0.1
    m.geom_friction[:] = (1.0, 0.5, 0.5)
    mj.mj_setConst(m, mj.MjData(m))  # the constants that depend on armature and masses
    return m


class _Humanoid(_Locomotion):
    """rllab's ``SimpleHumanoidEnv`` step (both humanoids)."""

    camera: ClassVar[dict[str, Any]] = {**_Locomotion.camera, "distance": 5.0}
    fields: ClassVar[tuple[str, ...]] = ("qpos", "qvel", "cfrc_ext", "subtree_com",
                                         "subtree_linvel")  # fmt: skip
    full_forward = True
    rne_post = True

    def _observe_fields(self, f: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
        n = f["qpos"].shape[0]
        cfrc = np.clip(f["cfrc_ext"], -1, 1).reshape(n, -1)
        return np.concatenate([f["qpos"], f["qvel"], cfrc, self.com(f)], axis=1)

    def _reward_done(
        self, f: dict[str, np.ndarray], ctrl: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        n = ctrl.shape[0]
        comvel = self.comvel(f)
        impact = 0.5 * 1e-5 * np.square(np.clip(f["cfrc_ext"], -1, 1)).reshape(n, -1).sum(1)
        vel_dev = 0.5 * 1e-2 * np.square(comvel[:, 1:]).sum(axis=1)
        rew = comvel[:, 0] + 0.2 - self.ctrl_cost(ctrl, 1e-3) - impact - vel_dev
        z = f["qpos"][:, 2]
        return rew, (z < 0.8) | (z > 2.0)


class SimpleHumanoidVectorEnv(_Humanoid):
    """Simple Humanoid: obs 102 (qpos 17, qvel 16, 11 × 6 contact forces, COM 3); 10 motors."""

    obs_dim = 102

    @classmethod
    def build_model(cls) -> Any:
        return build_simple_humanoid(cls.add_sensors)


class HumanoidVectorEnv(_Humanoid):
    """Full Humanoid: obs 142 (qpos 28, qvel 27, 14 × 6 contact forces, COM 3); 21 motors."""

    frame_skip = 4
    obs_dim = 142

    @classmethod
    def build_model(cls) -> Any:
        return build_full_humanoid()


class SimpleHumanoidEnv(RllabMujocoEnv):
    vector_class = SimpleHumanoidVectorEnv


class HumanoidEnv(RllabMujocoEnv):
    vector_class = HumanoidVectorEnv
