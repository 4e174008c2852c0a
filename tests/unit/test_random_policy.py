"""Random's speed path: an iteration's actions drawn in one call equal step-by-step draws."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos.random import RandomPolicy
from policylab.envs import make_vec

SPACES = {"discrete": gym.spaces.Discrete(3, start=-1),
          "box1": gym.spaces.Box(-2.0, 2.0, (1,), np.float32),
          "box3": gym.spaces.Box(-1.0, 1.0, (3,), np.float32)}


@pytest.mark.parametrize("space", list(SPACES))
@pytest.mark.parametrize("steps,batch", [(500, 100), (125, 8), (7, 5), (3, 1)])
def test_act_block_equals_consecutive_acts(space: str, steps: int, batch: int) -> None:
    policy = RandomPolicy(SPACES[space])
    obs = torch.zeros(batch, 4)
    torch.manual_seed(3)
    one_by_one = np.stack([policy.act(obs).numpy() for _ in range(steps)])
    after = torch.rand(1)  # the generator's state after them
    torch.manual_seed(3)
    block = policy.act_block(steps, batch)
    assert block.dtype == one_by_one.dtype and block.shape == one_by_one.shape
    np.testing.assert_array_equal(block, one_by_one)
    assert torch.equal(torch.rand(1), after)  # the same numbers consumed
    if space == "discrete":
        assert set(np.unique(block)) <= {-1, 0, 1}
    else:
        assert block.min() >= -1.0 and block.max() <= 1.0


def test_random_run_plays_the_reference_loop() -> None:
    # pl.train against a hand loop of per-step draws on the same seeded env and generator
    agent = pl.train("random", "CartPole-v1", total_timesteps=800, num_envs=4, num_steps=50,
                     seed=5)
    env = make_vec("CartPole-v1", num_envs=4, seed=5, rescale_actions=True)
    policy = RandomPolicy(env.single_action_space)
    torch.manual_seed(5)
    obs = env.reset()
    ret = np.zeros(4)
    for it in range(4):
        total, n = 0.0, 0
        for _ in range(50):
            tr = env.step(policy.act(torch.as_tensor(obs)).numpy())
            ret += tr.rew
            done = tr.terminated | tr.truncated
            total, n = total + float(ret[done].sum()), n + int(done.sum())
            ret[done] = 0.0
            obs = tr.obs
        steps, return_sum, episodes, _ = agent.iteration_stats[it]
        assert (steps, episodes) == (200 * (it + 1), n) and return_sum == pytest.approx(total)
    env.close()
