"""rllab MuJoCo tasks: rewards, terminations and observations against independent oracles.

The oracles read the simulator (``data.qpos``, ``qvel``, ``cfrc_ext``, ``com_subtree``,
``mj_objectVelocity`` body by body, joints found by name) and apply Duan et al.'s formulas
(shared/reference duan2016.md), never the env's own helpers.
"""

from __future__ import annotations

import copy
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator

mujoco = pytest.importorskip("mujoco")

import policylab.envs  # noqa: E402,F401  (registers the ids)
from policylab.envs.rllab import locomotion  # noqa: E402
from policylab.envs.rllab.double_pendulum import DoubleInvertedPendulumEnv  # noqa: E402
from policylab.envs.vector import NativeBackend, VecEnv  # noqa: E402
from policylab.envs.wrappers import (  # noqa: E402
    LimitedSensors,
    NoisyDelayed,
    SystemIdentification,
)
from policylab.errors import EnvError  # noqa: E402

# task -> (obs size, actuator count, rllab ctrl high per actuator, frame skip × timestep)
SPEC = {
    "DoubleInvertedPendulum": (11, 1, [1.0], 0.02),
    "Swimmer": (13, 2, [50.0] * 2, 0.05),
    "Hopper": (20, 3, [200.0] * 3, 0.02),
    "Walker2d": (21, 6, [150.0, 100.0, 100.0, 150.0, 100.0, 100.0], 0.005),
    "HalfCheetah": (20, 6, [1.0] * 6, 0.01),
    "Ant": (125, 8, [150.0] * 8, 0.02),
    "SimpleHumanoid": (102, 10, [100.0] * 6 + [20.0] * 4, 0.01),
    "Humanoid": (142, 21, [0.4] * 21, 0.008),
}
TASKS = list(SPEC)


def make(task: str) -> gym.Env:
    return gym.make(f"rllab/{task}-v0").unwrapped


def qadr(m, name: str) -> tuple[int, int]:
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
    return int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])


def comvel_oracle(m, d, body: str = "torso") -> np.ndarray:
    """rllab's mujoco_py body_comvels: Σ mass · mj_objectVelocity over the subtree / mass."""
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
    tot, mass = np.zeros(3), 0.0
    for j in range(m.nbody):
        k = j
        while k not in (0, b):
            k = m.body_parentid[k]
        if k != b:
            continue
        v = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, j, v, 0)
        tot += m.body_mass[j] * v[3:]
        mass += m.body_mass[j]
    return tot / mass


