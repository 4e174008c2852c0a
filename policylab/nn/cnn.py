"""Convolutional networks for image observations ``(C, H, W)``: Atari frames and MinAtar grids.

- :class:`NatureCNN` — Mnih et al. 2015 (Nature 518, "Methods: model architecture"): conv 32
  8×8 stride 4, conv 64 4×4 stride 2, conv 64 3×3 stride 1 (no padding), each ReLU, then a
  512-unit ReLU layer: ``(B, 4, 84, 84) → 64·7·7 = 3136 → (B, 512)``.
- :class:`MinAtarCNN` — Young & Tian 2019 (MinAtar ``examples/dqn.py``): conv 16 3×3 stride 1
  (no padding), ReLU, a 128-unit ReLU layer: ``(B, C, 10, 10) → 16·8·8 = 1024 → (B, 128)``.

Inputs are the raw observations (uint8 0..255 frames, 0/1 grids, or their float32 copies); the
network scales them inside (``x · scale``, ``scale = 1 / obs_space.high``), so replay and
rollouts may store bytes. :func:`image_torso` picks the Nature CNN for frames of at least
36 × 36 pixels (its smallest input) and the MinAtar CNN below.

:class:`CNNQNetwork` (DQN) and :class:`CNNActorCritic` (PPO, A2C: one torso shared by the policy
and value heads, as CleanRL's ``ppo_atari.py`` and SB3's CnnPolicy) put heads on a torso.
Initialisation: orthogonal, gain √2 for the torso, 0.01 for the policy logits, 1 for the value
(CleanRL ``ppo_atari.py``); PyTorch's default for the Q-network (CleanRL ``dqn_atari.py``,
MinAtar ``examples/dqn.py``).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from policylab.errors import ConfigError, EnvError
from policylab.nn.heads import Distribution, make_head
from policylab.nn.mlp import HIDDEN_GAIN, init_linear

__all__ = ["CNNActorCritic", "CNNQNetwork", "MinAtarCNN", "NatureCNN", "image_torso",
           "is_image_space", "rollout_storage", "scaled_input", "use_cnn"]

CHANNELS_LAST_MIN_BATCH = 64
"""The smallest no-grad batch the Nature CNN runs in NHWC order (measured:
benchmarks/cnn_layout.py)."""

NATURE_MIN_SIZE = 36
"""The smallest H, W the Nature CNN accepts: 36 → 8 → 3 → 1 after its three convolutions."""


def is_image_space(space: gym.Space) -> bool:
    """A uint8 Box of shape ``(C, H, W)``: what the CNNs are chosen for automatically (SB3's
    ``is_image_space`` asks the same, channels first)."""
    return (isinstance(space, gym.spaces.Box) and len(space.shape) == 3
            and space.dtype == np.uint8)


def use_cnn(policy: str, space: gym.Space) -> bool:
    """Whether a feed-forward ``policy`` option means a CNN: ``'cnn'`` always (any 3-D Box),
    ``'mlp'`` (the default) for image spaces."""
    if policy == "cnn":
        if not (isinstance(space, gym.spaces.Box) and len(space.shape) == 3):
            raise ConfigError(
                f"policy='cnn' needs (C, H, W) observations but this env has {space}; use "
                "policy='mlp' for flat observations.")
        return True
    return policy == "mlp" and is_image_space(space)


def scaled_input(x: Tensor, scale: float, dtype: torch.dtype, nhwc: bool) -> Tensor:
    """``x · scale`` in ``dtype``, laid out for the convolutions: the one conversion from stored
    observations (uint8 frames from :class:`~policylab.data.frame_replay.FrameReplay` or a
    :class:`~policylab.data.rollout.RolloutBuffer`, or float copies) to a network's input.

    ``x`` ``(B, C, H, W)`` in NCHW or NHWC (channels_last) memory order; the result is NHWC
    when ``nhwc`` (oneDNN's NHWC convolutions: same values in another memory order, training
    passes ~20% faster on CPU, small no-grad batches a little slower —
    benchmarks/cnn_layout.py), else NCHW. Values: ``float(x) · float(scale)``, rounded once,
    whatever the input's dtype and layout: a uint8's float is exact, so bytes and their float32
    copy give the same bits (tests/unit/test_cnn.py).
    """
    fmt = torch.channels_last if nhwc else torch.contiguous_format
    if x.dtype != dtype:
        # reordered while still bytes (a no-op for a rollout stored NHWC), then a fresh tensor
        # scaled in place
        return x.contiguous(memory_format=fmt).to(dtype).mul_(scale)
    return (x * scale).contiguous(memory_format=fmt)


def rollout_storage(policy: nn.Module, space: gym.Space) -> dict[str, Any]:
    """How a :class:`~policylab.data.rollout.RolloutBuffer` stores ``space``'s observations
    for ``policy`` (keyword arguments of ``RolloutBuffer.for_spaces``): for a CNN policy on an
    image space, in their own dtype (uint8) and in the memory order its torso trains in;
    float32 (``{}``: the defaults) otherwise. The training numbers are the same either way
    (tests/unit/test_rollout_images.py)."""
    if not (isinstance(policy, CNNActorCritic) and is_image_space(space)):
        return {}
    return {"obs_dtype": torch.uint8, "channels_last": bool(policy.body.channels_last)}


def _scale(space: gym.spaces.Box) -> float:
    high = float(np.max(space.high))
    return 1.0 / high if math.isfinite(high) and high > 0 else 1.0


def _conv(c_in: int, c_out: int, k: int, s: int) -> nn.Conv2d:
    conv = nn.Conv2d(c_in, c_out, k, s)
    nn.init.orthogonal_(conv.weight, HIDDEN_GAIN)
    nn.init.zeros_(conv.bias)
    return conv


class _Torso(nn.Module):
    """convolutions → flatten → one hidden ReLU layer; ``(B, C, H, W) → (B, out_dim)``."""

    channels_last = False
    """Run the convolutions in NHWC memory order on CPU (training, or batches of at least
    :data:`CHANNELS_LAST_MIN_BATCH`)."""

    def __init__(self, convs: list[tuple[int, int, int]], in_shape: tuple[int, int, int],
                 hidden: int, scale: float, orthogonal: bool = True) -> None:
        super().__init__()
        c, h, w = in_shape
        layers: list[nn.Module] = []
        for c_out, k, s in convs:
            layers += [_conv(c, c_out, k, s) if orthogonal else nn.Conv2d(c, c_out, k, s),
                       nn.ReLU()]
            c, h, w = c_out, (h - k) // s + 1, (w - k) // s + 1
        self.convs = nn.Sequential(*layers, nn.Flatten())
        self.flat_dim = c * h * w
        fc = nn.Linear(self.flat_dim, hidden)
        self.fc = nn.Sequential(init_linear(fc, HIDDEN_GAIN) if orthogonal else fc, nn.ReLU())
        self.in_shape, self.out_dim, self.scale = in_shape, hidden, float(scale)

    def nhwc(self, x: Tensor) -> bool:
        """Whether a batch ``x`` ``(B, C, H, W)`` runs the convolutions in NHWC order."""
        return self.channels_last and x.device.type == "cpu" and (
            torch.is_grad_enabled() or x.shape[0] >= CHANNELS_LAST_MIN_BATCH)

    def forward(self, obs: Tensor) -> Tensor:
        """obs ``(*batch, C, H, W)`` of any real dtype, in either memory order → features
        ``(*batch, out_dim)``."""
        batch = obs.shape[:-3]
        x = obs.reshape(-1, *self.in_shape)
        x = scaled_input(x, self.scale, self.fc[0].weight.dtype, self.nhwc(x))
        return self.fc(self.convs(x)).reshape(*batch, self.out_dim)


class NatureCNN(_Torso):
    """Mnih et al. 2015's torso (module docstring); ``(B, C, H, W) → (B, 512)``."""

    channels_last = True

    def __init__(self, in_shape: tuple[int, int, int], scale: float = 1 / 255,
                 hidden: int = 512, orthogonal: bool = True) -> None:
        if min(in_shape[1:]) < NATURE_MIN_SIZE:
            raise EnvError(f"the Nature CNN needs frames of at least {NATURE_MIN_SIZE}×"
                           f"{NATURE_MIN_SIZE} pixels, got {in_shape}; use the MinAtar CNN")
        super().__init__([(32, 8, 4), (64, 4, 2), (64, 3, 1)], in_shape, hidden, scale,
                         orthogonal)


