"""The rllab basic tasks: Box2D cross-checks, the paper's formulas, spaces, state, determinism."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy import stats

import policylab.envs  # noqa: F401  (registers rllab/ ids)
from policylab.envs.rllab.acrobot import AcrobotVectorEnv
from policylab.envs.rllab.basic import TASKS, native_class
from policylab.envs.rllab.cartpole import (
    CartPoleBalancingVectorEnv,
    CartPoleSwingUpVectorEnv,
)
from policylab.envs.rllab.mountain_car import MountainCarVectorEnv
from policylab.envs.vector import NativeBackend, VecEnv
from policylab.errors import EnvError

BASIC = ["CartPoleBalancing-v0", "CartPoleSwingUp-v0", "MountainCar-v0", "AcrobotSwingUp-v0"]
CART_ROWS = [1, 4, 9, 12]  # x, ẋ, θ, θ̇ in a cart-pole state column
ACRO_ROWS = [3, 6, 9, 12]  # θ₁, θ̇₁, θ₂, θ̇₂


@pytest.fixture(autouse=True)
def _box2d_for_cross_checks(request: pytest.FixtureRequest) -> None:
    """The cross-checks build Box2D models."""
    if "box2d" in request.node.name.lower():
        pytest.importorskip("Box2D")


def native_venv(env_id: str, n: int, seed: int | None = 0, **kw: object) -> VecEnv:
    cls = native_class(env_id)
    assert cls is not None
    _, horizon = TASKS[env_id.removeprefix("rllab/")]
    return VecEnv(NativeBackend(cls(num_envs=n, max_episode_steps=horizon, **kw)),
                  env_id=f"rllab/{env_id}", seed=seed)


# --- Box2D cross-checks ---------------------------------------------------------------------------
# Measured max |native − Box2D| over 8 copies of random actions (float64 port vs Box2D's float32):
# Balancing ~4e-6 after 50 steps, 1e-5 after 100; Swing Up ~3e-6 / 2e-5; acrobot ~4e-5 after 50
# steps (rllab reset) and 1.5e-4 (consistent reset), 3e-4 / 1.6e-3 after 100 (chaotic).
# Tolerances: 10x the measurement over the horizon checked.


def _cartpole_models(env: CartPoleBalancingVectorEnv, consistent: bool) -> list:
    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    pytest.importorskip("Box2D")
    models = []
    for i in range(env.num_envs):
        m = bm.cartpole()
        init = m.initial_state()
        x, xd, th, thd = env.state[CART_ROWS, i]
        bm.cartpole_reset(m, x, xd, th, thd, init)
        if consistent:
            _place(m.bodies["pole"], env.state[7:13, i])
        models.append((m, init))
    return models


def _place(body: object, col: np.ndarray) -> None:
    """Put a Box2D body at centre (cx, cy), angle a, with velocities (vx, vy, ω)."""
    cx, cy, a, vx, vy, w = col
    lc = body.localCenter
    body.angle = float(a)
    body.position = (float(cx - (math.cos(a) * lc[0] - math.sin(a) * lc[1])),
                     float(cy - (math.sin(a) * lc[0] + math.cos(a) * lc[1])))
    body.linearVelocity = (float(vx), float(vy))
    body.angularVelocity = float(w)


@pytest.mark.parametrize(
    ("cls", "mode", "steps", "tol"),
    [
        (CartPoleBalancingVectorEnv, "rllab", 50, 5e-5),
        (CartPoleBalancingVectorEnv, "consistent", 50, 5e-5),
        (CartPoleSwingUpVectorEnv, "rllab", 100, 2e-4),
        (CartPoleSwingUpVectorEnv, "consistent", 100, 2e-4),
    ],
)
def test_cartpole_follows_box2d(cls: type, mode: str, steps: int, tol: float) -> None:
    """Native cart-pole vs the same model in Box2D, random forces, no termination."""
    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    env = cls(num_envs=8, max_episode_steps=None, reset_mode=mode)
    env.reset_arrays(seed=3)
    models = _cartpole_models(env, consistent=mode == "consistent")
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(steps):
        u = rng.uniform(-10, 10, size=8)
        env._physics(u.copy())
        ref = []
        for i, (m, _) in enumerate(models):
            bm.push(m, "cart", u[i])
            bm.step(m)
            ref.append(bm.cartpole_obs(m))
        worst = max(worst, float(np.abs(np.array(ref) - env.state[CART_ROWS].T).max()))
    assert worst < tol
    if mode == "rllab":  # the joint starts violated: θ jumps on the first step (not a no-op)
        assert np.abs(env.state[9]).max() > 0.05 or cls is CartPoleSwingUpVectorEnv


def test_cartpole_follows_box2d_across_autoresets() -> None:
    """Warm-start impulses persist across resets like rllab's one long-lived world."""
    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    env = CartPoleSwingUpVectorEnv(num_envs=4, max_episode_steps=20)
    env.reset_arrays(seed=5)
    models = _cartpole_models(env, consistent=False)
    rng = np.random.default_rng(1)
    worst = 0.0
    for t in range(60):
        u = rng.uniform(-10, 10, size=(4, 1))
        _, _, term, trunc, _ = env.step_arrays(u)
        assert not term.any()
        for i, (m, init) in enumerate(models):
            bm.push(m, "cart", u[i, 0])
            bm.step(m)
            if trunc[i]:  # rllab's reset on the same world, with the native draw
                x, xd, th, thd = env.state[CART_ROWS, i]
                bm.cartpole_reset(m, x, xd, th, thd, init)
        ref = np.array([bm.cartpole_obs(m) for m, _ in models])
        worst = max(worst, float(np.abs(ref - env.state[CART_ROWS].T).max()))
        assert trunc.any() == ((t + 1) % 20 == 0)
    assert worst < 5e-5


