"""Rendering of every policylab task: rgb_array frames that show the state, human mode, errors.

The 2-D tasks are checked geometrically (where the cart, the links, the car land in the
picture for a state set by hand); the classic tasks against Gymnasium's own renderer pixel for
pixel; the MuJoCo tasks (EGL or OSMesa, skipped where neither opens) by frames that follow the
state.
"""

from __future__ import annotations

import math
import os

import gymnasium as gym
import numpy as np
import pytest

import policylab  # noqa: F401  (registers the ids)
from policylab.envs import make_vec
from policylab.envs.render import AXLE, BLACK, LINK, POLE, write_gif
from policylab.errors import EnvError

pytest.importorskip("pygame")

NAMESPACES = ("policylab", "rllab")
IDS = sorted(k for k, s in gym.registry.items() if s.namespace in NAMESPACES)
BASIC = [i for i in IDS if i.startswith("rllab/") and
         any(t in i for t in ("CartPole", "MountainCar", "AcrobotSwingUp"))]
CLASSIC = [i for i in IDS if i.startswith("policylab/")]
MUJOCO = [i for i in IDS if i not in BASIC and i not in CLASSIC]


def _mujoco_renders() -> str | None:
    """None where a MuJoCo frame can be drawn, else the one-sentence reason."""
    from policylab.envs.rllab.mujoco_vec import import_mujoco

    try:
        import_mujoco()
    except EnvError:
        return "mujoco is not installed"
    env = gym.make("rllab/DoubleInvertedPendulum-v0", render_mode="rgb_array")
    env.reset(seed=0)
    try:
        env.render()
    except EnvError as e:
        return str(e)
    finally:
        env.close()
    return None


@pytest.fixture(scope="module")
def mujoco_gl() -> None:
    reason = _mujoco_renders()
    if reason is not None:
        pytest.skip(f"no OpenGL backend for MuJoCo here: {reason}")


def _frames_of(env_id: str, steps: int = 8) -> tuple[np.ndarray, np.ndarray]:
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=3)
    first = env.render()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        # one push held for every step, so the bodies surely move (random discrete actions
        # can cancel out: the cart back where it was, not one pixel changed)
        a = env.action_space.n - 1 if env.action_space.shape == () else (
            np.sign(rng.standard_normal(env.action_space.shape)) * env.action_space.high)
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    later = env.render()
    env.close()
    return first, later


def _check_frame(frame: np.ndarray) -> None:
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and min(frame.shape[:2]) >= 100
    assert frame.std() > 5  # not a blank picture


def test_the_registered_ids_are_all_covered():
    assert len(BASIC) == 16 and len(CLASSIC) == 6 and len(MUJOCO) >= 12
    assert "rllab/CartPoleBalancing-v0" in BASIC and "rllab/Hopper-v0" in MUJOCO


@pytest.mark.parametrize("env_id", BASIC + CLASSIC)
def test_2d_tasks_give_frames_that_follow_the_state(env_id):
    first, later = _frames_of(env_id)
    _check_frame(first)
    assert later.shape == first.shape
    assert np.count_nonzero(np.any(first != later, axis=2)) > 20  # the bodies moved


@pytest.mark.parametrize("env_id", MUJOCO)
def test_mujoco_tasks_give_frames_that_follow_the_state(env_id, mujoco_gl):
    first, later = _frames_of(env_id, steps=10)
    _check_frame(first)
    assert first.shape == (480, 480, 3)
    assert np.count_nonzero(np.any(first != later, axis=2)) > 200


# --- geometry of the 2-D pictures ------------------------------------------------------------
def _centroid(mask: np.ndarray) -> tuple[float, float]:
    ys, xs = np.nonzero(mask)
    assert len(xs) > 10, "nothing of that colour in the frame"
    return float(xs.mean()), float(ys.mean())


def _is(frame: np.ndarray, color: tuple[int, int, int]) -> np.ndarray:
    return np.all(frame == np.array(color, dtype=np.uint8), axis=2)


def _vec(env_id: str, n: int = 1):
    env = gym.make_vec(env_id, n, vectorization_mode="vector_entry_point",
                       render_mode="rgb_array")
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("env_id, x_limit", [("rllab/CartPoleBalancing-v0", 2.4),
                                             ("rllab/CartPoleSwingUp-v0", 3.0)])
