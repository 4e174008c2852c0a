"""policylab.nn: MLPs, batch action distributions, policy heads and the actor-critic module."""

from policylab.nn.actor_critic import ActorCritic, torso
from policylab.nn.heads import (
    Categorical,
    CategoricalHead,
    DiagGaussian,
    DiagGaussianHead,
    Distribution,
    make_head,
)
from policylab.nn.mlp import ACTIVATIONS, init_linear, make_activation, mlp

__all__ = [
    "ACTIVATIONS",
    "ActorCritic",
    "Categorical",
    "CategoricalHead",
    "DiagGaussian",
    "DiagGaussianHead",
    "Distribution",
    "init_linear",
    "make_activation",
    "make_head",
    "mlp",
    "torso",
]