def torso_com(m, d) -> np.ndarray:
    return d.subtree_com[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")].copy()


def rllab_order(m, d, names):
    """qpos and qvel in rllab's joint order (joint names listed in that order)."""
    qp = np.concatenate([[d.qpos[qadr(m, n)[0]]] for n in names])
    qv = np.concatenate([[d.qvel[qadr(m, n)[1]]] for n in names])
    return qp, qv


def oracle(task: str, m, d, ctrl: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """(obs, reward, terminated) from the simulator state after a step, Duan et al.'s formulas."""
    hi = np.array(SPEC[task][2])
    a_s = np.sum(np.square(ctrl / hi))
    if task == "DoubleInvertedPendulum":
        tip = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")]
        x, y = tip[0], tip[2]
        v1, v2 = d.qvel[1], d.qvel[2]
        obs = np.concatenate(
            [
                d.qpos[:1],
                np.sin(d.qpos[1:]),
                np.cos(d.qpos[1:]),
                np.clip(d.qvel, -10, 10),
                np.clip(d.qfrc_constraint, -10, 10),
            ]
        )
        return obs, 10 - 0.01 * x**2 - (y - 2) ** 2 - 1e-3 * v1**2 - 5e-3 * v2**2, y <= 1
    comvel = comvel_oracle(m, d)
    vx = comvel[0]
    com = torso_com(m, d)
    if task == "Swimmer":
        obs = np.concatenate([d.qpos, d.qvel, com])
        return obs, vx - 0.5 * 1e-2 * a_s, False
    if task == "Hopper":
        names = ["rootz", "rootx", "rooty", "thigh_joint", "leg_joint", "foot_joint"]
        qp, qv = rllab_order(m, d, names)
        fc = np.array([d.qfrc_constraint[qadr(m, n)[1]] for n in names])
        obs = np.concatenate([qp[:1], qp[2:], np.clip(qv, -10, 10), np.clip(fc, -10, 10), com])
        state = np.concatenate([qp, qv])
        alive = (np.abs(state[3:]) < 100).all() and qp[0] > 0.7 and abs(qp[2]) < 0.2
        return obs, vx + 1 - 0.5 * 0.01 * a_s, not alive
    if task == "Walker2d":
        names = [
            "rootz",
            "rootx",
            "rooty",
            "thigh_joint",
            "leg_joint",
            "foot_joint",
            "thigh_left_joint",
            "leg_left_joint",
            "foot_left_joint",
        ]
        qp, qv = rllab_order(m, d, names)
        obs = np.concatenate([qp, qv, com])
        alive = 0.8 < qp[0] < 2.0 and -1.0 < qp[2] < 1.0
        return obs, vx - 0.5 * 1e-2 * a_s, not alive
    if task == "HalfCheetah":
        obs = np.concatenate([d.qpos[1:], d.qvel, com])
        return obs, vx - 0.05 * np.sum(ctrl**2), False
    if task == "Ant":
        cf = np.clip(d.cfrc_ext, -1, 1)
        xmat = d.xmat[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")]
        obs = np.concatenate([d.qpos, d.qvel, cf.ravel(), xmat, com])
        rew = vx - 0.5 * 1e-2 * a_s - 0.5 * 1e-3 * np.sum(cf**2) + 0.05
        return obs, rew, not (0.2 <= d.qpos[2] <= 1.0)
    if task in ("SimpleHumanoid", "Humanoid"):
        cf = np.clip(d.cfrc_ext, -1, 1)
        obs = np.concatenate([d.qpos, d.qvel, cf.ravel(), com])
        rew = (
            vx
            + 0.2
            - 0.5 * 1e-3 * a_s
            - 0.5 * 1e-5 * np.sum(cf**2)
            - 0.5 * 1e-2 * np.sum(comvel[1:] ** 2)
        )
        return obs, rew, bool(d.qpos[2] < 0.8 or d.qpos[2] > 2.0)
    raise AssertionError(task)


@pytest.mark.parametrize("task", TASKS)
def test_spaces_and_model_settings(task: str) -> None:
    obs_dim, nu, hi, dt = SPEC[task]
    env = make(task)
    assert env.observation_space.shape == (obs_dim,)
    assert env.action_space.shape == (nu,)
    assert (env.action_space.low == -1).all() and (env.action_space.high == 1).all()
    m = env.venv.model
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], hi)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 0], -np.array(hi))
    assert m.opt.timestep * env.venv.frame_skip == pytest.approx(dt)
    assert gym.spec(f"rllab/{task}-v0").max_episode_steps == 500


@pytest.mark.parametrize("task", TASKS)
def test_reward_termination_observation_against_oracle(task: str) -> None:
    env = make(task)
    rng = np.random.default_rng(1)
    checked = ended = 0
    env.reset(seed=3)
    for _ in range(60):
        a = rng.uniform(-1.3, 1.3, env.action_space.shape)  # some outside [-1, 1]: clipped
        obs, rew, term, trunc, _ = env.step(a)
        d, m = env.data, env.venv.model
        hi = np.array(SPEC[task][2])
        ctrl = np.clip(-hi + (a + 1) * hi, -hi, hi)  # lo + (a + 1)(hi - lo)/2, clipped
        np.testing.assert_allclose(d.ctrl, ctrl, rtol=1e-12, atol=1e-12)
        o, r, t = oracle(task, m, d, ctrl)
        np.testing.assert_allclose(obs, o, rtol=1e-9, atol=1e-9)
        assert rew == pytest.approx(r, rel=1e-9, abs=1e-9)
        assert term == t and not trunc
        checked += 1
        if term:
            ended += 1
            env.reset()
    assert checked == 60
    if task in ("DoubleInvertedPendulum", "Hopper"):
        assert ended > 0  # random actions end these quickly: termination was exercised