def test_cartpole_picture_puts_cart_and_pole_where_the_state_says(env_id, x_limit):
    from policylab.envs.rllab import cartpole as cp

    env = _vec(env_id)
    half = x_limit + 1.0
    scale = 600 / (2 * half)  # pixels per metre
    y0 = 1.0 - 200 / scale  # world y of the bottom row
    for x, th in ((-1.3, 0.4), (0.9, -1.0), (0.0, math.pi)):
        env.state[cp._X, 0], env.state[cp._TH, 0] = x, th
        frame = env.render()[0]
        cx, cy = _centroid(_is(frame, BLACK))
        assert abs(cx - (x + half) * scale) < 2.0
        assert abs(cy - (400 - (cp.CART_H / 2 - y0) * scale)) < 2.0
        # the pole's centre: half a length from the hinge along (−sin θ, cos θ)
        px, py = _centroid(_is(frame, POLE))
        want_x = x - 0.5 * math.sin(th)
        want_y = cp.CART_H + 0.5 * math.cos(th)
        assert abs(px - (want_x + half) * scale) < 3.0
        assert abs(py - (400 - (want_y - y0) * scale)) < 3.0
        ax, _ = _centroid(_is(frame, AXLE))
        assert abs(ax - (x + half) * scale) < 2.0


def test_acrobot_picture_follows_both_angles():
    from policylab.envs.rllab import acrobot as ac

    env = _vec("rllab/AcrobotSwingUp-v0")
    half = 2.0 + 0.4
    scale = 500 / (2 * half)
    for th1, th2 in ((0.0, 0.0), (math.pi / 2, math.pi / 2), (2.5, -1.0)):
        env.state[ac._A1, 0], env.state[ac._A2, 0] = th1, th2
        frame = env.render()[0]
        elbow = np.array([math.sin(th1), -math.cos(th1)])
        tip = elbow + np.array([math.sin(th2), -math.cos(th2)])
        want = (2 * elbow + tip) / 4  # the mean of the two equal bars' centres
        lx, ly = _centroid(_is(frame, LINK))
        assert abs(lx - (want[0] + half) * scale) < 4.0
        assert abs(ly - (250 - want[1] * scale)) < 4.0


def test_mountain_car_picture_puts_the_car_at_its_pose():
    env = _vec("rllab/MountainCar-v0")
    half = 2.0 + 0.25
    scale = 600 / (2 * half)
    y0 = 1.0 - 200 / scale
    poses = [(-1.0, 0.3, 0.6), (0.3, 0.4, -0.4)]
    frames = []
    for x, y, angle in poses:
        env.state[1:4, 0] = x, y, angle
        frames.append(env.render()[0])
    for k, (x, y, _) in enumerate(poses):
        # black here and not in the other frame: the car (the track and flag are in both)
        cx, cy = _centroid(_is(frames[k], BLACK) & ~_is(frames[1 - k], BLACK))
        assert abs(cx - (x + half) * scale) < 3.0
        assert abs(cy - (400 - (y - y0) * scale)) < 3.0


@pytest.mark.parametrize("env_id, gym_id", [
    ("policylab/CartPole-v1", "CartPole-v1"), ("policylab/Acrobot-v1", "Acrobot-v1"),
    ("policylab/MountainCar-v0", "MountainCar-v0"), ("policylab/Pendulum-v1", "Pendulum-v1"),
    ("policylab/MountainCarContinuous-v0", "MountainCarContinuous-v0"),
])
def test_native_classic_frames_are_gymnasiums_pixel_for_pixel(env_id, gym_id):
    venv = _vec(env_id, n=3)
    for _ in range(5):
        venv.step(venv.action_space.sample())
    frames = venv.render()
    assert len(frames) == 3
    ref = gym.make(gym_id, render_mode="rgb_array").unwrapped
    ref.reset(seed=0)
    for i, frame in enumerate(frames):
        ref.state = venv.unwrapped.state[:, i].copy()
        np.testing.assert_array_equal(frame, ref.render())
    assert not np.array_equal(frames[0], frames[1])  # copies in different states differ
    ref.close()


def test_vector_env_gives_one_frame_per_copy_and_copies_differ():
    venv = _vec("rllab/CartPoleSwingUp-v0", n=4)
    frames = venv.render()
    assert len(frames) == 4 and all(f.shape == (400, 600, 3) for f in frames)
    assert len({f.tobytes() for f in frames}) == 4


