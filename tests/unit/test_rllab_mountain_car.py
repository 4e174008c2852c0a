"""Mountain Car's ported Box2D contact step against the ``Box2D`` package, backends, exact state.

Measured on the test machine (float64 port vs Box2D's float32; the same starts and actions):

- one step from Box2D's exact state (pose, velocities, fat AABB, contact list with feature ids
  and impulses): max |native − Box2D| 3.7e-4 over the 7,200 steps of all 120 runs below (this
  test takes every other run), random, energy-pumping and flying (the worst in ω of a car
  resting on two corners; median 1.7e-6, 99th percentile 5e-5);
- free-running, 50 steps, 120 runs (valley rocking under random actions; fast energy-pumping
  runs up the flanks, some leaving the track, on track widths 3 … 5): deviation of (x, y, angle,
  ẋ, ẏ, ω) at the 90th percentile of the runs (1e-4, 3e-5, 3e-4, 2e-4, 1e-4, 1e-3), in the
  worst run (7e-3, 3e-3, 0.06, 0.12, 0.53, 1.2): a fast run on the narrowest track whose car
  bounces on the steep flank; the one-step check holds along it, so this is float32 rounding
  amplified by the dynamics, not a step error. Over 100 steps the worst run reaches 3 rad/s in ω.

Tolerances (``mountain_car``): ``ONE_STEP_TOL`` 1e-3 (3x), ``TRAJECTORY_TOL`` (~2x the worst
run), ``TRAJECTORY_TOL_P90`` (~10x the 90th percentile).
"""

from __future__ import annotations

import platform
import sys

import numpy as np
import pytest

import policylab.envs  # noqa: F401  (registers rllab/ ids)
from policylab.envs.rllab import _contact as ct
from policylab.envs.rllab.basic import TASKS, native_class
from policylab.envs.rllab.mountain_car import (
    ONE_STEP_TOL,
    TRAJECTORY_TOL,
    TRAJECTORY_TOL_P90,
    MountainCarVectorEnv,
)
from policylab.envs.vector import NativeBackend, VecEnv
from policylab.errors import EnvError


def _mod():  # noqa: ANN202
    """The compiled contact code where numba is there (same floats as the reference), else it."""
    return ct.compiled() or ct


def _box2d_state(m: object) -> tuple:
    """Everything of Box2D's world that persists between steps, in the native layout."""
    c = m.bodies["cart"]
    st = np.array([*c.position, c.angle, *c.linearVelocity, c.angularVelocity, 0.0])
    a = m.world.contactManager.broadPhase.GetFatAABB(0)  # the car's proxy (created first)
    fat = np.array([*a.lowerBound, *a.upperBound])
    order, npts = np.zeros(ct.NE, np.int64), np.zeros(ct.NE, np.int64)
    cid, cimp = np.zeros((ct.NE, 2), np.int64), np.zeros((ct.NE, 4))
    contacts = [e.contact for e in c.contacts][::-1]  # pybox2d lists them oldest first
    for j, con in enumerate(contacts):
        k = order[j] = con.childIndexA
        npts[k] = con.manifold.pointCount
        for p, pt in enumerate(con.manifold.points):
            cid[k, p], cimp[k, p], cimp[k, 2 + p] = pt.id.key, pt.normalImpulse, pt.tangentImpulse
    return st, fat, order, len(contacts), npts, cid, cimp


def _native_step(mod: object, width: float, st: np.ndarray, contact: tuple, u: float) -> int:
    fat, order, ncon, npts, cid, cimp = contact
    scratch = (np.zeros((ct.NE, ct.MF_COLS)), np.zeros((ct.NE, ct.VC_COLS)),
               np.zeros((ct.NE, ct.T_COLS)), np.zeros(ct.NE, np.int64), np.zeros(6), np.zeros(26),
               np.zeros((3, 7)), np.zeros((2, 3), np.int64))
    return mod.step_copy(width, st, u, fat, order, ncon, npts, cid, cimp, *scratch)


def _runs() -> list[tuple[int, float, float, str]]:
    """(seed, width, start ẋ, policy): valley rocking, and fast runs over the flanks."""
    out = [(s, 4.0, float(np.random.default_rng(s).uniform(-1, 1)), "random") for s in range(60)]
    for s in range(60):
        rng = np.random.default_rng(1000 + s)
        width = 4.0 if s % 2 else float(rng.uniform(3.0, 5.0))
        out.append((1000 + s, width, float(rng.choice([-1, 1]) * rng.uniform(3.0, 5.5)), "pump"))
    return out


def _action(policy: str, rng: np.random.Generator, xdot: float) -> float:
    if policy == "random":
        return float(rng.uniform(-1, 1))
    return float(np.clip(np.sign(xdot) + 0.5 * rng.standard_normal(), -1, 1))  # energy pumping


