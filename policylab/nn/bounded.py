"""An actor-critic whose Gaussian mean stays inside the action box: μ(s) = tanh(head(s)) in the
rescaled box [−1, 1] (PCL's and Q-Prop's ``bound_mean``). Unbounded, a Gaussian mean can drift
past the bounds where the environment clips and a learned critic extrapolates.
"""

from __future__ import annotations

import torch
from torch import Tensor

from policylab.nn.actor_critic import ActorCritic
from policylab.nn.heads import DiagGaussian

__all__ = ["BoundedActorCritic"]


class BoundedActorCritic(ActorCritic):
    """:class:`ActorCritic` whose Gaussian mean is tanh(·) of the head's output (Box only)."""

    def dist(self, obs: Tensor) -> DiagGaussian:
        d = super().dist(obs)
        return DiagGaussian(torch.tanh(d.mean), d.log_std)

    def act_logp(self, obs: Tensor) -> tuple[Tensor, Tensor, None]:
        """No-grad (action, log π(a|s), None) through :meth:`dist` (ActorCritic's NumPy fast
        path would skip the tanh)."""
        with torch.no_grad():
            d = self.dist(obs)
            action = d.sample()
            return action, d.log_prob(action), None