@pytest.mark.parametrize("task", TASKS)
def test_reset_noise_statistics(task: str) -> None:
    venv = make(task).venv
    venv_n = type(venv)(num_envs=200)
    venv_n.reset_arrays(seed=0)
    qpos = venv_n.f["qpos"]
    qvel = venv_n.f["qvel"]
    if task == "DoubleInvertedPendulum":  # rllab: link 1 at (U - 0.5)·40°, the rest at rest
        half = 20 / 180 * np.pi
        assert np.abs(qpos[:, 1]).max() <= half and np.abs(qpos[:, 1]).max() > 0.9 * half
        assert np.abs(qpos[:, 1]).mean() == pytest.approx(half / 2, rel=0.1)
        assert (qpos[:, [0, 2]] == 0).all() and (qvel == 0).all()
        return
    init = venv.init_qpos
    dq = (qpos - init).ravel()
    assert dq.std() == pytest.approx(0.01, rel=0.06) and abs(dq.mean()) < 1e-3
    assert qvel.std() == pytest.approx(0.1, rel=0.06) and abs(qvel.mean()) < 1e-2


def test_humanoid_models() -> None:
    full = make("Humanoid").venv.model
    names = [full.joint(i).name for i in range(full.njnt)]
    assert names[7:10] == ["right_knee", "right_ankle_y", "right_ankle_x"]
    assert (full.nq, full.nv, full.nu, full.nbody) == (28, 27, 21, 14)
    simple = make("SimpleHumanoid").venv.model
    assert (simple.nq, simple.nv, simple.nu) == (17, 16, 10)
    assert simple.opt.timestep == 0.01 and full.opt.timestep == 0.002


def test_simple_humanoid_is_rllabs_body_tree() -> None:
    """rllab's 11 bodies (the pelvis one rigid body holding both waist capsules), its stated
    inertias, and contacts from the floor's 0.1 m margin at the initial pose (rllab's feet and
    shins touch within it; with Gymnasium's 0.001 m floor margin they would not)."""
    import mujoco

    from policylab.envs.rllab.humanoid import SIMPLE_INERTIALS

    m = make("SimpleHumanoid").venv.model
    names = [m.body(i).name for i in range(m.nbody)]
    assert names == ["world", "torso", "pelvis", "right_thigh", "right_shin", "right_foot",
                     "left_thigh", "left_shin", "left_foot", "right_upper_arm",
                     "left_upper_arm"]  # fmt: skip
    pelvis = m.body("pelvis").id
    assert {m.geom(g).name for g in np.flatnonzero(m.geom_bodyid == pelvis)} == {"lwaist", "butt"}
    for name, (mass, ipos, _, inertia) in SIMPLE_INERTIALS.items():
        b = m.body(name).id
        assert m.body_mass[b] == pytest.approx(mass)
        np.testing.assert_allclose(m.body_ipos[b], ipos, atol=1e-9)
        np.testing.assert_allclose(np.sort(m.body_inertia[b]), np.sort(inertia), rtol=1e-6)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    touching = {m.geom(d.contact[i].geom2).name for i in range(d.ncon)}
    assert touching == {"right_shin1", "right_foot", "left_shin1", "left_foot"}


def test_ant_resets_from_init_qpos() -> None:
    venv = make("Ant").venv
    np.testing.assert_array_equal(
        venv.init_qpos, [0, 0, 0.55, 1, 0, 0, 0, 0, 1, 0, -1, 0, -1, 0, 1]
    )


def _rollout(env_vec, actions):
    out = []
    for a in actions:
        out.append(tuple(np.array(x) for x in env_vec.step_arrays(a)))
    return out


PO = ["DoubleInvertedPendulum-LS", "DoubleInvertedPendulum-NO", "DoubleInvertedPendulum-SI"]


def vector_of(name: str, n: int, **kw):
    spec = gym.spec(f"rllab/{name}-v0")
    cls = load_env_creator(spec.vector_entry_point)
    return cls(num_envs=n, **{**spec.kwargs, **kw})


