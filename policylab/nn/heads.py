"""Batch action distributions and the policy heads that produce them.

These classes are deliberately thin: a rollout of ``T`` steps builds ``T`` distributions, and
``torch.distributions`` spends most of that time on argument validation and broadcasting
bookkeeping.  Each distribution holds a batch of ``B`` independent distributions (any leading
batch shape works; ``(B,)`` is written below) and offers

- ``sample()`` and ``mode()`` — actions, drawn from torch's global RNG;
- ``log_prob(a) -> (B,)`` — summed over action dimensions;
- ``entropy() -> (B,)``;
- ``kl(other) -> (B,)`` — KL(self ‖ other) in closed form;
- ``detach()`` — a copy whose parameters carry no autograd history (TRPO's π_old).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from policylab.errors import EnvError
from policylab.nn.mlp import init_linear

POLICY_OUT_GAIN = 0.01
"""Orthogonal gain of the policy output layer: near-uniform / near-zero-mean initial policy."""

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


class Categorical:
    """A batch of categorical distributions over ``n`` actions.

    ``logits`` are normalised once, ``logits ← logits − logsumexp(logits)``, so that
    ``self.logits`` are log-probabilities: log π(a|s) = ``logits[..., a]``.

    Shapes: logits ``(B, n)``; actions ``(B,)`` long.
    """

    __slots__ = ("logits",)

    def __init__(self, logits: Tensor, *, normalized: bool = False) -> None:
        """``normalized=True`` skips the logsumexp when ``logits`` already are log-probabilities."""
        self.logits = logits if normalized else logits - logits.logsumexp(-1, keepdim=True)

    @property
    def probs(self) -> Tensor:
        """π(a|s), ``(B, n)``."""
        return self.logits.exp()

    def sample(self) -> Tensor:
        """Gumbel-max: a = argmax_i (log π_i + g_i), g_i = −log(−log u_i), u_i ~ U[0, 1).

        Exact (categories with logit −inf are never drawn) and, for the small ``n`` of RL
        action spaces, several times faster than ``torch.multinomial``.  Returns ``(B,)`` long.
        """
        u = torch.rand_like(self.logits)
        # log π − log(−log u)  =  log π + Gumbel noise
        return (self.logits - u.log_().neg_().log_()).argmax(-1)

    def mode(self) -> Tensor:
        """argmax_a π(a|s), ``(B,)`` long."""
        return self.logits.argmax(-1)

    def log_prob(self, a: Tensor) -> Tensor:
        """log π(a|s) for ``a`` of shape ``(B,)`` (any integer or float dtype), ``(B,)``."""
        return self.logits.gather(-1, a.long().unsqueeze(-1)).squeeze(-1)

    def entropy(self) -> Tensor:
        """H = −Σ_a π(a) log π(a), ``(B,)`` (zero-probability actions contribute 0)."""
        logp = self.logits.clamp(min=torch.finfo(self.logits.dtype).min)
        return -(logp.exp() * logp).sum(-1)

    def kl(self, other: Categorical) -> Tensor:
        """KL(self ‖ other) = Σ_a p(a) (log p(a) − log q(a)), ``(B,)``."""
        p_logits = self.logits.clamp(min=torch.finfo(self.logits.dtype).min)
        q_logits = other.logits.clamp(min=torch.finfo(other.logits.dtype).min)
        return (p_logits.exp() * (p_logits - q_logits)).sum(-1)

    def detach(self) -> Categorical:
        """The same distribution with the logits detached from the autograd graph."""
        return Categorical(self.logits.detach(), normalized=True)


class DiagGaussian:
    """A batch of Gaussians with diagonal covariance, N(μ, diag σ²), σ = exp(log_std).

    ``log_std`` is broadcast to ``mean``'s shape (a state-independent ``(d,)`` parameter
    broadcasts over the batch without a copy).

    Shapes: mean ``(B, d)``; log_std ``(d,)`` or ``(B, d)``; actions ``(B, d)``.
    """

    __slots__ = ("mean", "log_std", "_std")

    def __init__(self, mean: Tensor, log_std: Tensor) -> None:
        self.mean = mean
        self.log_std = log_std.expand_as(mean)
        self._std: Tensor | None = None

    @property
    def std(self) -> Tensor:
        """σ = exp(log_std), ``(B, d)``."""
        if self._std is None:
            self._std = self.log_std.exp()
        return self._std

    def sample(self) -> Tensor:
        """a = μ + σ ⊙ ε, ε ~ N(0, I) (``torch.randn_like``); ``(B, d)``, detached."""
        return (self.mean + self.std * torch.randn_like(self.mean)).detach()

    def rsample(self) -> Tensor:
        """Reparameterised sample μ + σ ⊙ ε that keeps gradients to μ and log σ; ``(B, d)``."""
        return self.mean + self.std * torch.randn_like(self.mean)

    def mode(self) -> Tensor:
        """μ, ``(B, d)``."""
        return self.mean

    def log_prob(self, a: Tensor) -> Tensor:
        """log π(a|s) = Σ_i [−½ ((a_i − μ_i)/σ_i)² − log σ_i − ½ log 2π], ``(B,)``."""
        z = (a - self.mean) / self.std
        return (-0.5 * z.square() - self.log_std).sum(-1) - _HALF_LOG_2PI * self.mean.shape[-1]

    def entropy(self) -> Tensor:
        """H = Σ_i (½ + ½ log 2π + log σ_i), ``(B,)``."""
        return self.log_std.sum(-1) + (0.5 + _HALF_LOG_2PI) * self.mean.shape[-1]

    def kl(self, other: DiagGaussian) -> Tensor:
        """KL(self ‖ other) = Σ_i [log(σ_q/σ_p) + (σ_p² + (μ_p − μ_q)²) / (2σ_q²) − ½], ``(B,)``.

        Here p = self, q = other.
        """
        var_ratio = (2.0 * (self.log_std - other.log_std)).exp()  # σ_p² / σ_q²
        mean_term = ((self.mean - other.mean) / other.std).square()  # (μ_p − μ_q)² / σ_q²
        return (0.5 * (var_ratio + mean_term - 1.0) + other.log_std - self.log_std).sum(-1)

    def detach(self) -> DiagGaussian:
        """The same distribution with mean and log_std detached from the autograd graph.

        ``log_std`` is cloned: it is usually a view of a parameter, and an old-policy copy must
        not move when the parameters are later written in place (TRPO's line search does that).
        """
        return DiagGaussian(self.mean.detach(), self.log_std.detach().clone())


Distribution = Categorical | DiagGaussian
"""Any distribution a head returns."""


class CategoricalHead(nn.Module):
    """Linear layer ``(B, in_dim) → logits (B, n)`` returning a :class:`Categorical`.

    The layer is orthogonally initialised with gain 0.01 (a near-uniform initial policy).
    """

    def __init__(self, in_dim: int, n: int) -> None:
        super().__init__()
        self.logits = init_linear(nn.Linear(in_dim, n), POLICY_OUT_GAIN)

    def forward(self, features: Tensor) -> Categorical:
        """features ``(B, in_dim)`` → π(·|s) with logits ``(B, n)``."""
        return Categorical(self.logits(features))

    @staticmethod
    def sample_numpy(logits: np.ndarray) -> tuple[Tensor, Tensor]:
        """:meth:`Categorical.sample` and its ``log_prob`` for NumPy logits ``(B, n)``.

        The same Gumbel-max draw from torch's generator, the rest in NumPy (cheaper on the few
        rows of one env step). Returns (action ``(B,)`` long, logp ``(B,)``).
        """
        gumbel = torch.rand(logits.shape).log_().neg_().log_().numpy()  # −log(−log u)
        z = logits - logits.max(-1, keepdims=True)
        log_pi = z - np.log(np.exp(z).sum(-1, keepdims=True))  # log-softmax
        a = (log_pi - gumbel).argmax(-1)
        return torch.from_numpy(a), torch.from_numpy(log_pi[np.arange(a.shape[0]), a])


class DiagGaussianHead(nn.Module):
    """Linear mean ``(B, in_dim) → (B, act_dim)`` and a state-independent ``log_std (act_dim,)``.

    The mean layer is orthogonally initialised with gain 0.01 (initial mean ≈ 0); ``log_std``
    is an ``nn.Parameter`` filled with ``log_std_init``.
    """

    def __init__(self, in_dim: int, act_dim: int, log_std_init: float = 0.0) -> None:
        super().__init__()
        self.mean = init_linear(nn.Linear(in_dim, act_dim), POLICY_OUT_GAIN)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, features: Tensor) -> DiagGaussian:
        """features ``(B, in_dim)`` → N(μ(s), diag σ²) with mean ``(B, act_dim)``."""
        return DiagGaussian(self.mean(features), self.log_std)

    def sample_numpy(self, mean: np.ndarray) -> tuple[Tensor, Tensor]:
        """:meth:`DiagGaussian.sample` and its ``log_prob`` for a NumPy mean ``(B, d)``: the
        same ε ~ N(0, I) from torch's generator, the rest in NumPy. Returns (action ``(B, d)``,
        logp ``(B,)``)."""
        eps = torch.randn(mean.shape).numpy()
        log_std = self.log_std.detach().numpy()
        a = mean + np.exp(log_std) * eps
        logp = (-0.5 * np.square(eps) - log_std).sum(-1) - _HALF_LOG_2PI * mean.shape[-1]
        return torch.from_numpy(a.astype(np.float32)), torch.from_numpy(logp.astype(np.float32))


def make_head(
    action_space: gym.Space, in_dim: int, log_std_init: float = 0.0
) -> CategoricalHead | DiagGaussianHead:
    """The policy head for ``action_space``: Discrete → Categorical, 1-D Box → DiagGaussian.

    Raises:
        EnvError: for any other space (Discrete with ``start != 0`` and multi-dimensional Box
        included), naming the space.
    """
    if isinstance(action_space, gym.spaces.Discrete):
        if int(action_space.start) != 0:
            raise EnvError(
                f"action space {action_space} starts at {int(action_space.start)}; policy heads "
                "need Discrete actions numbered from 0, so shift them with a wrapper."
            )
        return CategoricalHead(in_dim, int(action_space.n))
    if isinstance(action_space, gym.spaces.Box):
        if len(action_space.shape) != 1:
            raise EnvError(
                f"action space {action_space} has shape {action_space.shape}; Box actions must "
                "be 1-D, so flatten them with a wrapper."
            )
        return DiagGaussianHead(in_dim, int(np.prod(action_space.shape)), log_std_init)
    raise EnvError(
        f"unsupported action space {action_space}; policy heads support Discrete and Box spaces."
    )
