"""Partially observable variants (LS / NO / SI): native ids and the VecEnv wrappers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import policylab.envs  # noqa: F401  (registers rllab/ ids)
from policylab.envs import make_vec
from policylab.envs.rllab.basic import TASKS, native_class
from policylab.envs.vector import NativeBackend, SyncBackend, VecEnv
from policylab.envs.wrappers import (
    LimitedSensors,
    LimitedSensorsEnv,
    NoisyDelayed,
    NoisyDelayedEnv,
    SystemIdentification,
)
from policylab.errors import ConfigError, EnvError

STEMS = ["CartPoleBalancing", "CartPoleSwingUp", "MountainCar", "AcrobotSwingUp"]
POSITIONS = {"CartPoleBalancing": [0, 2], "CartPoleSwingUp": [0, 2], "MountainCar": [0],
             "AcrobotSwingUp": [0, 1, 3, 4]}
PARAM = {"CartPoleBalancing": ("pole_length", 0.5, 1.5), "CartPoleSwingUp":
         ("pole_length", 0.5, 1.5), "MountainCar": ("track_width", 3.0, 5.0),
         "AcrobotSwingUp": ("link_length", 0.5, 1.5)}


@pytest.fixture(autouse=True)
def _box2d_for_cross_checks(request: pytest.FixtureRequest) -> None:
    """The cross-checks build Box2D models."""
    if "box2d" in request.node.name.lower():
        pytest.importorskip("Box2D")


def native(env_id: str, n: int, horizon: int | None = None) -> object:
    cls = native_class(env_id)
    return cls(num_envs=n, max_episode_steps=TASKS[env_id][1] if horizon is None else horizon)


def venv_of(env: object, seed: int | None = 0) -> VecEnv:
    return VecEnv(NativeBackend(env), env_id=None, seed=seed)


def _actions(n: int, steps: int, high: float, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-high, high, size=(steps, n, 1)).astype(np.float32)


@pytest.mark.parametrize("stem", STEMS)
def test_ls_keeps_exactly_the_position_entries(stem: str) -> None:
    n, steps = 3, 30 if stem == "MountainCar" else 120
    ls, full = native(f"{stem}-LS-v0", n), native(f"{stem}-v0", n, horizon=100)
    keep = POSITIONS[stem]
    assert ls.single_observation_space.shape == (len(keep),)
    np.testing.assert_array_equal(ls.reset_arrays(seed=1), full.reset_arrays(seed=1)[:, keep])
    for a in _actions(n, steps, full.act_high):
        o1, r1, te1, tr1, f1 = ls.step_arrays(a)
        o2, r2, te2, tr2, f2 = full.step_arrays(a)
        np.testing.assert_array_equal(o1, o2[:, keep])
        np.testing.assert_array_equal(f1, f2[:, keep])
        np.testing.assert_array_equal(r1, r2)
    # the wrapper gives the same observations over any VecEnv
    w = LimitedSensors(venv_of(native(f"{stem}-v0", n, horizon=100), seed=1), keep=keep)
    np.testing.assert_array_equal(w.reset(), native(f"{stem}-LS-v0", n).reset_arrays(seed=1))


class _DelayedReference:
    """A plain-Python per-copy FIFO (rllab's DelayedActionEnv) driving the noise-free task."""

    def __init__(self, env: object, delay: int = 3) -> None:
        self.env, self.delay = env, delay
        self.queues = [[0.0] * delay for _ in range(env.num_envs)]

    def step(self, a: np.ndarray) -> tuple:
        run = np.array([[q[0]] for q in self.queues], dtype=np.float32)
        for q, ai in zip(self.queues, a[:, 0], strict=True):
            q.pop(0)
            q.append(float(ai))
        out = self.env.step_arrays(run)
        for i in np.flatnonzero(out[2] | out[3]):
            self.queues[i] = [0.0] * self.delay  # the copy's episode ended
        return out


@pytest.mark.parametrize("stem", ["CartPoleBalancing", "AcrobotSwingUp", "MountainCar"])
def test_no_delays_actions_three_steps_and_clears_per_copy(stem: str) -> None:
    n = 4
    no, ref = native(f"{stem}-NO-v0", n), _DelayedReference(native(f"{stem}-v0", n, 100))
    no.reset_arrays(seed=2)
    ref.env.reset_arrays(seed=2)
    ends = 0
    for a in _actions(n, 40 if stem == "MountainCar" else 150, no.act_high, seed=3):
        _, r1, te1, tr1, _ = no.step_arrays(a)
        _, r2, te2, tr2, _ = ref.step(a)
        # the physics is the noise-free task's under the delayed, per-copy-cleared actions
        np.testing.assert_array_equal(no.state, ref.env.state)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(te1 | tr1, te2 | tr2)
        ends += int((te1 | tr1).sum())
    assert ends > 0 or stem == "MountainCar"


def test_no_action_at_t_acts_at_t_plus_3() -> None:
    env = native("CartPoleBalancing-NO-v0", 2)
    env.reset_arrays(seed=0)
    start = env.state.copy()
    free = native("CartPoleBalancing-v0", 2, 100)
    free.reset_arrays(seed=0)
    pulse = np.array([[10.0], [0.0]], dtype=np.float32)
    zero = np.zeros((2, 1), np.float32)
    env.step_arrays(pulse)  # issued at t = 0 by copy 0 only
    for _ in range(2):
        env.step_arrays(zero)
    for _ in range(3):
        free.step_arrays(zero)
    np.testing.assert_array_equal(env.state, free.state)  # zeros ran at t = 0, 1, 2
    env.step_arrays(zero)  # t = 3: the pulse acts on copy 0
    free.step_arrays(pulse)
    np.testing.assert_array_equal(env.state, free.state)
    assert not np.array_equal(env.state[:, 0], start[:, 0])


@pytest.mark.parametrize("stem", ["CartPoleSwingUp", "AcrobotSwingUp"])
def test_no_noise_is_iid_normal_with_std_0_1(stem: str) -> None:
    n = 200
    no, ref = native(f"{stem}-NO-v0", n), _DelayedReference(native(f"{stem}-v0", n, 100))
    noise = [no.reset_arrays(seed=4) - ref.env.reset_arrays(seed=4)]
    for a in _actions(n, 25, no.act_high, seed=1):
        o1, *_ = no.step_arrays(a)
        o2, *_ = ref.step(a)
        noise.append(o1.astype(np.float64) - o2)
    e = np.concatenate(noise)  # (26 n, d): float32 rounding of obs adds < 1e-6
    m = e.size
    # mean within a 99.9% interval of N(0, 0.1²/m); variance within the χ² interval
    assert abs(e.mean()) < 3.3 * 0.1 / np.sqrt(m)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], m) / m * 0.01
    assert lo < (e**2).mean() < hi
    assert stats.kstest(e.ravel() / 0.1, "norm").pvalue > 1e-3
    corr = np.corrcoef(e.T)  # entries independent of each other
    assert np.abs(corr - np.eye(len(corr))).max() < 0.05