@pytest.mark.parametrize("name", TASKS + PO)
def test_vector_equals_single_copies_and_state_roundtrip(name: str) -> None:
    n, T = 3, 40
    rng = np.random.default_rng(0)
    nu = SPEC[name.split("-")[0]][1]
    acts = [rng.uniform(-1, 1, (n, nu)).astype(np.float32) for _ in range(2 * T)]
    venv = vector_of(name, n, max_episode_steps=25)
    obs0 = venv.reset_arrays(seed=10)
    steps = _rollout(venv, acts[:T])
    # single copies, one by one, reset with seed + i, reset again where the vector copy ended
    for i in range(n):
        env = gym.make(f"rllab/{name}-v0", max_episode_steps=25)
        o, _ = env.reset(seed=10 + i)
        np.testing.assert_array_equal(o, obs0[i])
        for t in range(T):
            o, r, term, trunc, _ = env.step(acts[t][i])
            vo, vr, vterm, vtrunc, vfinal = steps[t]
            np.testing.assert_array_equal(o, vfinal[i])
            assert r == vr[i] and term == vterm[i] and trunc == vtrunc[i]
            if term or trunc:
                o, _ = env.reset()
                np.testing.assert_array_equal(o, vo[i])
    # exact save / restore: the continuation replays bit for bit, resets included
    arrays, meta = venv.get_state_arrays()
    cont = _rollout(venv, acts[T:])
    again = vector_of(name, n, max_episode_steps=25)
    again.set_state_arrays(arrays, meta)
    for x, y in zip(cont, _rollout(again, acts[T:])):
        for a, b in zip(x, y):
            np.testing.assert_array_equal(a, b)
    # same seed, same trajectories
    v2 = vector_of(name, n, max_episode_steps=25)
    np.testing.assert_array_equal(v2.reset_arrays(seed=10), obs0)
    for x, y in zip(steps, _rollout(v2, acts[:T])):
        for a, b in zip(x, y):
            np.testing.assert_array_equal(a, b)


def _venv(name: str, n: int, **kw) -> VecEnv:
    return VecEnv(NativeBackend(vector_of(name, n, **kw)), env_id=f"rllab/{name}-v0")


def _steps(v: VecEnv, acts) -> list:
    return [v.step(a) for a in acts]


def test_po_variants_match_the_generic_wrappers() -> None:
    rng = np.random.default_rng(4)
    acts = [rng.uniform(-1, 1, (4, 1)) for _ in range(60)]
    assert gym.spec("rllab/DoubleInvertedPendulum-LS-v0").max_episode_steps == 100
    # LS: the first five entries (x, sin θ1, sin θ2, cos θ1, cos θ2), as LimitedSensors keeps
    ls, ref = (
        _venv("DoubleInvertedPendulum-LS", 4),
        LimitedSensors(_venv("DoubleInvertedPendulum", 4, max_episode_steps=100), keep=range(5)),
    )
    np.testing.assert_array_equal(ls.reset(seed=0), ref.reset(seed=0))
    for x, y in zip(_steps(ls, acts), _steps(ref, acts)):
        np.testing.assert_array_equal(x.obs, y.obs)
        np.testing.assert_array_equal(x.rew, y.rew)
    # NO without noise: the 3-step zero-filled action FIFO of NoisyDelayed
    no = _venv("DoubleInvertedPendulum-NO", 4, obs_noise=0.0)
    ref = NoisyDelayed(_venv("DoubleInvertedPendulum", 4, max_episode_steps=100), 0.0, 3)
    np.testing.assert_array_equal(no.reset(seed=0), ref.reset(seed=0))
    ended = 0
    for x, y in zip(_steps(no, acts), _steps(ref, acts)):
        np.testing.assert_array_equal(x.obs, y.obs)
        np.testing.assert_array_equal(x.rew, y.rew)
        ended += int(x.terminated.sum())
    assert ended > 0  # the FIFO was cleared at resets too


def test_no_noise_statistics() -> None:
    n = 64
    noisy = _venv("DoubleInvertedPendulum-NO", n)
    clean = _venv("DoubleInvertedPendulum-NO", n, obs_noise=0.0)
    diffs = [noisy.reset(seed=0) - clean.reset(seed=0)]
    for _ in range(8):  # the first episode: the noise is the only difference
        a = np.zeros((n, 1))
        t1, t2 = noisy.step(a), clean.step(a)
        assert not (t1.terminated | t2.terminated).any()
        diffs.append(t1.obs - t2.obs)
    d = np.concatenate(diffs).ravel()
    assert d.std() == pytest.approx(0.1, rel=0.05) and abs(d.mean()) < 0.005


