"""Networks of the value-based and off-policy actor-critic algorithms.

- :class:`QNetwork` — Q(s, ·) for Discrete actions, ``(B, obs_dim) → (B, n)``, optionally with a
  dueling head Q = V + A − mean_a A (Wang et al. 2016); ``act`` is argmax_a Q.
- :class:`EnsembleQ` — ``K`` independent critics Q_k(s, a) evaluated as one batched network:
  weights ``(K, in, out)``, one ``torch.baddbmm`` per layer for all members (TD3 / SAC's twin
  critics with K = 2 cost one call per layer instead of two).
- :class:`DeterministicActor` — μ(s) = tanh(f(s)) ∈ [−1, 1] (DDPG, TD3).
- :class:`TanhGaussianActor` — a = tanh(u), u ~ N(μ(s), σ(s)²) with the change-of-variables
  log-density (SAC, Haarnoja et al. 2018, appendix C).

Layers use PyTorch's default ``nn.Linear`` initialisation, as the reference off-policy
implementations do. Observations are float32 tensors ``(B, obs_dim)``; actions live in the
policy's space (Box actions in [−1, 1]; the environment rescales).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import numpy as np
import torch
from torch import Tensor, nn

from policylab.nn import fastmlp
from policylab.nn.mlp import make_activation
from policylab.optim.fused import adam_state_lists

__all__ = ["DeterministicActor", "EnsembleLinear", "EnsembleQ", "QNetwork", "TanhGaussianActor",
           "adam", "adam_step", "dense", "flush_denormal", "polyak", "polyak_tensors",
           "rllab_init_"]


def dense(in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "relu"
          ) -> nn.Sequential:
    """``Linear → act → … → Linear`` with default init. Shapes: ``(*, in_dim) → (*, out_dim)``."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, int(width)), make_activation(activation)]
        last = int(width)
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class QNetwork(nn.Module):
    """Q(s, ·) over ``n`` discrete actions.

    ``dueling=False``: an MLP ``obs_dim → hidden → n``. ``dueling=True``: the hidden layers form
    a shared torso feeding a value stream V(s) and an advantage stream A(s, ·), combined as
    Q(s, a) = V(s) + A(s, a) − (1/n) Σ_a' A(s, a') (Wang et al. 2016, eq. 9).

    Shapes: ``forward(obs (B, obs_dim)) -> (B, n)``; ``act(obs) -> (B,)`` long.
    """

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int] = (64, 64),
                 activation: str = "relu", dueling: bool = False) -> None:
        super().__init__()
        self.dueling = bool(dueling)
        if not self.dueling:
            self.q = dense(obs_dim, hidden, n_actions, activation)
        else:
            hidden = tuple(hidden)
            self.torso = dense(obs_dim, hidden[:-1], hidden[-1], activation) if hidden else (
                nn.Identity())
            self.torso_act = make_activation(activation) if hidden else nn.Identity()
            feat = hidden[-1] if hidden else obs_dim
            self.value = nn.Linear(feat, 1)
            self.advantage = nn.Linear(feat, n_actions)

    def forward(self, obs: Tensor) -> Tensor:
        if not self.dueling:
            if not torch.is_grad_enabled() and fastmlp.supports(self.q):
                # inference (targets, evaluation): no module calls, activations in place
                return fastmlp.mlp_forward(self.q, obs)[0]
            return self.q(obs)
        h = self.torso_act(self.torso(obs))
        adv = self.advantage(h)
        # Q = V + A − mean_a A  (identifiable: the mean advantage is zero)
        return self.value(h) + adv - adv.mean(dim=-1, keepdim=True)

    def act_numpy(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`act` for a NumPy batch ``(B, obs_dim)`` → ``(B,)`` int64 (the per-env-step
        call of DQN's ε-greedy loop: no tensor round trip where the NumPy forward runs)."""
        if not self.dueling and obs.shape[0] <= fastmlp.NUMPY_ACT_MAX_BATCH:
            q = fastmlp.numpy_forward(self.q, np.asarray(obs, dtype=np.float32))
            if q is not None:
                return q.argmax(axis=-1)
        return self.act(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    def act(self, obs: Tensor, deterministic: bool = True) -> Tensor:
        """Greedy actions argmax_a Q(s, a), without gradients; exploration (ε-greedy) is the
        trainer's job."""
        if (not self.dueling and obs.ndim == 2 and obs.shape[0] <= fastmlp.NUMPY_ACT_MAX_BATCH
                and obs.device.type == "cpu"):
            # acting runs once per env step: NumPy is ~3× faster than torch on a few rows
            q = fastmlp.numpy_forward(self.q, obs.numpy(force=True))
            if q is not None:
                return torch.from_numpy(q.argmax(axis=-1))
        with torch.no_grad():
            return self.forward(obs).argmax(dim=-1)


class EnsembleLinear(nn.Module):
    """``K`` independent linear layers applied as one batched matmul.

    Shapes: input ``(K, B, in)`` (or ``(B, in)``, shared by all members), output ``(K, B, out)``.
    Each member has nn.Linear's default init, U(−1/√in, 1/√in).
    """

    def __init__(self, k: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(k, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(k, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: Tensor, frozen: bool = False) -> Tensor:
        """``frozen=True`` treats the weights as constants (gradients reach ``x`` only)."""
        if x.dim() == 2:
            x = x.expand(self.weight.shape[0], *x.shape)
        w, b = (self.weight.detach(), self.bias.detach()) if frozen else (self.weight, self.bias)
        # y_k = b_k + x_k W_k, all members in one call
        return torch.baddbmm(b, x, w)


RLLAB_OUT_BOUND = 3e-3
"""Half-width of the uniform init of an output layer's weights and biases in rllab's DDPG
networks (Lillicrap et al. 2015, §7: "so the initial outputs are near zero")."""


@torch.no_grad()
def rllab_init_(layers: Sequence[nn.Module]) -> None:
    """rllab 450f0f7's DDPG initialisation, in place, for a network's linear layers in order
    (``nn.Linear`` or :class:`EnsembleLinear`): hidden weights Lasagne's ``HeUniform()`` —
    U(±√(3 / fan_in)), gain 1 — and zero hidden biases (rllab ``DeterministicMLPPolicy`` /
    ``ContinuousMLPQFunction``), the last layer's weights and biases U(±3·10⁻³)."""
    for i, layer in enumerate(layers):
        w, b = layer.weight, layer.bias
        fan_in = w.shape[1]  # weights are (out, in) in nn.Linear, (K, in, out) in EnsembleLinear
        if i < len(layers) - 1:
            bound = math.sqrt(3.0 / fan_in)
            w.uniform_(-bound, bound)
            b.zero_()
        else:
            w.uniform_(-RLLAB_OUT_BOUND, RLLAB_OUT_BOUND)
            b.uniform_(-RLLAB_OUT_BOUND, RLLAB_OUT_BOUND)


class EnsembleQ(nn.Module):
    """``K`` critics Q_k(s, a), one batched network. Shapes: ``(B, obs_dim), (B, act_dim) →
    (K, B)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 k: int = 2, activation: str = "relu") -> None:
        super().__init__()
        self.k = int(k)
        dims = [obs_dim + act_dim, *map(int, hidden), 1]
        self.layers = nn.ModuleList(EnsembleLinear(k, a, b) for a, b in zip(dims, dims[1:]))
        self.activation = make_activation(activation)

    def forward(self, obs: Tensor, act: Tensor, frozen: bool = False) -> Tensor:
        """Q_k(s, a) for every member, ``(K, B)``. ``frozen=True``: the critics' weights are
        constants, so an actor loss through Q sends gradients to the actions only (one backward
        can then serve critic and actor losses without mixing them)."""
        h = torch.cat([obs, act], dim=-1)
        for layer in self.layers[:-1]:
            h = self.activation(layer(h, frozen))
        return self.layers[-1](h, frozen).squeeze(-1)


class DeterministicActor(nn.Module):
    """μ(s) = tanh(f(s)) ∈ [−1, 1]^d. Shapes: ``(B, obs_dim) → (B, act_dim)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 activation: str = "relu") -> None:
        super().__init__()
        self.net = dense(obs_dim, hidden, act_dim, activation)

    def forward(self, obs: Tensor) -> Tensor:
        return torch.tanh(self.net(obs))

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = True) -> Tensor:
        """μ(s); exploration noise is added by the trainer."""
        return self.forward(obs)


LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
"""Range of the actor's log σ (squashed smoothly with tanh, as in CleanRL's SAC)."""

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG2 = math.log(2.0)


class TanhGaussianActor(nn.Module):
    """π(·|s): a = tanh(u), u ~ N(μ(s), diag σ(s)²), with a shared torso and two linear heads.

    log π(a|s) = Σ_i [log N(u_i; μ_i, σ_i) − log(1 − tanh² u_i)], where
    log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u)) (numerically stable).

    Shapes: ``(B, obs_dim)`` → actions ``(B, act_dim)`` in (−1, 1), log-probs ``(B,)``.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256),
                 activation: str = "relu") -> None:
        super().__init__()
        hidden = tuple(int(h) for h in hidden)
        self.torso = nn.Sequential(dense(obs_dim, hidden[:-1], hidden[-1], activation),
                                   make_activation(activation)) if hidden else nn.Identity()
        feat = hidden[-1] if hidden else obs_dim
        self.mean = nn.Linear(feat, act_dim)
        self.log_std = nn.Linear(feat, act_dim)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(μ, log σ), each ``(B, act_dim)``; log σ ∈ [LOG_STD_MIN, LOG_STD_MAX]."""
        h = self.torso(obs)
        log_std = torch.tanh(self.log_std(h))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1.0)
        return self.mean(h), log_std

    def sample(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Reparameterised a = tanh(μ + σ ξ), ξ ~ N(0, I), and log π(a|s). Gradients flow."""
        mean, log_std = self.forward(obs)
        xi = torch.randn_like(mean)
        u = mean + log_std.exp() * xi
        # log N(u; μ, σ) = −ξ²/2 − log σ − ½ log 2π
        log_normal = -0.5 * xi.pow(2) - log_std - _HALF_LOG_2PI
        log_det = 2.0 * (_LOG2 - u - nn.functional.softplus(-2.0 * u))
        return torch.tanh(u), (log_normal - log_det).sum(-1)

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = False) -> Tensor:
        """tanh(μ(s)) when deterministic, else a sample."""
        if deterministic:
            return torch.tanh(self.forward(obs)[0])
        return self.sample(obs)[0]


# ----------------------------------------------------------------------------- training helpers
def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with PyTorch's fused kernel where it exists (same maths, ~3× less overhead than the
    per-tensor loop on small networks)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


@torch.no_grad()
def adam_step(opt: torch.optim.Adam, max_grad_norm: float | None = None,
              flat_grad: Tensor | None = None) -> None:
    """``opt.step()`` then ``zero_grad``, as one fused-kernel call on ``opt``'s own state.

    Same maths and the same state tensors as ``torch.optim.Adam(fused=True)`` (so checkpoints
    and ``opt.step()`` stay interchangeable), without its per-call bookkeeping, which costs more
    than the update itself for small networks (~0.5 ms per step measured). Parameters without a
    gradient are skipped, as Adam does. Optional global-norm gradient clipping; ``flat_grad``,
    a vector of which all the gradients are views (:func:`policylab.nn.fastmlp.mlp_backward`
    returns one), makes the clip one norm and one multiply.
    Falls back to ``opt.step()`` where the fused kernel is missing or the group is not plain Adam.
    """
    group = opt.param_groups[0]
    params = [p for g in opt.param_groups for p in g["params"] if p.grad is not None]
    grads = [p.grad for p in params]
    if max_grad_norm is not None and flat_grad is not None:
        norm = torch.linalg.vector_norm(flat_grad)
        flat_grad.mul_(torch.clamp(max_grad_norm / (norm + 1e-6), max=1.0))
    elif max_grad_norm is not None and grads:
        norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        torch._foreach_mul_(grads, torch.clamp(max_grad_norm / (norm + 1e-6), max=1.0))
    plain = (len(opt.param_groups) == 1 and not group["weight_decay"] and not group["amsgrad"]
             and not group["maximize"] and hasattr(torch, "_fused_adam_"))
    if not plain:
        opt.step()
    else:
        exp_avgs, exp_avg_sqs, steps = adam_state_lists(opt, params)
        torch._foreach_add_(steps, 1.0)
        beta1, beta2 = group["betas"]
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False,
                           lr=float(group["lr"]), beta1=beta1, beta2=beta2, weight_decay=0.0,
                           eps=group["eps"], maximize=False)
    for p in params:
        p.grad = None


@contextmanager
def flush_denormal() -> Iterator[None]:
    """Flush denormal floats to zero while training.

    Adam's second moments of rarely active units decay into denormals, which x86 CPUs process
    ~10× slower (measured: a fused Adam step of a 256×256 layer 1.2 ms instead of 0.09 ms).
    Values below 1.2e-38 become 0; no result that matters changes.
    """
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


@torch.no_grad()
def polyak(target: nn.Module, online: nn.Module, tau: float) -> None:
    """θ⁻ ← τ θ + (1 − τ) θ⁻ over all parameters in one foreach call (a copy when τ = 1)."""
    polyak_tensors(list(target.parameters()), list(online.parameters()), tau)


def polyak_tensors(targets: list[Tensor], onlines: list[Tensor], tau: float) -> None:
    """:func:`polyak` on lists of tensors (a hot loop lists its parameters once)."""
    if tau >= 1.0:
        torch._foreach_copy_(targets, onlines)
    else:
        torch._foreach_lerp_(targets, onlines, tau)