class MinAtarCNN(_Torso):
    """Young & Tian 2019's torso (module docstring); ``(B, C, H, W) → (B, 128)``."""

    def __init__(self, in_shape: tuple[int, int, int], scale: float = 1.0,
                 hidden: int = 128, orthogonal: bool = True) -> None:
        super().__init__([(16, 3, 1)], in_shape, hidden, scale, orthogonal)


def image_torso(space: gym.spaces.Box, orthogonal: bool = True) -> _Torso:
    """The Nature CNN for frames ≥ 36 × 36, the MinAtar CNN for smaller grids; orthogonal
    init (gain √2) or PyTorch's default."""
    shape = tuple(int(s) for s in space.shape)
    if len(shape) != 3:
        raise EnvError(f"a CNN needs (C, H, W) observations, got shape {shape}")
    cls = NatureCNN if min(shape[1:]) >= NATURE_MIN_SIZE else MinAtarCNN
    return cls(shape, _scale(space), orthogonal=orthogonal)  # type: ignore[arg-type]


class CNNQNetwork(nn.Module):
    """Q(s, ·) = head(torso(s)) over ``n`` actions, optionally dueling (Wang et al. 2016).

    Shapes: ``forward(obs (B, C, H, W)) → (B, n)``; ``act(obs) → (B,)`` long.
    """

    def __init__(self, obs_space: gym.spaces.Box, n_actions: int, dueling: bool = False) -> None:
        super().__init__()
        self.dueling = bool(dueling)
        # PyTorch's default init (CleanRL dqn_atari.py's QNetwork, MinAtar examples/dqn.py)
        self.torso = image_torso(obs_space, orthogonal=False)
        self.head = nn.Linear(self.torso.out_dim, n_actions)
        self.value = nn.Linear(self.torso.out_dim, 1) if self.dueling else None

    def forward(self, obs: Tensor) -> Tensor:
        h = self.torso(obs)
        q = self.head(h)
        if self.value is None:
            return q
        # Q = V + A − mean_a A
        return self.value(h) + q - q.mean(dim=-1, keepdim=True)

    def act(self, obs: Tensor, deterministic: bool = True) -> Tensor:
        """Greedy actions argmax_a Q(s, a) (ε-greedy exploration is the trainer's job)."""
        with torch.no_grad():
            return self.forward(obs).argmax(dim=-1)

    def act_numpy(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`act` for a NumPy batch (uint8 kept as is: the torso scales) → ``(B,)``."""
        return self.act(torch.from_numpy(np.ascontiguousarray(obs))).numpy()


class CNNActorCritic(nn.Module):
    """π(·|s) and V(s) on one CNN torso (the :class:`~policylab.nn.ActorCritic` interface).

    Attributes ``shared`` (True), ``discrete``, ``has_critic``, ``body`` (the torso), ``pi`` (the
    policy head), ``v`` (a linear value head, or None with ``critic=False``).
    Shapes: obs ``(B, C, H, W)``; actions ``(B,)`` long or ``(B, act_dim)``; logp, value ``(B,)``.
    """

    recurrent = False

    def __init__(self, obs_space: gym.spaces.Box, action_space: gym.Space, critic: bool = True,
                 log_std_init: float = 0.0) -> None:
        super().__init__()
        self.obs_shape = tuple(int(s) for s in obs_space.shape)
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        self.shared, self.has_critic = True, bool(critic)
        self.body = image_torso(obs_space)
        self.pi = make_head(action_space, self.body.out_dim, log_std_init)
        self.v = init_linear(nn.Linear(self.body.out_dim, 1), 1.0) if critic else None
        # the torso's features of the last dist() input, reused by value() on the same tensor
        # (PPO's loss asks for both on one minibatch: one torso pass instead of two)
        self._memo: tuple[Tensor, Tensor] | None = None

    def actor_parameters(self) -> list[nn.Parameter]:
        return [*self.body.parameters(), *self.pi.parameters()]

    def critic_parameters(self) -> list[nn.Parameter]:
        return [] if self.v is None else list(self.v.parameters())

    def dist(self, obs: Tensor) -> Distribution:
        h = self.body(obs)
        self._memo = (obs, h) if torch.is_grad_enabled() else None
        return self.pi(h)

    def value(self, obs: Tensor) -> Tensor:
        if self.v is None:
            raise ConfigError("this CNNActorCritic was built with critic=False and has no "
                              "value function; build it with critic=True to call value().")
        memo, self._memo = self._memo, None
        h = memo[1] if memo is not None and memo[0] is obs else self.body(obs)
        return self.v(h).squeeze(-1)

    def act(self, obs: Tensor, deterministic: bool = False) -> Tensor:
        with torch.no_grad():
            d = self.pi(self.body(obs))
            return d.mode() if deterministic else d.sample()

    def forward(self, obs: Tensor) -> Tensor:
        return self.act(obs, True)

    def act_logp(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
        """``(action, logp, value)`` without gradients: with one shared torso V(s_t) costs a
        linear layer here, so the rollout (:func:`policylab.data.collect`) does not run the
        CNN on the whole rollout again for it (value None without a critic)."""
        with torch.no_grad():
            h = self.body(obs)
            d = self.pi(h)
            a = d.sample()
            v = None if self.v is None else self.v(h).squeeze(-1)
            return a, d.log_prob(a), v

    def act_value(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(action, logp, value)`` from one torso pass, without gradients."""
        with torch.no_grad():
            h = self.body(obs)
            d = self.pi(h)
            a = d.sample()
            v = self.v(h).squeeze(-1) if self.v is not None else torch.zeros(h.shape[0])
            return a, d.log_prob(a), v