def _follow(seed: int, width: float, v0: float, policy: str, steps: int,
            resync: bool) -> tuple[np.ndarray, int]:
    """|native − Box2D| per step, and how many steps the car flew (no contact point).

    ``resync``: each native step starts from Box2D's exact state (the one-step error); else the
    native run goes its own way from the same start.
    """
    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    pytest.importorskip("Box2D")
    mod = _mod()
    rng = np.random.default_rng(seed)
    m = bm.mountain_car(width)
    cart = m.bodies["cart"]
    cart.linearVelocity = (v0, 0.0)
    st = np.array([0.0, ct.START_Y, 0.0, v0, 0.0, 0.0, 0.0])
    fat, order = np.zeros(4), np.zeros(ct.NE, np.int64)
    npts, cid = np.zeros(ct.NE, np.int64), np.zeros((ct.NE, 2), np.int64)
    cimp = np.zeros((ct.NE, 4))
    ncon = mod.fresh_world(width, 0.0, ct.START_Y, 0.0, fat, order, npts, cid, cimp,
                           np.zeros((ct.NE, ct.T_COLS)))
    dev, flying = [], 0
    for t in range(steps):
        u = _action(policy, rng, float(cart.linearVelocity[0]))
        if resync and t > 0:
            st, fat, order, ncon, npts, cid, cimp = _box2d_state(m)
        ncon = _native_step(mod, width, st, (fat, order, ncon, npts, cid, cimp), u)
        bm.push(m, "cart", u)
        bm.step(m)
        ref = [*cart.position, cart.angle, *cart.linearVelocity, cart.angularVelocity]
        dev.append(np.abs(st[:6] - ref))
        flying += all(e.contact.manifold.pointCount == 0 for e in cart.contacts)
        if abs(cart.position[0]) > 0.5 * width - 0.1:  # the chain ends at ±W/2
            break
    return np.array(dev), flying


def test_one_native_step_from_box2ds_state_lands_on_box2ds_next_state() -> None:
    errs, flying = [], 0
    for seed, width, v0, policy in _runs()[::2]:
        dev, f = _follow(seed, width, v0, policy, 60, resync=True)
        errs.append(dev.max(axis=1))
        flying += f
    e = np.concatenate(errs)
    assert flying > 0  # the sample includes flight (and landings)
    assert e.max() < ONE_STEP_TOL, e.max()
    assert np.median(e) < 2e-5


def test_trajectories_follow_box2d_for_50_steps() -> None:
    per_run, flying = [], 0
    for run in _runs():
        dev, f = _follow(*run, steps=50, resync=False)
        per_run.append(dev.max(axis=0))
        flying += f
    per_run = np.array(per_run)
    assert flying > 0
    assert np.all(per_run.max(axis=0) < TRAJECTORY_TOL), per_run.max(axis=0)
    p90 = np.quantile(per_run, 0.9, axis=0)
    assert np.all(p90 < TRAJECTORY_TOL_P90), p90


def test_toi_sub_steps_fire_and_follow_box2d() -> None:
    """Continuous collision moves the car in this task; the plain reference counts the events."""
    events = []
    orig = ct._solve_toi

    def counting(width, st, *args):  # noqa: ANN001, ANN202
        before = st.copy()
        n = orig(width, st, *args)
        events.append(not np.array_equal(before, st))
        return n

    mp = pytest.MonkeyPatch()
    mp.setattr(ct, "compiled", lambda: None)  # the reference, whose globals can be patched
    mp.setattr(ct, "_solve_toi", counting)
    try:
        dev, _ = _follow(1001, 4.0, 4.5, "pump", 40, resync=True)
    finally:
        mp.undo()
    assert sum(events) > 0
    assert dev.max() < ONE_STEP_TOL


def test_a_resting_car_falls_asleep_when_box2ds_does() -> None:
    """At rest in the valley under u = 0, Box2D sleeps the car every 10 slow steps (float32 sum
    of 0.05 s up to 0.5 s; the next push wakes it): the port zeroes its velocities at the same
    steps."""
    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    pytest.importorskip("Box2D")
    mod = _mod()
    m = bm.mountain_car()
    cart = m.bodies["cart"]
    st = np.array([0.0, ct.START_Y, 0.0, 0.0, 0.0, 0.0, 0.0])
    fat, order = np.zeros(4), np.zeros(ct.NE, np.int64)
    npts, cid = np.zeros(ct.NE, np.int64), np.zeros((ct.NE, 2), np.int64)
    cimp = np.zeros((ct.NE, 4))
    ncon = mod.fresh_world(4.0, 0.0, ct.START_Y, 0.0, fat, order, npts, cid, cimp,
                           np.zeros((ct.NE, ct.T_COLS)))
    asleep_box2d, asleep_native = [], []
    for t in range(80):
        ncon = _native_step(mod, 4.0, st, (fat, order, ncon, npts, cid, cimp), 0.0)
        bm.push(m, "cart", 0.0)
        bm.step(m)
        if not cart.awake:
            asleep_box2d.append(t)
        if not st[3:6].any():
            asleep_native.append(t)
        assert abs(st[0] - cart.position[0]) < 1e-4 and abs(st[1] - cart.position[1]) < 1e-4
    assert len(asleep_box2d) >= 3
    assert asleep_native == asleep_box2d


