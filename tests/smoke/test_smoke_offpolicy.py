"""Off-policy algorithms end to end on a few hundred steps: training, metrics, evaluation,
predict, save / load, and the one-sentence wrong-action-space error."""

from __future__ import annotations

import math

import numpy as np
import pytest

import policylab as pl

TINY = {
    "dqn": ("CartPole-v1", dict(learning_starts=100, train_frequency=4, gradient_steps=2,
                                batch_size=16, hidden=(16,), log_interval=100)),
    "sac": ("Pendulum-v1", dict(learning_starts=100, batch_size=16, hidden=(16,),
                                log_interval=100)),
    "td3": ("Pendulum-v1", dict(learning_starts=100, batch_size=16, hidden=(16,),
                                log_interval=100)),
    "ddpg": ("Pendulum-v1", dict(learning_starts=100, batch_size=16, hidden=(16,),
                                 log_interval=100, noise_type="ou")),
}
WRONG = {"dqn": "Pendulum-v1", "sac": "CartPole-v1", "td3": "CartPole-v1",
         "ddpg": "CartPole-v1", "linear_q": "Pendulum-v1", "offpac": "Pendulum-v1"}
OTHER = {"linear_q": ("MountainCar-v0", dict(log_interval=100)),
         "offpac": ("CartPole-v1", dict(num_envs=2, num_steps=50))}


@pytest.mark.parametrize("algo", sorted(TINY))
def test_train_metrics_evaluate_save_load(tmp_path, algo):
    env, kw = TINY[algo]
    agent = pl.train(algo, env, total_timesteps=300, seed=0, **kw)
    assert len(agent.history) == 3
    last = agent.history[-1]
    assert last["replay_size"] == 300 and math.isfinite(last["q_loss"])
    rets = agent.evaluate(2, seed=1)
    assert rets.shape == (2,) and np.all(np.isfinite(rets))
    agent.save(tmp_path / "a")
    again = pl.load(tmp_path / "a")
    obs = np.zeros(agent.observation_space.shape, dtype=np.float32)
    assert np.array_equal(agent.predict(obs), again.predict(obs))


@pytest.mark.parametrize("algo", sorted(OTHER))
def test_linear_q_and_offpac_train_evaluate_save_load(tmp_path, algo):
    env, kw = OTHER[algo]
    agent = pl.train(algo, env, total_timesteps=300, seed=0, **kw)
    assert len(agent.history) == 3
    assert np.all(np.isfinite(agent.evaluate(2, seed=1)))
    agent.save(tmp_path / "a")
    obs = np.zeros(agent.observation_space.shape, dtype=np.float32)
    assert np.array_equal(agent.predict(obs), pl.load(tmp_path / "a").predict(obs))


def test_linear_q_sarsa_runs():
    agent = pl.train("linear_q", "MountainCar-v0", total_timesteps=300, seed=0, method="sarsa",
                     epsilon=0.1, log_interval=100)
    assert np.isfinite(agent.history[-1]["abs_td_error"])


@pytest.mark.parametrize("algo", sorted(WRONG))
def test_wrong_action_space_is_one_sentence(algo):
    need = "Box" if algo in ("sac", "td3", "ddpg") else "Discrete"
    with pytest.raises(pl.errors.EnvError, match=f"{algo} needs a {need} action space"):
        pl.train(algo, WRONG[algo], total_timesteps=10)


def test_dqn_variants_and_several_envs():
    env, kw = TINY["dqn"]
    for extra in (dict(double=True), dict(dueling=True), dict(n_step=3, num_envs=2)):
        agent = pl.train("dqn", env, total_timesteps=400, seed=0, **{**kw, **extra})
        assert math.isfinite(agent.history[-1]["q_loss"])