def test_si_redraws_pole_lengths_at_every_reset() -> None:
    venv = vector_of("DoubleInvertedPendulum-SI", 8)
    venv.reset_arrays(seed=0)
    first = venv.physical_params
    lo, hi = venv.param_ranges["pole1_length"]
    assert (lo, hi) == pytest.approx((0.5, 1.0))
    for i in range(8):  # the model follows the draw: tip height of the upright pendulum
        m, d = venv.models[i], mujoco.MjData(venv.models[i])
        mujoco.mj_forward(m, d)
        tip = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")]
        assert tip[2] == pytest.approx(first["pole1_length"][i] + first["pole2_length"][i])
    venv.reset_arrays()
    second = venv.physical_params
    assert not np.allclose(first["pole1_length"], second["pole1_length"])
    many = vector_of("DoubleInvertedPendulum-SI", 300)
    many.reset_arrays(seed=1)
    p = np.concatenate(list(many.physical_params.values()))
    assert p.min() >= lo and p.max() <= hi
    assert p.mean() == pytest.approx(0.75, abs=0.02)  # 0.6 + E[U(-0.1, 0.4)]
    # the wrappers' protocol switches the plain task to redrawing
    si = SystemIdentification(_venv("DoubleInvertedPendulum", 4))
    si.reset(seed=0)
    assert np.ptp(si.params["pole1_length"]) > 0


@pytest.mark.parametrize("task", TASKS)
def test_physics_is_plain_mj_step(task: str) -> None:
    """The env's stepping (first substep reusing the previous stages) is frame skip × mj_step."""
    venv = vector_of(task, 2, max_episode_steps=None, autoreset=False)
    venv.reset_arrays(seed=5)
    m = venv.model
    ref = [copy.copy(d) for d in venv.datas]
    rng = np.random.default_rng(6)
    for _ in range(30):
        a = rng.uniform(-1, 1, (2, m.nu))
        venv.step_arrays(a)
        for i, d in enumerate(ref):
            d.ctrl[:] = venv.ctrl_low + (a[i] + 1) * venv.ctrl_half
            for _ in range(venv.frame_skip):
                mujoco.mj_step(m, d)
            np.testing.assert_array_equal(venv.datas[i].qpos, d.qpos)
            np.testing.assert_array_equal(venv.datas[i].qvel, d.qvel)
            np.testing.assert_array_equal(venv.datas[i].qacc_warmstart, d.qacc_warmstart)


@pytest.mark.parametrize("name", ["Hopper", "DoubleInvertedPendulum-SI"])
def test_pickle_and_deepcopy_continue_identically(name: str) -> None:
    import pickle

    venv = vector_of(name, 3)
    venv.reset_arrays(seed=0)
    rng = np.random.default_rng(3)
    nu = SPEC[name.split("-")[0]][1]
    acts = [rng.uniform(-1, 1, (3, nu)) for _ in range(30)]
    for a in acts[:5]:
        venv.step_arrays(a)
    clones = [pickle.loads(pickle.dumps(venv)), copy.deepcopy(venv)]
    for a in acts[5:]:
        want = venv.step_arrays(a)
        for c in clones:
            for x, y in zip(c.step_arrays(a), want):
                np.testing.assert_array_equal(x, y)


