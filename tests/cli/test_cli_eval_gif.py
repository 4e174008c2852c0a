"""``policylab eval RUN --gif`` and the recording under it: an animation of the trained agent."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import policylab as pl
from policylab.errors import EnvError

pytest.importorskip("pygame")
Image = pytest.importorskip("PIL.Image")


def run(*args):
    p = subprocess.run([sys.executable, "-m", "policylab", *args], capture_output=True,
                       text=True, timeout=300)
    return p.returncode, p.stdout, p.stderr


@pytest.fixture(scope="module")
def cartpole_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("run") / "agent"
    agent = pl.train("ppo", "rllab/CartPoleBalancing-v0", total_timesteps=256, seed=0,
                     num_envs=2, num_steps=64)
    agent.save(path)
    return path


def test_eval_gif_writes_an_animation_of_one_episode(cartpole_run, tmp_path):
    gif = tmp_path / "out" / "agent.gif"
    rc, out, err = run("eval", str(cartpole_run), "--episodes", "1", "--gif", str(gif),
                       "--gif-steps", "40")
    assert rc == 0, err
    assert "1 episodes" in out and f"wrote {gif}" in out and "at 20 fps" in out
    with Image.open(gif) as im:
        assert im.size == (600, 400) and im.n_frames > 1
        assert im.info["duration"] == 50  # rllab's 0.05 s step
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"))
    assert (np.all(last == 0, axis=2)).sum() > 1000  # the black cart is in the picture


def test_eval_gif_only_and_bad_input_is_one_sentence(cartpole_run, tmp_path):
    gif = tmp_path / "a.gif"
    rc, out, err = run("eval", str(cartpole_run), "--episodes", "0", "--gif", str(gif),
                       "--gif-steps", "5")
    assert rc == 0, err
    assert "episodes, return" not in out and gif.is_file()
    rc, out, err = run("eval", str(cartpole_run), "--gif", str(gif), "--gif-steps", "0")
    assert rc == 2 and "records nothing" in err and "Traceback" not in err


def test_recording_is_reproducible_and_follows_the_episode(cartpole_run):
    from policylab.recording import record_episode

    agent = pl.load(cartpole_run)
    a = record_episode(agent, seed=5, max_steps=30)
    b = record_episode(agent, seed=5, max_steps=30)
    assert len(a.frames) == len(b.frames) > 1 and a.fps == 20
    assert all(np.array_equal(x, y) for x, y in zip(a.frames, b.frames, strict=True))
    assert not np.array_equal(a.frames[0], a.frames[-1])


def test_recording_works_for_classic_and_mujoco_ids():
    from policylab.recording import record_episode

    agent = pl.train("random", "CartPole-v1", total_timesteps=64, seed=0)
    rec = record_episode(agent, max_steps=8)
    assert rec.frames[0].shape == (400, 600, 3) and len(rec.frames) > 1
    try:
        agent = pl.train("random", "rllab/Swimmer-v0", total_timesteps=16, seed=0)
        rec = record_episode(agent, max_steps=3)
    except EnvError as e:  # no mujoco, or no OpenGL backend for it here
        pytest.skip(str(e))
    assert len(rec.frames) == 4 and rec.frames[0].shape == (480, 480, 3)
    assert np.isnan(rec.episode_return)  # cut at max_steps, not ended


class _Blind(__import__("gymnasium").Env):
    """A task that draws nothing (render returns None)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode=None):
        import gymnasium as gym

        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}

    def render(self):
        return None


def test_recording_an_env_without_frames_is_one_sentence():
    import gymnasium as gym

    from policylab.recording import record_episode

    if "policylab-test/Blind-v0" not in gym.registry:
        gym.register("policylab-test/Blind-v0", entry_point=_Blind, max_episode_steps=5)
    agent = pl.train("random", "policylab-test/Blind-v0", total_timesteps=8, seed=0)
    with pytest.raises(EnvError, match="gave no rgb_array frame to record"):
        record_episode(agent, max_steps=2)


def test_atari_recording_shows_the_game_screen(tmp_path):
    """AtariVectorEnv draws nothing, so an Atari agent plays one Gymnasium game with the
    training preprocessing: the agent sees (4, 84, 84) stacks, the GIF the game's screen."""
    pytest.importorskip("ale_py")
    pytest.importorskip("cv2")
    from policylab.envs import atari
    from policylab.recording import record_episode, write_episode_gif

    agent = pl.train("random", "ALE/Breakout-v5", total_timesteps=16, seed=0)
    game = atari.make_recording_env("ALE/Breakout-v5", agent.config)
    assert game.observation_space == pl.envs.make_vec("ALE/Breakout-v5").single_observation_space
    a = record_episode(agent, seed=1, max_steps=40, deterministic=False)
    b = record_episode(agent, seed=1, max_steps=40, deterministic=False)
    assert len(a.frames) == 41 and a.frames[0].shape == (210, 160, 3) and a.fps == 15
    assert all(np.array_equal(x, y) for x, y in zip(a.frames, b.frames, strict=True))
    assert len({f.tobytes() for f in a.frames}) > 20  # the ball moves from step to step
    gif = tmp_path / "breakout.gif"
    gif.write_bytes(b"old")
    rec = write_episode_gif(agent, gif, seed=1, max_steps=40, deterministic=False)
    assert [p.name for p in tmp_path.iterdir()] == ["breakout.gif"]  # replaced, no temp file
    with Image.open(gif) as im:
        assert im.size == (160, 210) and im.n_frames == len(rec.frames) == 41
        assert im.info["duration"] == 70  # 4 frames of 60 per step: 1/15 s, in hundredths


def test_atari_recording_presses_fire_after_a_lost_life_as_training_did():
    pytest.importorskip("ale_py")
    pytest.importorskip("cv2")
    from policylab.envs import atari

    cfg = type("C", (), {"terminal_on_life_loss": True})
    assert isinstance(atari.make_recording_env("ALE/Breakout-v5", cfg).env, atari.FireOnLifeLoss)
    cfg.terminal_on_life_loss = False
    assert not isinstance(atari.make_recording_env("ALE/Breakout-v5", cfg).env,
                          atari.FireOnLifeLoss)


def test_eval_gif_for_an_atari_run(tmp_path):
    pytest.importorskip("ale_py")
    pytest.importorskip("cv2")
    run_dir, gif = tmp_path / "run", tmp_path / "pong.gif"
    pl.train("random", "ALE/Pong-v5", total_timesteps=16, seed=0).save(run_dir)
    rc, out, err = run("eval", str(run_dir), "--episodes", "0", "--gif", str(gif),
                       "--gif-steps", "12")
    assert rc == 0, err
    assert f"wrote {gif}: 13 frames at 15 fps" in out
    with Image.open(gif) as im:
        assert im.size == (160, 210) and im.n_frames > 1  # (equal frames merge)
