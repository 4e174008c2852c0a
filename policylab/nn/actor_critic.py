"""The policy (actor) and value function (critic) used by the on-policy algorithms.

``ActorCritic`` maps observations to a distribution π(·|s) and a value V(s):

- ``shared=False`` (default): two separate MLPs, ``body → pi`` for the actor and ``v`` for the
  critic, each with the given hidden widths;
- ``shared=True``: one torso ``body`` feeding both the policy head ``pi`` and a linear value
  head ``v``.

Observations must be float32 tensors of shape ``(*batch, *obs_shape)``; any leading batch shape
works (``(B,)`` for acting, ``(T, N)`` for a whole rollout).  Environments return float64 numpy
arrays: callers (``collect``, ``Agent.predict``) cast them with
``torch.as_tensor(obs, dtype=torch.float32)`` — this module does no conversion.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from policylab.errors import ConfigError, EnvError
from policylab.nn import fastmlp
from policylab.nn.heads import _HALF_LOG_2PI, DiagGaussianHead, Distribution, make_head
from policylab.nn.mlp import HIDDEN_GAIN, init_linear, make_activation, mlp

_linear = F.linear

VALUE_OUT_GAIN = 1.0
"""Orthogonal gain of the value output layer."""


def torso(in_dim: int, hidden: Sequence[int], activation: str = "tanh") -> nn.Module:
    """Hidden layers only, ``(*, in_dim) → (*, hidden[-1])``, each followed by the activation.

    ``hidden=()`` gives ``nn.Identity`` (features are the flattened observation).
    """
    hidden = tuple(int(h) for h in hidden)
    if not hidden:
        make_activation(activation)  # still reject an unknown name
        return nn.Identity()
    layers = mlp(in_dim, hidden[:-1], hidden[-1], activation, out_gain=HIDDEN_GAIN)
    return nn.Sequential(*layers, make_activation(activation))


class ActorCritic(nn.Module):
    """π(·|s) and V(s) for a Box observation space and a Discrete or 1-D Box action space.

    Args:
        obs_space: a ``gymnasium.spaces.Box``; observations are flattened to
            ``obs_dim = prod(obs_space.shape)`` features.
        action_space: ``Discrete(n)`` (Categorical policy) or ``Box((act_dim,))`` (diagonal
            Gaussian with a state-independent log-std).
        hidden: hidden-layer widths of each MLP (``()`` gives linear models).
        activation: a name from :data:`policylab.nn.mlp.ACTIVATIONS`.
        shared: one torso for actor and critic instead of two networks.
        critic: build a value function; with ``critic=False`` (e.g. REINFORCE) ``value`` raises
            and ``act_value`` returns zero values.
        log_std_init: initial log σ of a Gaussian policy.

    Attributes:
        body: the actor torso (shared with the critic when ``shared=True``).
        pi: the policy head (:class:`~policylab.nn.heads.CategoricalHead` or
            :class:`~policylab.nn.heads.DiagGaussianHead`).
        v: the critic: an MLP over observations, or a linear layer over ``body``'s features
            when ``shared=True``; ``None`` when ``critic=False``.

    Shapes: obs ``(B, *obs_shape)`` float32; actions ``(B,)`` long (Discrete) or
    ``(B, act_dim)`` float32 (Box); logp and value ``(B,)``.
    """

    def __init__(
        self,
        obs_space: gym.Space,
        action_space: gym.Space,
        hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
        shared: bool = False,
        critic: bool = True,
        log_std_init: float = 0.0,
    ) -> None:
        super().__init__()
        if not isinstance(obs_space, gym.spaces.Box):
            raise EnvError(
                f"unsupported observation space {obs_space}; ActorCritic needs a Box observation "
                "space, so wrap the env with gymnasium.wrappers.FlattenObservation."
            )
        hidden = tuple(int(h) for h in hidden)
        self.obs_shape: tuple[int, ...] = tuple(int(s) for s in obs_space.shape)
        self.obs_dim = int(np.prod(self.obs_shape))
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        self.shared = bool(shared)
        self.has_critic = bool(critic)
        feat_dim = hidden[-1] if hidden else self.obs_dim

        self.body = torso(self.obs_dim, hidden, activation)
        self.pi = make_head(action_space, feat_dim, log_std_init)
        self.v: nn.Module | None
        if not critic:
            self.v = None
        elif shared:
            self.v = init_linear(nn.Linear(feat_dim, 1), VALUE_OUT_GAIN)
        else:
            self.v = mlp(self.obs_dim, hidden, 1, activation, out_gain=VALUE_OUT_GAIN)

    @property
    def _actor_net(self) -> nn.Sequential:
        """``body`` and the head's output layer as one Sequential (the same modules, not
        registered as children), for :func:`policylab.nn.fastmlp.numpy_forward`."""
        modules = self._modules
        body, head = modules["body"], modules["pi"]
        cached = self.__dict__.get("_actor_seq")
        if cached is not None and cached[0] is body and cached[1] is head:
            return cached[2]
        last = head.logits if self.discrete else head.mean
        parts = list(body) if isinstance(body, nn.Sequential) else [body]
        net = nn.Sequential(*parts, last)
        self.__dict__["_actor_seq"] = (body, head, net)
        return net

    # ------------------------------------------------------------------ helpers
    def _flat(self, obs: Tensor) -> Tensor:
        """``(*batch, *obs_shape) → (*batch, obs_dim)``."""
        if len(self.obs_shape) == 1:
            return obs
        batch = obs.shape[: obs.ndim - len(self.obs_shape)]
        return obs.reshape(*batch, self.obs_dim)

    def _no_critic(self) -> ConfigError:
        return ConfigError(
            "this ActorCritic was built with critic=False and has no value function; "
            "build it with critic=True to call value()."
        )

    def actor_parameters(self) -> list[nn.Parameter]:
        """Parameters of π (``body`` and ``pi``; the torso too when shared) — TRPO's θ."""
        return [*self.body.parameters(), *self.pi.parameters()]

    def critic_parameters(self) -> list[nn.Parameter]:
        """Parameters that only V uses (empty when ``critic=False``)."""
        return [] if self.v is None else list(self.v.parameters())

    # ------------------------------------------------------------------ API
    def dist(self, obs: Tensor) -> Distribution:
        """π(·|s) for obs ``(B, *obs_shape)``: a Categorical ``(B, n)`` or DiagGaussian
        ``(B, act_dim)``."""
        return self.pi(self.body(self._flat(obs)))

    def value(self, obs: Tensor) -> Tensor:
        """V(s) for obs ``(B, *obs_shape)``, shape ``(B,)``.

        Raises:
            ConfigError: when the module was built with ``critic=False``.
        """
        if self.v is None:
            raise self._no_critic()
        x = self._flat(obs)
        if self.shared:
            x = self.body(x)
        return self.v(x).squeeze(-1)

    def act(self, obs: Tensor, deterministic: bool = False) -> Tensor:
        """Actions for obs ``(B, *obs_shape)``, without gradients.

        ``deterministic=True`` returns the mode (argmax / mean), otherwise a sample.
        Returns ``(B,)`` long for Discrete, ``(B, act_dim)`` float32 for Box.
        """
        with torch.no_grad():
            d = self.dist(obs)
            return d.mode() if deterministic else d.sample()

    def forward(self, obs: Tensor) -> Tensor:
        """``act(obs, deterministic=True)`` — what ``Agent`` uses for inference."""
        return self.act(obs, True)

    def act_logp(self, obs: Tensor) -> tuple[Tensor, Tensor, None]:
        """One no-grad actor pass for rollouts: ``(action, logp, None)``.

        Like :meth:`act_value` without the critic: :func:`policylab.data.collect` then
        evaluates V for the whole rollout in one batched call, which costs far less than a
        critic pass per step. The torso runs without module-call overhead where it is a plain
        MLP (:mod:`policylab.nn.fastmlp`); this runs once per environment step.
        """
        with torch.no_grad():
            x = self._flat(obs)
            if x.shape[0] <= fastmlp.NUMPY_ACT_MAX_BATCH and x.device.type == "cpu":
                out = fastmlp.numpy_forward(self._actor_net, x.numpy())
                if out is not None:  # None: not a plain MLP, or not on the CPU
                    return (*self.pi.sample_numpy(out), None)
            if self.pi.__class__ is DiagGaussianHead:
                layers = fastmlp._layers(self._actor_net)
                if layers is not None:
                    return self._act_logp_gaussian(x, layers)
            d = self.dist(obs)
            action = d.sample()
            return action, d.log_prob(action), None

    def _act_logp_gaussian(self, x: Tensor, layers: list) -> tuple[Tensor, Tensor, None]:
        """:meth:`act_logp`'s torch pass for a plain-MLP Gaussian policy without the module
        calls and the distribution object: the same kernels on the same shapes in the same
        order (``linear``, in-place activations, ``randn_like``, ``DiagGaussian``'s sample
        and log-density ops), so the same bits — tested against the readable pass."""
        h = x
        for lin, act in layers:
            h = _linear(h, lin.weight, lin.bias)
            if act is nn.Tanh:
                h = h.tanh_()
            elif act is nn.ReLU:
                h = h.relu_()
        mean = h  # (B, d); the last layer is the head's mean
        log_std = self.pi.log_std.expand_as(mean)
        std = log_std.exp()
        action = mean + std * torch.randn_like(mean)
        z = (action - mean) / std
        logp = (-0.5 * z.square() - log_std).sum(-1) - _HALF_LOG_2PI * mean.shape[-1]
        return action, logp, None

    def act_value(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """One no-grad pass for rollouts: ``(action, logp, value)``.

        ``action`` is sampled from π(·|s) (shape as in :meth:`act`), ``logp = log π(a|s)``
        ``(B,)`` and ``value = V(s)`` ``(B,)`` — zeros when ``critic=False``.
        """
        with torch.no_grad():
            x = self._flat(obs)
            features = self.body(x)
            d = self.pi(features)
            action = d.sample()
            logp = d.log_prob(action)
            if self.v is None:
                value = torch.zeros_like(logp)
            elif self.shared:
                value = self.v(features).squeeze(-1)
            else:
                value = self.v(x).squeeze(-1)
            return action, logp, value