def test_subset_continues_like_the_full_env() -> None:
    venv = locomotion.HopperVectorEnv(num_envs=4)
    venv.reset_arrays(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(3):
        venv.step_arrays(rng.uniform(-1, 1, (4, 3)))
    sub = venv.subset(np.array([1, 3]))
    a = rng.uniform(-1, 1, (4, 3))
    full = venv.step_arrays(a)
    part = sub.step_arrays(a[[1, 3]])
    np.testing.assert_array_equal(part[4], full[4][[1, 3]])
    np.testing.assert_array_equal(part[1], full[1][[1, 3]])


def test_vecenv_rescales_and_nan_raises_clearly(
    tmp_path: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its divergence warning to ./MUJOCO_LOG.TXT
    v = VecEnv(NativeBackend(locomotion.HopperVectorEnv(num_envs=2)), env_id="rllab/Hopper-v0")
    v.reset(seed=0)
    v.step(np.full((2, 3), 0.5))
    np.testing.assert_allclose(v.backend.env.datas[0].ctrl, 100.0)  # 0.5 of ±200
    with pytest.raises(EnvError, match="NaN or infinite"):
        v.step(np.full((2, 3), np.nan))
    env = locomotion.HalfCheetahVectorEnv(num_envs=2)
    env.reset_arrays(seed=0)
    env.datas[1].qvel[0] = np.inf
    with pytest.raises(EnvError, match="environment copy 1 .*NaN or infinite"):
        env.step_arrays(np.zeros((2, 6)))


def test_make_vec_gives_the_same_transitions_as_the_native_backend() -> None:
    """``make_vec`` (whichever backend it picks for the id) replays the native vector env."""
    from policylab.envs import make_vec

    v1 = make_vec("rllab/Hopper-v0", 3, seed=0)
    v2 = VecEnv(NativeBackend(locomotion.HopperVectorEnv(num_envs=3)), env_id="rllab/Hopper-v0",
                seed=0)  # fmt: skip
    np.testing.assert_array_equal(v1.reset(), v2.reset())
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(40):
        a = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        t1, t2 = v1.step(a), v2.step(a)
        for x, y in zip(t1, t2):
            np.testing.assert_array_equal(x, y)
        ended += int(t1.terminated.sum())
    assert ended > 0


def test_missing_mujoco_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(EnvError, match=r"pip install policylab\[mujoco\]"):
        locomotion.SwimmerVectorEnv(num_envs=1)


def test_ids_are_lazy_and_check_env_passes() -> None:
    # entry points are strings, so registering imports nothing of the tasks' physics
    spec = gym.spec("rllab/Swimmer-v0")
    assert isinstance(spec.entry_point, str) and isinstance(spec.vector_entry_point, str)
    code = "import sys, policylab.envs; assert 'mujoco' not in sys.modules, 'mujoco imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
    from gymnasium.utils.env_checker import check_env

    for task in TASKS + PO:
        check_env(make(task), skip_render_check=True)
    assert isinstance(make("DoubleInvertedPendulum"), DoubleInvertedPendulumEnv)


def test_si_pole_lengths_rewritten_in_place_equal_the_compiled_model() -> None:
    """``set_pole_lengths`` on a copy of the nominal model gives the numbers MuJoCo's compiler
    gives for the edited XML, in every array of the model, and the same trajectory."""
    from policylab.envs.rllab.double_pendulum import build_pendulum, set_pole_lengths

    rng = np.random.default_rng(0)
    nominal = build_pendulum()
    for pole1, pole2 in [(0.5, 1.0), (1.0, 0.5), *rng.uniform(0.5, 1.0, (3, 2))]:
        want = build_pendulum(float(pole1), float(pole2))
        got = copy.copy(nominal)
        set_pole_lengths(got, float(pole1), float(pole2), mujoco.MjData(got), nominal)
        for name in dir(want):
            x = getattr(want, name, None)
            if isinstance(x, np.ndarray) and not name.startswith("_"):
                np.testing.assert_allclose(getattr(got, name), x, rtol=1e-12, atol=1e-15,
                                           err_msg=name)  # fmt: skip
        dw, dg = mujoco.MjData(want), mujoco.MjData(got)
        dw.qpos[1] = dg.qpos[1] = 0.2
        for t in range(200):
            dw.ctrl[:] = dg.ctrl[:] = np.sin(0.1 * t)
            mujoco.mj_step(want, dw)
            mujoco.mj_step(got, dg)
        np.testing.assert_allclose(dg.qpos, dw.qpos, rtol=1e-9, atol=1e-9)
    # the nominal model is untouched and a re-draw never reaches another copy's model
    np.testing.assert_array_equal(nominal.body_mass, build_pendulum().body_mass)
    venv = vector_of("DoubleInvertedPendulum-SI", 4)
    venv.reset_arrays(seed=0)
    assert len({id(m) for m in venv.models}) == 4 and venv.model not in venv.models
    part = venv.subset(np.array([1, 2]))
    before = part.models[0].body_mass.copy()
    venv.reset_arrays(seed=9)  # the parent re-draws copy 1: the subset's model stays as it was
    np.testing.assert_array_equal(part.models[0].body_mass, before)