def test_single_env_shows_the_state_the_episode_ended_in():
    """The vector env underneath resets in the step; the last frame must not be the reset."""
    env = gym.make("rllab/CartPoleBalancing-v0", render_mode="rgb_array")
    env.reset(seed=0)
    scale = 600 / (2 * 3.4)
    terminated = False
    while not terminated:
        obs, _, terminated, _, _ = env.step(np.array([10.0], dtype=np.float32))
    frame = env.render()
    cx, _ = _centroid(_is(frame, BLACK))
    assert abs(cx - (obs[0] + 3.4) * scale) < 2.0  # the terminal x, not the reset's ~0
    assert abs(obs[2]) > 0.2 or abs(obs[0]) > 2.4
    env.reset()
    cx, _ = _centroid(_is(env.render(), BLACK))
    assert abs(cx - 300) < 0.15 * scale * 2  # back near the centre after the reset


def test_gather_objects_are_drawn_and_vanish_when_collected(mujoco_gl):
    from policylab.envs.rllab.hierarchical import AntGatherVectorEnv

    env = AntGatherVectorEnv(1, render_mode="rgb_array")
    env.reset_arrays(0)

    def green(frame: np.ndarray) -> int:
        r, g, b = (frame[..., k].astype(int) for k in range(3))
        return int(np.count_nonzero((g > 120) & (g > r + 60) & (g > b + 60)))

    before = green(env.render_copy(0))
    env._obj_alive[0, :4] = False  # four apples collected
    after = green(env.render_copy(0))
    assert before > 0 and after < 0.7 * before
    env.close()


def test_mujoco_frame_is_deterministic_for_a_state(mujoco_gl):
    env = gym.make("rllab/Hopper-v0", render_mode="rgb_array")
    env.reset(seed=1)
    a, b = env.render(), env.render()
    np.testing.assert_array_equal(a, b)
    env.close()


# --- modes, errors, SB3 ----------------------------------------------------------------------
def test_bad_render_mode_is_one_sentence():
    with pytest.raises(EnvError, match=r"has no render_mode 'rgb'; pass 'human', 'rgb_array'"):
        gym.make("rllab/CartPoleBalancing-v0", render_mode="rgb")
    with pytest.raises(EnvError, match="draws frames only"):
        gym.make_vec("rllab/MountainCar-v0", 2, vectorization_mode="vector_entry_point",
                     render_mode="human")
    with pytest.raises(EnvError, match="no render_mode 'depth_array'"):
        make_vec("rllab/CartPoleSwingUp-v0", 2, render_mode="depth_array")


def test_human_mode_needs_a_display_and_runs_with_the_dummy_driver(monkeypatch):
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(EnvError, match="render_mode='human' needs a display"):
        gym.make("rllab/AcrobotSwingUp-v0", render_mode="human")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make("rllab/AcrobotSwingUp-v0", render_mode="human")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    assert env.render() is None  # shown, not returned
    env.close()


def test_render_without_a_mode_returns_none_and_draws_nothing():
    env = gym.make("rllab/CartPoleBalancing-v0")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    with pytest.warns(UserWarning):
        assert env.unwrapped.render() is None
    assert "_render_cache" not in env.unwrapped.venv.__dict__


def test_stable_baselines3_make_vec_env_renders_rllab_ids():
    env_util = pytest.importorskip("stable_baselines3.common.env_util")
    venv = env_util.make_vec_env("rllab/CartPoleBalancing-v0", n_envs=2, seed=0)
    venv.reset()
    venv.step(np.zeros((2, 1), dtype=np.float32))
    images = venv.get_images()
    assert len(images) == 2 and images[0].shape == (400, 600, 3)
    venv.close()


def test_write_gif_keeps_every_distinct_frame(tmp_path):
    from PIL import Image

    frames = [np.full((20, 30, 3), 40 * k, dtype=np.uint8) for k in range(5)]
    path = write_gif(tmp_path / "sub" / "x.gif", frames, fps=20)
    with Image.open(path) as im:
        assert im.n_frames == 5 and im.size == (30, 20) and im.info["duration"] == 50
    assert not [p for p in os.listdir(path.parent) if p.startswith(".")]  # no temp file left
    with pytest.raises(EnvError, match="no frames"):
        write_gif(tmp_path / "y.gif", [], fps=20)
    # 200 frames per second (Walker2d): every 4th frame at 0.02 s, the same speed
    frames = [np.full((8, 8, 3), 10 * k, dtype=np.uint8) for k in range(9)]
    with Image.open(write_gif(tmp_path / "fast.gif", frames, fps=200)) as im:
        assert im.n_frames == 3 and im.info["duration"] == 20