@pytest.mark.parametrize("stem", STEMS)
def test_si_params_in_range_redrawn_at_every_reset_and_seeded(stem: str) -> None:
    name, lo, hi = PARAM[stem]
    n = 300 if stem != "MountainCar" else 40
    env = native(f"{stem}-SI-v0", n, horizon=3)
    env.reset_arrays(seed=5)
    p0 = env.physical_params[name]
    assert p0.shape == (n,) and ((p0 >= lo) & (p0 <= hi)).all()
    if n >= 300:
        assert stats.kstest((p0 - lo) / (hi - lo), "uniform").pvalue > 1e-3
    zero = np.zeros((n, 1), np.float32)
    p, redrawn = p0.copy(), np.zeros(n, dtype=bool)
    for _ in range(3):  # the horizon (3) ends every episode by the third step
        _, _, te, tr, _ = env.step_arrays(zero)
        done = te | tr
        p_new = env.physical_params[name]
        np.testing.assert_array_equal(p_new[~done], p[~done])  # constant within an episode
        assert not np.any(p_new[done] == p[done])  # redrawn at the reset
        assert ((p_new >= lo) & (p_new <= hi)).all()
        p, redrawn = p_new, redrawn | done
    p1 = p
    assert redrawn.all()
    twin = native(f"{stem}-SI-v0", n, horizon=3)
    twin.reset_arrays(seed=5)
    np.testing.assert_array_equal(twin.physical_params[name], p0)  # reproducible
    for _ in range(3):
        twin.step_arrays(zero)
    np.testing.assert_array_equal(twin.physical_params[name], p1)
    other = native(f"{stem}-SI-v0", n, horizon=3)
    other.reset_arrays(seed=6)
    assert not np.array_equal(other.physical_params[name], p0)


def test_si_changes_the_dynamics_and_basic_keeps_nominal() -> None:
    si = native("CartPoleSwingUp-SI-v0", 50)
    base = native("CartPoleSwingUp-v0", 50, 100)
    si.reset_arrays(seed=0)
    base.reset_arrays(seed=0)
    assert (base.physical_params["pole_length"] == 1.0).all()
    a = np.zeros((50, 1), np.float32)
    for _ in range(10):
        si.step_arrays(a)
        base.step_arrays(a)
    ell = si.physical_params["pole_length"]
    # the pole's centre sits ℓ/2 from the pivot: the drawn length is the simulated one
    s = si.state
    pivot_x = s[7] + 0.5 * ell * np.sin(s[9])
    pivot_y = s[8] - 0.5 * ell * np.cos(s[9])
    np.testing.assert_allclose(pivot_x, s[1], atol=0.02)
    np.testing.assert_allclose(pivot_y, 3 / 12**0.5, atol=0.02)