@pytest.mark.parametrize(("mode", "tol"), [("rllab", 5e-4), ("consistent", 2e-3)])
def test_acrobot_follows_box2d(mode: str, tol: float) -> None:
    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    pytest.importorskip("Box2D")
    env = AcrobotVectorEnv(num_envs=6, max_episode_steps=None, reset_mode=mode)
    env.reset_arrays(seed=3)
    models = []
    for i in range(6):
        m = bm.double_pendulum()
        l1, l2 = m.bodies["link1"], m.bodies["link2"]
        s = env.state[:, i]
        if mode == "rllab":  # rllab's reset: angles and rates only
            l1.angle, l2.angle = float(s[3]), float(s[9])
            l1.angularVelocity, l2.angularVelocity = float(s[6]), float(s[12])
        else:
            _place(l1, s[1:7])
            _place(l2, s[7:13])
        models.append(m)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(50):
        u = rng.uniform(-50, 50, size=6)
        rew, _ = env._physics(u.copy())
        ref, ref_rew = [], []
        for i, m in enumerate(models):
            for _ in range(m.frame_skip):
                bm.motor(m, "link_joint_2", u[i])
                bm.step(m)
            l1, l2 = m.bodies["link1"], m.bodies["link2"]
            ref.append([l1.angle, l1.angularVelocity, l2.angle, l2.angularVelocity])
            # rllab's get_tip_pos and reward, from Box2D's own link-2 origin
            (px, py), a = l2.position, l2.angle
            ref_rew.append(-math.hypot(px - math.sin(a), py - math.cos(a) - 2.0))
        worst = max(worst, float(np.abs(np.array(ref) - env.state[ACRO_ROWS].T).max()))
        np.testing.assert_allclose(rew, ref_rew, atol=10 * tol)
    assert worst < tol


def test_mountain_car_follows_rllabs_box2d_loop() -> None:
    """The env's trajectory follows a hand-written rllab loop on the Box2D model (50 steps).

    The contact step is ported (float64 vs Box2D's float32); its fidelity is measured in
    ``tests/unit/test_rllab_mountain_car.py``, whose tolerance this uses.
    """
    from policylab.envs.rllab.mountain_car import TRAJECTORY_TOL

    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    env = MountainCarVectorEnv(num_envs=3, max_episode_steps=None)
    obs0 = env.reset_arrays(seed=2)
    rng = np.random.default_rng(0)
    tol_x, tol_v = TRAJECTORY_TOL[0], TRAJECTORY_TOL[3]
    for i in range(3):
        m = bm.mountain_car()
        cart = m.bodies["cart"]
        cart.linearVelocity = (float(env.state[4, i]), 0.0)
        assert obs0[i, 0] == 0.0 and obs0[i, 1] == np.float32(env.state[4, i])
        us = rng.uniform(-1, 1, size=50)
        rows = []
        for u in us:
            bm.push(m, "cart", u)
            bm.step(m)
            (x, y), (vx, _) = cart.position, cart.linearVelocity
            rows.append((x, vx, -1.0 + y))
        env_i = MountainCarVectorEnv(num_envs=1, max_episode_steps=None)
        env_i.reset_arrays(seed=2 + i)
        for t, u in enumerate(us):
            obs, rew, term, _, final = env_i.step_arrays(np.array([[u]]))
            x, vx, r = rows[t]
            assert abs(final[0, 0] - x) < tol_x and abs(final[0, 1] - vx) < tol_v
            assert abs(rew[0] - r) < TRAJECTORY_TOL[1]
            if term[0]:
                break


