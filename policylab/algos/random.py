"""Random — uniformly random actions: the reference row of Duan et al. (2016), Table 1.

Nothing is learned. The policy draws a ∼ U(A) at every step (Discrete: each action with
probability 1/n; Box: uniform on the policy's [−1, 1]ⁿ, which the vector env rescales to the
true bounds), and training only plays ``total_timesteps`` steps with it so that the run logs the
random policy's episode returns like any other algorithm. ``deterministic`` changes nothing:
a uniform distribution has no mode, so evaluation samples too.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from policylab.config import BaseConfig, positive
from policylab.errors import EnvError
from policylab.registry import register
from policylab.run import Run


@dataclass
class Config(BaseConfig):
    total_timesteps: int = 10_000
    """Environment steps to play, summed over all environment copies."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_steps: int = 125
    """Steps per copy per iteration (one CSV row per iteration)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "num_envs", "num_steps")


class RandomPolicy(nn.Module):
    """a ∼ U(A) for every observation: ``act(obs) → (B,)`` long or ``(B, act_dim)`` float32.

    Draws from torch's global generator (seeded and checkpointed by the run).
    """

    def __init__(self, action_space: gym.Space) -> None:
        super().__init__()
        if isinstance(action_space, gym.spaces.Discrete):
            self.n, self.start, self.act_dim = int(action_space.n), int(action_space.start), 0
        elif isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1:
            self.n, self.start, self.act_dim = 0, 0, int(action_space.shape[0])
        else:
            raise EnvError(f"unsupported action space {action_space}; the random policy "
                           "supports Discrete and 1-D Box actions.")

    def act(self, obs: Tensor, deterministic: bool = False) -> Tensor:
        B = obs.shape[0]
        if self.n:
            return torch.randint(self.n, (B,)) + self.start
        return torch.rand(B, self.act_dim) * 2.0 - 1.0

    def forward(self, obs: Tensor) -> Tensor:
        return self.act(obs)

    def act_block(self, steps: int, batch: int) -> np.ndarray:
        """``steps`` consecutive :meth:`act` draws for ``batch`` observations in one call:
        ``(steps, batch)`` ints or ``(steps, batch, act_dim)`` floats, the same numbers as
        ``steps`` calls of :meth:`act` (torch's generator fills the larger tensor in the same
        order; tests/unit/test_random_policy.py checks it)."""
        if self.n:
            return (torch.randint(self.n, (steps, batch)) + self.start).numpy()
        return (torch.rand(steps, batch, self.act_dim) * 2.0 - 1.0).numpy()


def build_policy(cfg: Config, observation_space, action_space) -> RandomPolicy:
    return RandomPolicy(action_space)


def train(cfg: Config, run: Run) -> RandomPolicy:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    run.track(policy=policy)
    run.env.reset()
    step = run.env.step
    while not run.done:
        # the iteration's actions drawn at once: the loop below is the env's steps alone
        for act in policy.act_block(cfg.num_steps, run.num_envs):
            step(act)
        run.log()
    return policy


register("random", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Duan et al. 2016 (reference row)",
         summary="uniformly random actions, for reference rows")