def test_numba_and_reference_give_the_same_floats() -> None:
    if ct.compiled() is None:
        pytest.skip("numba is not installed")
    for env_id in ("MountainCar-v0", "MountainCar-SI-v0"):
        cls = native_class(env_id)
        a = cls(num_envs=3, max_episode_steps=25, backend="numba")
        b = cls(num_envs=3, max_episode_steps=25, backend="numpy")
        assert (a.backend, b.backend) == ("numba", "numpy")
        np.testing.assert_array_equal(a.reset_arrays(seed=4), b.reset_arrays(seed=4))
        rng = np.random.default_rng(0)
        for _ in range(60):  # two autoresets per copy
            act = (np.sign(a.state[4]) * rng.uniform(0.5, 1.5, 3)).reshape(3, 1)
            for x, y in zip(a.step_arrays(act), b.step_arrays(act), strict=True):
                np.testing.assert_array_equal(x, y)
        sa, sb = a.get_state_arrays()[0], b.get_state_arrays()[0]
        for k in sa:
            np.testing.assert_array_equal(sa[k], sb[k])


def test_state_round_trip_is_exact_and_carries_the_contacts() -> None:
    env = MountainCarVectorEnv(num_envs=4, max_episode_steps=30)
    env.reset_arrays(seed=2)
    rng = np.random.default_rng(1)
    acts = [rng.uniform(-1, 1, (4, 1)) for _ in range(80)]
    for a in acts[:20]:
        env.step_arrays(a)
    arrays, meta = env.get_state_arrays()
    assert arrays["ncon"].min() > 0 and arrays["cimp"].any()  # warm-start impulses are state
    cont = [env.step_arrays(a)[:4] for a in acts[20:]]
    other = MountainCarVectorEnv(num_envs=4, max_episode_steps=30)
    other.set_state_arrays(arrays, meta)
    for x, y in zip(cont, [other.step_arrays(a)[:4] for a in acts[20:]], strict=True):
        for p, q in zip(x, y, strict=True):
            np.testing.assert_array_equal(p, q)
    # a state without the contact arrays (the old Box2D-replay format) is refused clearly
    old = {k: v for k, v in arrays.items() if k not in ("cid", "cimp")}
    with pytest.raises(EnvError, match="no cid, cimp"):
        other.set_state_arrays(old, meta)


def test_nonfinite_state_raises_the_clear_error() -> None:
    _, horizon = TASKS["MountainCar-v0"]
    venv = VecEnv(NativeBackend(MountainCarVectorEnv(num_envs=2, max_episode_steps=horizon)),
                  env_id="rllab/MountainCar-v0", seed=0)
    venv.reset()
    state = venv.get_state()
    state["env/state"][4, 1] = np.inf
    venv.set_state(state)
    with pytest.raises(EnvError, match="environment copy 1 returned a NaN"):
        venv.step(np.zeros((2, 1)))


# sha256 of a 16-copy MountainCar-SI-v0 run (seed 7, horizon 120: two resets per copy and SI
# track widths, half the copies energy-pumping up the flanks, half random) through 300 steps:
# every step's outputs and the whole env state, contact arrays included. Recorded from the
# kernel before its exact culls (the EP collider skipped where the manifold is provably empty,
# edge ranges by index arithmetic, ...); they must not change one float. It pins this
# platform's libm (``math.cos``/``math.sin``): a platform whose libm rounds differently would
# show here first.
GOLDEN_SHA256 = "62252163713fbf011245dca68152a02e758cfddfdb53140e18a4bb3ce8bac25f"


def _golden_digest(backend: str) -> str:
    import hashlib

    n = 16
    env = native_class("MountainCar-SI-v0")(num_envs=n, max_episode_steps=120, backend=backend)
    h = hashlib.sha256()
    h.update(env.reset_arrays(seed=7).tobytes())
    rng = np.random.default_rng(3)
    for _ in range(300):
        pump = np.clip(np.sign(env.state[4]) + 0.5 * rng.standard_normal(n), -1, 1)
        rand = rng.uniform(-1, 1, n)
        act = np.where(np.arange(n) % 2 == 0, pump, rand).reshape(n, 1)
        for x in env.step_arrays(act):
            h.update(np.ascontiguousarray(x).tobytes())
        arrays, _ = env.get_state_arrays()
        for k in sorted(arrays):
            h.update(np.ascontiguousarray(arrays[k]).tobytes())
    return h.hexdigest()


@pytest.mark.skipif(
    not (sys.platform == "linux" and platform.machine() == "x86_64"),
    reason="the digest was recorded with glibc's libm on x86-64; other libms may round sin/cos "
    "differently (the backends' agreement is tested on every platform)",
)
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_the_kernel_reproduces_the_recorded_trajectory_bit_for_bit(backend: str) -> None:
    if backend == "numba" and ct.compiled() is None:
        pytest.skip("numba is not installed")
    assert _golden_digest(backend) == GOLDEN_SHA256