# --- formulas at random states ----------------------------------------------------------------


def _random_cart_states(env: CartPoleBalancingVectorEnv, rng: np.random.Generator,
                        x_hi: float, th_lo: float, th_hi: float) -> None:
    n = env.num_envs
    env.reset_arrays(seed=0)
    x = rng.uniform(-x_hi, x_hi, n)
    th = rng.uniform(th_lo, th_hi, n)
    env.state[1] = x
    env.state[9] = th
    env.state[7] = x - 0.5 * np.sin(th)  # a consistent pole
    env.state[8] = 3.0 / 12**0.5 + 0.5 * np.cos(th)


def test_balancing_reward_and_termination_formulas() -> None:
    env = CartPoleBalancingVectorEnv(num_envs=400, max_episode_steps=None)
    rng = np.random.default_rng(4)
    _random_cart_states(env, rng, 2.6, -0.25, 0.25)
    u = rng.uniform(-12, 12, size=(400, 1))  # out of bounds: the env clips to ±10
    rew, term = env._dynamics(u)
    x, th = env.state[1], env.state[9]  # the state after the step
    done = (np.abs(x) > 2.4) | (np.abs(th) > 0.2)
    uc = np.clip(u[:, 0], -10, 10)
    want = np.where(done, 0.0, 10.0 - (1.0 - np.cos(th)) - 1e-5 * uc**2)
    np.testing.assert_array_equal(term, done)
    np.testing.assert_allclose(rew, want, rtol=0, atol=1e-12)
    assert 50 < done.sum() < 350  # both branches exercised


def test_swingup_reward_and_termination_formulas() -> None:
    env = CartPoleSwingUpVectorEnv(num_envs=400, max_episode_steps=None)
    rng = np.random.default_rng(5)
    _random_cart_states(env, rng, 3.6, -math.pi, math.pi)
    u = rng.uniform(-10, 10, size=400)
    rew, term = env._physics(u)
    x, th = env.state[1], env.state[9]
    done = np.abs(x) > 3.0
    np.testing.assert_array_equal(term, done)
    np.testing.assert_array_equal(rew, np.where(done, -100.0, np.cos(th)))
    assert 50 < done.sum() < 350


def test_acrobot_reward_is_rllab_tip_distance() -> None:
    env = AcrobotVectorEnv(num_envs=300, max_episode_steps=None, reset_mode="consistent")
    env.reset_arrays(seed=1)
    rng = np.random.default_rng(2)
    for _ in range(5):
        rew, term = env._physics(rng.uniform(-50, 50, 300))
        s = env.state
        a2 = s[9]
        elbow = (s[7] - 0.5 * np.sin(a2), s[8] + 0.5 * np.cos(a2))  # link 2's origin
        tip = (elbow[0] - np.sin(a2), elbow[1] - np.cos(a2))  # rllab's get_tip_pos
        np.testing.assert_allclose(rew, -np.hypot(tip[0], tip[1] - 2.0), atol=1e-12)
        assert not term.any()
        # the joints hold: elbow at link 1's far end, within Box2D's slop
        a1 = s[3]
        far = (s[1] + 0.5 * np.sin(a1), s[2] - 0.5 * np.cos(a1))
        assert np.hypot(far[0] - elbow[0], far[1] - elbow[1]).max() < 0.01


def test_mountain_car_reward_and_termination() -> None:
    env = MountainCarVectorEnv(num_envs=6, max_episode_steps=None)
    env.reset_arrays(seed=0)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(150):
        u = np.where(env.state[4] >= 0, 1.0, -1.0) * rng.uniform(0.5, 1.2, 6)
        obs, rew, term, _, final = env.step_arrays(u.reshape(6, 1))
        # reward −1 + height of the car's centre
        x = final[:, 0].astype(np.float64)
        assert np.all(term == ((x >= np.float32(0.6)) | (np.abs(x) >= np.float32(2.0))))
        assert np.all((rew > -1.0) & (rew < 1.5))
        ends += int(term.sum())
    assert ends > 0  # the energy-pumping policy reaches the goal


