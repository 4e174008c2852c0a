"""policylab.data: returns and GAE, rollout storage, replay storage, baselines."""

from policylab.data.replay import ReplayBatch, ReplayBuffer
from policylab.data.returns import discounted_returns, explained_variance, gae, normalize
from policylab.data.rollout import Batch, RolloutBuffer, collect, minibatches

__all__ = [
    "Batch",
    "ReplayBatch",
    "ReplayBuffer",
    "RolloutBuffer",
    "collect",
    "discounted_returns",
    "explained_variance",
    "gae",
    "minibatches",
    "normalize",
]
