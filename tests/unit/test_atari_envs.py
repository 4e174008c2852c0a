"""Atari through ale-py's AtariVectorEnv and through Gymnasium's wrappers; MinAtar's ids."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import policylab as pl
from policylab.envs import atari
from policylab.errors import EnvError

pytest.importorskip("ale_py")


@pytest.mark.parametrize("env_id,fire", [("ALE/Breakout-v5", True), ("ALE/Pong-v5", False)])
def test_vector_and_gymnasium_paths_give_the_same_frames(env_id, fire):
    """Without random no-ops and sticky actions (whose random streams differ between the two
    paths) the observations, rewards and ends are identical, across episode boundaries."""
    pytest.importorskip("cv2")
    kw = dict(repeat_action_probability=0.0, noop_max=0, fire_reset=fire)
    vec = atari.make_atari_vec(env_id, 1, seed=3, **kw)
    env = atari.make_atari_env(env_id, **kw)
    obs_v = vec.reset()
    obs_g, _ = env.reset(seed=3)
    assert obs_v.shape == (1, 4, 84, 84) and obs_v.dtype == np.uint8
    np.testing.assert_array_equal(obs_v[0], obs_g)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(400):
        a = int(rng.integers(vec.single_action_space.n))
        tr = vec.step(np.array([a]))
        obs_g, r, term, trunc, _ = env.step(a)
        np.testing.assert_array_equal(tr.final_obs[0], obs_g)
        assert np.sign(r) == tr.rew[0] and term == tr.terminated[0] and trunc == tr.truncated[0]
        if term or trunc:
            ends += 1
            obs_g, _ = env.reset()
        np.testing.assert_array_equal(tr.obs[0], obs_g)
    if env_id.startswith("ALE/Breakout"):
        assert ends >= 1  # the comparison crossed a game over and its reset


def test_defaults_follow_the_id():
    v5 = pl.envs.make_vec("ALE/Breakout-v5", num_envs=2)
    v4 = pl.envs.make_vec("BreakoutNoFrameskip-v4", num_envs=2)
    assert v5.backend.options["repeat_action_probability"] == 0.25
    assert v4.backend.options["repeat_action_probability"] == 0.0
    for v in (v5, v4):
        o = v.backend.options
        assert (o["frameskip"], o["noop_max"], o["stack_num"], o["img_height"]) == (4, 30, 4, 84)
        assert o["max_num_frames_per_episode"] == 108_000 and o["use_fire_reset"]
        assert v.reset().shape == (2, 4, 84, 84)
        v.close()


def test_life_loss_ends_the_learners_episode_but_not_the_game():
    v = atari.make_atari_vec("ALE/SpaceInvaders-v5", 4, seed=1)
    atari.configure(v, type("C", (), {"clip_reward": True, "terminal_on_life_loss": True}))
    v.reset()
    rng = np.random.default_rng(1)
    lost_seen = False
    for _ in range(1500):
        tr = v.step(rng.integers(0, 6, 4))
        assert set(np.unique(tr.rew)) <= {-1.0, 0.0, 1.0}
        lost = v.backend.life_lost
        if lost.any():
            lost_seen = True
            assert tr.terminated[lost].all() and (tr.episode_length[lost] == 0).all()
            np.testing.assert_array_equal(tr.obs[lost], tr.final_obs[lost])  # the game goes on
    assert lost_seen
    atari.configure(v, type("C", (), {"clip_reward": True, "terminal_on_life_loss": False}))
    for _ in range(300):
        tr = v.step(rng.integers(0, 6, 4))
        assert not (tr.terminated & v.backend.life_lost).any()
    v.close()


def test_raw_returns_exceed_clipped_ones():
    v = atari.make_atari_vec("ALE/SpaceInvaders-v5", 2, seed=0)
    v.reset()
    rng = np.random.default_rng(0)
    learner, game = np.zeros(2), []
    while len(game) < 1:
        tr = v.step(rng.integers(0, 6, 2))
        learner += tr.rew
        for i in np.flatnonzero(tr.episode_length > 0):
            game.append((tr.episode_return[i], learner[i]))
            learner[i] = 0
    ret, clipped = game[0]
    assert ret > clipped > 0  # the score counts 5-30 points per alien, the learner 1


def test_bad_ids_one_sentence():
    with pytest.raises(EnvError, match=r"no Atari game 'ALE/Pongg-v5'.*closest: 'ALE/Pong-v5'"):
        pl.envs.make_vec("ALE/Pongg-v5")
    with pytest.raises(EnvError, match="random number of frames"):
        pl.envs.make_vec("Pong-v4")


def test_minatar_ids_registered_lazily():
    code = ("import sys, gymnasium as gym, policylab; "
            "print('MinAtar/Breakout-v1' in gym.registry, 'minatar' in sys.modules, "
            "'torch' in sys.modules, 'ale_py' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False", "False", "False"]


def test_minatar_env():
    pytest.importorskip("minatar")
    v = pl.envs.make_vec("MinAtar/Breakout-v1", num_envs=3, seed=0)
    assert v.single_observation_space.shape == (4, 10, 10) and v.single_action_space.n == 3
    assert pl.envs.make_vec("MinAtar/Breakout-v0", num_envs=1).single_action_space.n == 6
    obs = v.reset()
    assert obs.dtype == np.uint8 and set(np.unique(obs)) <= {0, 1}
    w = pl.envs.make_vec("MinAtar/Breakout-v1", num_envs=3, seed=0)
    np.testing.assert_array_equal(w.reset(), obs)
    rng = np.random.default_rng(0)
    for _ in range(100):
        a = rng.integers(0, 3, 3)
        x, y = v.step(a), w.step(a)
        np.testing.assert_array_equal(x.obs, y.obs)
    assert pl.envs.make_vec("MinAtar/SpaceInvaders-v1").single_observation_space.shape == (
        6, 10, 10)


def _noop_game(env_id, fire_on_life_loss, steps=600, configure_life_loss=None):
    """Lives seen and the step the game ended at (None: still on) under all-NOOP actions."""
    v = atari.make_atari_vec(env_id, 1, seed=0, repeat_action_probability=0.0, noop_max=0,
                             fire_on_life_loss=fire_on_life_loss)
    if configure_life_loss is not None:
        atari.configure(v, type("C", (), {"terminal_on_life_loss": configure_life_loss}))
    v.reset()
    lives, end = set(), None
    for i in range(steps):
        tr = v.step(np.zeros(1, dtype=np.int64))
        lives.add(int(v.backend.lives[0]))
        if tr.episode_length[0] > 0:
            end = i
            break
    v.close()
    return lives, end


def test_fire_on_life_loss_relaunches_the_ball():
    """Breakout waits for FIRE after a lost life: a NOOP-only agent loses one ball and then
    waits forever, unless FIRE is pressed for it after each lost life."""
    lives, end = _noop_game("ALE/Breakout-v5", True)
    assert lives == {1, 2, 3, 4, 5} and end is not None  # every ball lost: game over
    lives, end = _noop_game("ALE/Breakout-v5", False)
    assert lives == {4, 5} and end is None  # stuck after the first ball
    # the default (None) follows terminal_on_life_loss, as SB3's and CleanRL's wrappers do
    assert _noop_game("ALE/Breakout-v5", None, configure_life_loss=True)[1] is not None
    assert _noop_game("ALE/Breakout-v5", None, configure_life_loss=False)[1] is None
    assert _noop_game("ALE/Breakout-v5", None)[1] is None  # no configure: no life-loss signal
    v = atari.make_atari_vec("ALE/Freeway-v5", 1, fire_on_life_loss=True)
    assert v.backend.fire_action is None and not v.fires_on_life_loss  # Freeway has no FIRE
    v = atari.make_atari_vec("ALE/Breakout-v5", 1, fire_on_life_loss=True)
    assert v.backend.fire_action == 1 and v.fires_on_life_loss  # ...Breakout's is 1


def test_fire_on_life_loss_same_on_both_paths():
    pytest.importorskip("cv2")
    kw = dict(repeat_action_probability=0.0, noop_max=0, fire_on_life_loss=True)
    vec = atari.make_atari_vec("ALE/Breakout-v5", 1, seed=2, **kw)
    env = atari.make_atari_env("ALE/Breakout-v5", **kw)
    vec.reset()
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    steps, term, trunc = 0, False, False
    while not (term or trunc) and steps < 2000:
        a = int(rng.choice([0, 2, 3]))  # never FIRE: only the option relaunches the ball
        tr = vec.step(np.array([a]))
        obs_g, _, term, trunc, _ = env.step(a)
        steps += 1
        np.testing.assert_array_equal(tr.final_obs[0], obs_g)
    assert term and tr.episode_length[0] == steps  # both games over at the same step


def test_fire_at_a_games_first_step_survives_sticky_actions():
    """v5's sticky actions swallow the reset's one FIRE frame in about a quarter of the games
    (the ball never comes to a NOOP agent); with fire_on_life_loss the first step fires."""
    served = {}
    for fire in (False, True):
        v = atari.make_atari_vec("ALE/Breakout-v5", 16, seed=0, fire_on_life_loss=fire)
        v.reset()
        for _ in range(200):
            v.step(np.zeros(16, dtype=np.int64))
        served[fire] = int((v.backend.lives < 5).sum())  # a ball was lost: it was served
        v.close()
    assert served[True] == 16 and served[False] < 16