@pytest.mark.parametrize("env_id", ["CartPoleBalancing-v0", "CartPoleSwingUp-v0"])
def test_cartpole_initial_distribution(env_id: str) -> None:
    env = native_class(env_id)(num_envs=2000, max_episode_steps=None)
    obs = env.reset_arrays(seed=7).astype(np.float64)
    lo, hi = np.array(env.reset_low), np.array(env.reset_high)
    for j in range(4):
        p = stats.kstest((obs[:, j] - lo[j]) / (hi[j] - lo[j]), "uniform").pvalue
        assert p > 1e-3, (j, p)
    # rllab's reset quirk: pivot at x = 0, pole's centre at rest
    s = env.state
    np.testing.assert_allclose(s[7], -0.5 * np.sin(s[9]))
    assert not s[10].any() and not s[11].any()


def test_acrobot_and_mountain_car_initial_distribution() -> None:
    obs = AcrobotVectorEnv(num_envs=3000, max_episode_steps=None).reset_arrays(seed=1)
    th1 = np.arctan2(obs[:, 0], obs[:, 1]).astype(np.float64)
    th2 = np.arctan2(obs[:, 3], obs[:, 4]).astype(np.float64)
    for x, sd in ((th1, 0.1), (th2, 0.1), (obs[:, 2], 0.01), (obs[:, 5], 0.01)):
        assert stats.kstest(np.asarray(x, np.float64) / sd, "norm").pvalue > 1e-3
    mc = MountainCarVectorEnv(num_envs=300, max_episode_steps=None).reset_arrays(seed=1)
    assert not mc[:, 0].any()  # the car starts at x = 0
    assert stats.kstest((mc[:, 1].astype(np.float64) + 1) / 2, "uniform").pvalue > 1e-3


# --- spaces, rescaling, registration ------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "obs_dim", "high"), [
    ("CartPoleBalancing-v0", 4, 10.0), ("CartPoleSwingUp-v0", 4, 10.0),
    ("MountainCar-v0", 2, 1.0), ("AcrobotSwingUp-v0", 6, 50.0)])
def test_spaces_and_action_rescaling(env_id: str, obs_dim: int, high: float) -> None:
    """Policy actions in [−1, 1] reach the task as high · a (then clipped)."""
    venv = native_venv(env_id, 3, seed=4)
    assert venv.single_observation_space.shape == (obs_dim,)
    assert venv.single_action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert float(venv.raw_action_space.high[0]) == high
    raw = native_class(env_id)(num_envs=3, max_episode_steps=500)
    raw.reset_arrays(seed=4)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-1.3, 1.3, size=(3, 1)).astype(np.float32)
        t = venv.step(a)
        obs, rew, *_ = raw.step_arrays(np.clip(np.float32(high) * a, -high, high))
        np.testing.assert_array_equal(t.obs, obs)
        np.testing.assert_array_equal(t.rew, rew.astype(np.float32))


@pytest.mark.parametrize("env_id", list(TASKS))
def test_check_env_and_registration(env_id: str) -> None:
    spec = gym.spec(f"rllab/{env_id}")
    assert spec.max_episode_steps == (500 if env_id in BASIC else 100)
    env = gym.make(f"rllab/{env_id}")
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_single_env_replays_vector_copies() -> None:
    """gym.make(id) reset with seed + i replays copy i of the vector env, through resets."""
    vec = native_class("CartPoleBalancing-v0")(num_envs=3, max_episode_steps=500)
    obs_v = vec.reset_arrays(seed=10)
    singles = [gym.make("rllab/CartPoleBalancing-v0") for _ in range(3)]
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(e.reset(seed=10 + i)[0], obs_v[i])
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(80):
        a = rng.uniform(-10, 10, size=(3, 1)).astype(np.float32)
        obs_v, rew, term, _, final = vec.step_arrays(a)
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(a[i])
            np.testing.assert_array_equal(o, final[i])
            assert r == rew[i] and te == term[i]
            if te:
                np.testing.assert_array_equal(e.reset()[0], obs_v[i])
                ends += 1
    assert ends > 3


# --- determinism, state, errors ------------------------------------------------------------------


