"""Multi-layer perceptrons with orthogonal initialisation.

Orthogonal weights with gain √2 on hidden layers and zero biases is the initialisation used by
the baselines / CleanRL policy-gradient implementations (Engstrom et al. 2020, "Implementation
Matters in Deep Policy Gradients"); the last layer's gain is chosen per use (0.01 for a policy
output, 1.0 for a value output).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from torch import nn

from policylab.errors import ConfigError

ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "leaky_relu": nn.LeakyReLU,
    "identity": nn.Identity,
}
"""Activation names accepted by :func:`mlp` and :func:`make_activation`."""

HIDDEN_GAIN = math.sqrt(2.0)
"""Orthogonal-init gain of every hidden layer."""


def make_activation(name: str) -> nn.Module:
    """A fresh activation module for ``name`` (one of :data:`ACTIVATIONS`).

    Raises:
        ConfigError: for an unknown name, listing the allowed ones.
    """
    try:
        return ACTIVATIONS[name]()
    except (KeyError, TypeError):
        allowed = ", ".join(repr(k) for k in ACTIVATIONS)
        raise ConfigError(f"unknown activation {name!r}; use one of {allowed}.") from None


def init_linear(layer: nn.Linear, gain: float) -> nn.Linear:
    """Orthogonal weight with ``gain`` and zero bias, in place; returns ``layer``."""
    nn.init.orthogonal_(layer.weight, gain=gain)
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)
    return layer


def mlp(
    in_dim: int,
    hidden: Sequence[int],
    out_dim: int,
    activation: str = "tanh",
    out_gain: float = 1.0,
) -> nn.Sequential:
    """``Linear → act → … → Linear`` mapping ``(B, in_dim) → (B, out_dim)``.

    Args:
        in_dim: input features.
        hidden: widths of the hidden layers; ``()`` gives a single linear layer.
        out_dim: output features (no activation on the output).
        activation: a name from :data:`ACTIVATIONS`, applied after every hidden layer.
        out_gain: orthogonal-init gain of the last layer (hidden layers use √2).

    Shapes: input ``(*, in_dim)``, output ``(*, out_dim)``.
    """
    make_activation(activation)  # validate the name even when there are no hidden layers
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers.append(init_linear(nn.Linear(last, width), HIDDEN_GAIN))
        layers.append(make_activation(activation))
        last = width
    layers.append(init_linear(nn.Linear(last, out_dim), out_gain))
    return nn.Sequential(*layers)