def test_system_identification_wrapper_native_and_sync() -> None:
    """The wrapper switches the protocol on; both backends draw the same per-copy values."""
    w = SystemIdentification(venv_of(native("AcrobotSwingUp-v0", 3, 100), seed=8))
    w.reset()
    p_native = w.params["link_length"]
    assert ((p_native >= 0.5) & (p_native <= 1.5)).all() and len(set(p_native)) == 3
    singles = [gym.make("rllab/AcrobotSwingUp-v0") for _ in range(3)]
    sync = VecEnv(SyncBackend(singles), env_id=None, seed=8)
    ws = SystemIdentification(sync)
    ws.reset()
    np.testing.assert_array_equal(ws.params["link_length"], p_native)
    with pytest.raises(EnvError, match="does not expose 'param_ranges'"):
        SystemIdentification(make_vec("Pendulum-v1", 2))


def test_noisy_delayed_wrapper_matches_the_native_physics() -> None:
    """NoisyDelayed over the basic task runs the physics of the native NO variant."""
    n = 3
    w = NoisyDelayed(venv_of(native("CartPoleBalancing-v0", n, 100), seed=1), noise=0.1)
    nat = native("CartPoleBalancing-NO-v0", n)
    w.reset()
    nat.reset_arrays(seed=1)
    inner = w.unwrapped.backend.env
    ends = 0
    for a in _actions(n, 120, 1.0, seed=2):
        t = w.step(a)
        nat.step_arrays(10.0 * a)
        np.testing.assert_array_equal(inner.state, nat.state)
        ends += int((t.terminated | t.truncated).sum())
    assert ends > 0
    e = t.obs - inner._full_obs(inner.state).astype(np.float32)
    assert 0.0 < np.abs(e).max() < 0.6
    # exact resume of the wrapper (queue and noise generator)
    state = w.get_state()
    nxt = [w.step(a).obs for a in _actions(n, 10, 1.0, seed=3)]
    w2 = NoisyDelayed(venv_of(native("CartPoleBalancing-v0", n, 100), seed=None))
    w2.set_state(state)
    for o, a in zip(nxt, _actions(n, 10, 1.0, seed=3), strict=True):
        np.testing.assert_array_equal(w2.step(a).obs, o)


def test_wrapper_arguments_are_checked() -> None:
    v = venv_of(native("CartPoleBalancing-v0", 2, 100))
    with pytest.raises(ConfigError, match="keep="):
        LimitedSensors(v, keep=(0, 7))
    with pytest.raises(ConfigError, match="delay"):
        NoisyDelayed(v, delay=-1)
    with pytest.raises(ConfigError, match="noise"):
        NoisyDelayed(v, noise=float("nan"))


def test_single_env_wrappers_for_registration() -> None:
    """LimitedSensorsEnv / NoisyDelayedEnv: what a …-LS/-NO id's entry point builds."""
    base = gym.make("rllab/CartPoleBalancing-v0")
    ls = LimitedSensorsEnv(gym.make("rllab/CartPoleBalancing-v0"), keep=(0, 2))
    o_b, _ = base.reset(seed=3)
    o_l, _ = ls.reset(seed=3)
    np.testing.assert_array_equal(o_l, o_b[[0, 2]])
    nd = NoisyDelayedEnv(gym.make("rllab/CartPoleBalancing-v0"), noise=0.0, delay=3)
    ref = gym.make("rllab/CartPoleBalancing-v0")
    nd.reset(seed=4)
    ref.reset(seed=4)
    z = np.zeros(1, np.float32)
    acts = [np.array([5.0], np.float32), np.array([-3.0], np.float32)] + [z] * 4
    for t, a in enumerate(acts):
        o1, *_ = nd.step(a)
        o2, *_ = ref.step(acts[t - 3] if t >= 3 else z)
        np.testing.assert_array_equal(o1, o2)


@pytest.mark.parametrize("env_id", ["CartPoleSwingUp-LS-v0", "CartPoleSwingUp-NO-v0",
                                    "AcrobotSwingUp-SI-v0", "MountainCar-NO-v0"])
def test_variants_are_seeded_and_resume_exactly(env_id: str) -> None:
    """Same seed, same run; get_state/set_state (FIFO, noise generator, parameters) resumes it."""
    steps = 15 if env_id.startswith("Mountain") else 60
    a, b = venv_of(native(env_id, 3), seed=4), venv_of(native(env_id, 3), seed=4)
    a.reset()
    b.reset()
    for act in _actions(3, steps, 1.0, seed=1):
        np.testing.assert_array_equal(a.step(act).obs, b.step(act).obs)
    state = a.get_state()
    cont = [a.step(act) for act in _actions(3, steps, 1.0, seed=2)]
    c = venv_of(native(env_id, 3), seed=None)
    c.set_state(state)
    for t, act in zip(cont, _actions(3, steps, 1.0, seed=2), strict=True):
        u = c.step(act)
        np.testing.assert_array_equal(u.obs, t.obs)
        np.testing.assert_array_equal(u.rew, t.rew)