def _rollout(venv: VecEnv, steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        t = venv.step(rng.uniform(-1, 1, size=(venv.num_envs, 1)).astype(np.float32))
        out += [t.obs, t.rew, t.terminated, t.truncated, t.final_obs]
    return out


@pytest.mark.parametrize("env_id", BASIC)
def test_same_seed_same_trajectories_and_exact_resume(env_id: str) -> None:
    steps = 40 if env_id.startswith("Mountain") else 120
    a, b = native_venv(env_id, 4, seed=9), native_venv(env_id, 4, seed=9)
    a.reset()
    b.reset()
    for x, y in zip(_rollout(a, steps), _rollout(b, steps), strict=True):
        np.testing.assert_array_equal(x, y)
    state = a.get_state()
    cont = _rollout(a, steps, seed=1)
    c = native_venv(env_id, 4, seed=None)
    c.set_state(state)
    for x, y in zip(cont, _rollout(c, steps, seed=1), strict=True):
        np.testing.assert_array_equal(x, y)
    # a different seed gives a different run
    d = native_venv(env_id, 4, seed=10)
    d.reset()
    assert not np.array_equal(d.step(np.zeros((4, 1))).obs, b.step(np.zeros((4, 1))).obs)


def test_subset_continues_the_copies_and_leaves_the_parent() -> None:
    for env_id in ("CartPoleSwingUp-v0", "MountainCar-v0"):
        full, ref, twin = (native_venv(env_id, 4, seed=3) for _ in range(3))
        for v in (full, ref, twin):
            v.reset()
            _rollout(v, 10)
        sub = full.subset(np.array([1, 3]))
        rng = np.random.default_rng(5)
        for _ in range(15):
            a = rng.uniform(-1, 1, size=(4, 1)).astype(np.float32)
            t_ref = ref.step(a)
            t_sub = sub.step(a[[1, 3]])
            np.testing.assert_array_equal(t_sub.obs, t_ref.obs[[1, 3]])
        # the parent is where it was
        a = np.full((4, 1), 0.5, np.float32)
        np.testing.assert_array_equal(full.step(a).obs, twin.step(a).obs)


def test_nonfinite_state_raises_the_clear_error() -> None:
    venv = native_venv("CartPoleBalancing-v0", 2)
    venv.reset()
    state = venv.get_state()
    state["env/state"][9, 1] = np.nan
    venv.set_state(state)
    with pytest.raises(EnvError, match="environment copy 1 returned a NaN"):
        venv.step(np.zeros((2, 1)))


def test_unknown_reset_mode_is_one_clear_sentence() -> None:
    with pytest.raises(EnvError, match="no reset_mode 'exact'"):
        CartPoleBalancingVectorEnv(reset_mode="exact")
    with pytest.raises(EnvError, match="no reset_mode"):
        MountainCarVectorEnv(reset_mode="consistent")


def test_si_parameters_follow_box2d_models_of_that_size() -> None:
    """A drawn pole length / link length simulates like rllab's model built with it."""
    bm = pytest.importorskip("policylab.envs.rllab.box2d_models")
    pytest.importorskip("Box2D")
    cart = native_class("CartPoleSwingUp-SI-v0")(num_envs=3, max_episode_steps=None)
    acro = native_class("AcrobotSwingUp-SI-v0")(num_envs=3, max_episode_steps=None)
    cart.reset_arrays(seed=1)
    acro.reset_arrays(seed=1)
    rng = np.random.default_rng(0)
    for i in range(3):
        ell = float(cart.state[0, i])
        m = bm.cartpole(pole_length=ell)
        init = m.initial_state()
        bm.cartpole_reset(m, *cart.state[CART_ROWS, i], init)
        L = float(acro.state[0, i])
        d = bm.double_pendulum(link_len=L)
        l1, l2 = d.bodies["link1"], d.bodies["link2"]
        l1.angle, l2.angle = float(acro.state[3, i]), float(acro.state[9, i])
        l1.angularVelocity, l2.angularVelocity = float(acro.state[6, i]), float(acro.state[12, i])
        sub_c, sub_a = cart.subset(np.array([i])), acro.subset(np.array([i]))
        for _ in range(50):
            f, tau = rng.uniform(-10, 10), rng.uniform(-50, 50)
            sub_c._physics(np.array([f]))
            sub_a._physics(np.array([tau]))
            bm.push(m, "cart", f)
            bm.step(m)
            for _ in range(2):
                bm.motor(d, "link_joint_2", tau)
                bm.step(d)
        np.testing.assert_allclose(sub_c.state[CART_ROWS, 0], bm.cartpole_obs(m), atol=1e-4)
        got = [l1.angle, l1.angularVelocity, l2.angle, l2.angularVelocity]
        np.testing.assert_allclose(sub_a.state[ACRO_ROWS, 0], got, atol=1e-3)
