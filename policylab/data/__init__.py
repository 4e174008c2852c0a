"""policylab.data: returns and GAE, rollout storage."""

from policylab.data.returns import discounted_returns, gae, normalize
from policylab.data.rollout import Batch, RolloutBuffer, collect, minibatches

__all__ = [
    "Batch",
    "RolloutBuffer",
    "collect",
    "discounted_returns",
    "gae",
    "minibatches",
    "normalize",
]
