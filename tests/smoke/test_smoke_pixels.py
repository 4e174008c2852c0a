"""DQN, PPO and A2C from pixels: Pong (ale-py) and MinAtar Breakout for a few hundred steps;
full-game evaluation; a saved Atari agent evaluates bit-identically; one-sentence errors."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import policylab as pl
from policylab.errors import EnvError
from policylab.nn.cnn import CNNActorCritic, CNNQNetwork, MinAtarCNN, NatureCNN

pytest.importorskip("ale_py")
pytest.importorskip("minatar")

DQN_TINY = dict(learning_starts=200, train_frequency=4, gradient_steps=1, batch_size=32,
                buffer_size=2_000, log_interval=100, n_step=1)


def test_dqn_on_pong_frame_replay_checkpoint_and_resume(tmp_path):
    run = tmp_path / "run"
    agent = pl.train("dqn", "ALE/Pong-v5", total_timesteps=300, seed=0, run_dir=run,
                     checkpoint_every=1, terminal_on_life_loss=True, **DQN_TINY)
    assert isinstance(agent.policy, CNNQNetwork) and isinstance(agent.policy.torso, NatureCNN)
    assert math.isfinite(agent.history[-1]["q_loss"]) and agent.history[-1]["replay_size"] > 250
    chunks = sorted(p.name for p in (run / "replay").iterdir())
    assert chunks and all(c.startswith("chunk") and c.endswith(".npz") for c in chunks)
    with pytest.warns(UserWarning, match="could not export its state"):
        again = pl.train("dqn", None, total_timesteps=400, resume=run)
    assert again.history[-1]["timesteps"] == 400 and again.history[-1]["replay_size"] > 350


def test_ppo_and_a2c_on_pong():
    agent = pl.train("ppo", "ALE/Pong-v5", total_timesteps=256, seed=0, num_envs=4,
                     num_steps=32, num_minibatches=4, update_epochs=1)
    assert isinstance(agent.policy, CNNActorCritic) and isinstance(agent.policy.body, NatureCNN)
    assert math.isfinite(agent.history[-1]["pg_loss"])
    a2c = pl.train("a2c", "ALE/Pong-v5", total_timesteps=80, seed=0, num_envs=4)
    assert isinstance(a2c.policy, CNNActorCritic) and math.isfinite(a2c.history[-1]["v_loss"])


@pytest.mark.parametrize("algo,kw", [
    ("dqn", dict(learning_starts=100, train_frequency=4, gradient_steps=1, batch_size=32,
                 log_interval=100)),
    ("ppo", dict(num_envs=4, num_steps=64, num_minibatches=4, update_epochs=2)),
    ("a2c", dict(num_envs=4)),
])
def test_minatar_smoke(algo, kw):
    agent = pl.train(algo, "MinAtar/Breakout-v1", total_timesteps=512, seed=0, **kw)
    net = agent.policy.torso if algo == "dqn" else agent.policy.body
    assert isinstance(net, MinAtarCNN)
    assert np.isfinite(agent.evaluate(3, seed=1)).all()


def test_saved_atari_agent_evaluates_bit_identically_over_full_games(tmp_path):
    agent = pl.train("ppo", "ALE/Pong-v5", total_timesteps=128, seed=0, num_envs=4,
                     num_steps=32, num_minibatches=2, update_epochs=1)
    agent.save(tmp_path / "a")
    again = pl.load(tmp_path / "a")
    obs = pl.envs.make_vec("ALE/Pong-v5", num_envs=3, seed=4).reset()
    np.testing.assert_array_equal(agent.predict(obs), again.predict(obs))
    r1 = agent.evaluate(1, seed=7)
    r2 = again.evaluate(1, seed=7)
    np.testing.assert_array_equal(r1, r2)
    # the full game's raw score (to 21 points), not one point's clipped reward
    assert r1[0] == round(r1[0]) and -21 <= r1[0] <= -10


def test_bad_input_one_sentence():
    with pytest.raises(EnvError, match="no Atari game"):
        pl.train("dqn", "ALE/Pongg-v5", total_timesteps=10)

    class BoxImages(gym.Env):
        observation_space = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
        action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros((4, 84, 84), np.uint8), {}

        def step(self, a):
            return np.zeros((4, 84, 84), np.uint8), 0.0, False, False, {}

    with pytest.raises(EnvError, match="dqn needs a Discrete action space") as e:
        pl.train("dqn", BoxImages, total_timesteps=10)
    assert str(e.value).count(". ") == 0 and "\n" not in str(e.value)
