"""PPO — Proximal Policy Optimization (Schulman et al. 2017, arXiv:1707.06347).

Each iteration collects ``num_steps × num_envs`` transitions with the current policy π_old,
computes GAE(λ) advantages Â (Schulman et al. 2016), then takes ``update_epochs`` passes of
minibatch Adam steps on one of the paper's two surrogate objectives:

Clipped surrogate (§3), with r(θ) = π_θ(a|s) / π_old(a|s):

    L^CLIP(θ) = E[ min( r(θ) Â, clip(r(θ), 1 − ε, 1 + ε) Â ) ]

Adaptive KL penalty (§4): maximise E[ r(θ) Â ] − β KL[π_old ‖ π_θ]; after each iteration
β ← β·2 if KL > 1.5 d_targ, β ← β/2 if KL < d_targ / 1.5.

The loss minimised is  −L + c_v (V_θ(s) − V^targ)² − c_ent H[π_θ(·|s)]  (eq. 9).
Options: value clipping, target-KL early stop, linear learning-rate (and clip-range) annealing,
``baseline='linear'`` (rllab's linear time-feature baseline in place of the critic).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import numpy as np
import torch

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, explained_variance
from policylab.data.baselines import RolloutLinearBaseline, collect_gae
from policylab.data.sequence import (
    RecurrentState,
    SequenceBatch,
    SequenceBuffer,
    collect_sequences_gae,
)
from policylab.envs import atari
from policylab.nn import ActorCritic, fastmlp
from policylab.nn.cnn import CNNActorCritic, use_cnn
from policylab.nn.qnets import adam_step
from policylab.nn.recurrent import (
    POLICY_KINDS,
    RECURRENT_KINDS,
    build_recurrent,
    check_recurrent_config,
    is_recurrent,
)
from policylab.optim.fused import flat_adam_state, make_train_step
from policylab.registry import register
from policylab.run import Run


@dataclass
class Config(BaseConfig):
    """Defaults: RL-Zoo's tuned CartPole-v1 settings (8 × 32 steps, one 256-row minibatch, 20
    epochs, γ 0.98, λ 0.8, Adam 1e-3 and ε 0.2 both annealed to 0, 100k steps), which solve
    CartPole-v1 on seeds 0-4 (docs/defaults.md); continuous control wants longer rollouts
    (docs/algos/ppo.md)."""

    total_timesteps: int = 100_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 1e-3
    """Adam step size (annealed linearly to 0 when anneal_lr)."""
    anneal_lr: bool = True
    """Decay the learning rate linearly to 0 over training."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_workers: int = 0
    """Ray rollout workers sharing the num_envs copies (0: sample in this process)."""
    num_steps: int = 32
    """Steps per copy per iteration (rollout length T)."""
    gamma: float = 0.98
    """Discount factor γ."""
    gae_lambda: float = 0.8
    """GAE λ: 0 gives the one-step TD error, 1 the Monte-Carlo return."""
    baseline: str = "value"
    """V in the GAE advantages: 'value' (the critic, trained in the loss) or 'linear' (rllab's
    time-feature baseline, ridge-fitted on each batch's returns; no critic, no value loss)."""
    linear_reg: float = 1e-5
    """Initial ridge coefficient of the linear baseline (×10 while the solve is ill-posed)."""
    num_minibatches: int = 1
    """Minibatches per epoch; batch_size = num_envs·num_steps / num_minibatches."""
    update_epochs: int = 20
    """Passes over each rollout."""
    loss: str = "clip"
    """Surrogate: 'clip' (L^CLIP) or 'kl' (adaptive KL penalty)."""
    clip_eps: float = 0.2
    """Clip range ε of the probability ratio."""
    anneal_clip: bool = True
    """Decay clip_eps linearly to 0 over training (RL-Zoo style)."""
    kl_target: float = 0.01
    """d_targ of the adaptive KL penalty (loss='kl')."""
    kl_beta: float = 0.1
    """Initial KL coefficient β (loss='kl'); it adapts within a few iterations."""
    clip_vloss: bool = False
    """Clip the value update to ±clip_eps around the old value estimate."""
    norm_adv: bool = True
    """Standardize advantages within each minibatch."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient c_ent."""
    vf_coef: float = 0.5
    """Value-loss coefficient c_v."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    target_kl: float | None = None
    """Stop the epochs of an iteration early once the approximate KL exceeds this."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor and critic MLPs."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    policy: str = "mlp"
    """'mlp' (feed-forward, ``hidden``; for uint8 image observations the CNN of
    :mod:`policylab.nn.cnn`, one torso for actor and critic), 'cnn' (that CNN for any (C, H, W)
    Box), or 'gru' / 'lstm': one recurrent layer fed [obs, previous action], with its own
    recurrent critic; minibatches of whole env columns (docs/internals.md, "Recurrent
    policies")."""
    rnn_hidden: int = 32
    """Units of the recurrent layer (policy='gru'/'lstm'; rllab: 32)."""
    clip_reward: bool = True
    """Atari ids only: the learner sees sign(r) (episode returns stay the game's score)."""
    terminal_on_life_loss: bool = False
    """Atari ids only: a lost life ends the learner's episode, the game goes on (docs/envs.md)."""
    closed_form: bool = True
    """Eager steps with the hand-derived gradient of the loss (:func:`ppo_loss_grad`) instead
    of autograd, for plain-MLP actor and critic; the same numbers to float rounding. On the
    CPU the whole step runs in NumPy (:func:`make_numpy_step`)."""
    compile: bool = False
    """torch.compile the train step, 5 minibatch steps per call. Against the eager NumPy step
    only ~10% faster on a 64-64 network, for ~50 s of CPU to compile the first time and ~4 s
    from PyTorch's cache: it pays for runs of millions of steps or wider networks
    (docs/algos/ppo.md, "When compile=True pays")."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "num_steps", "num_minibatches",
                 "update_epochs", "clip_eps", "kl_target", "max_grad_norm")
        non_negative(self, "ent_coef", "vf_coef", "kl_beta")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "gae_lambda", 0.0, 1.0)
        one_of(self, "loss", ("clip", "kl"))
        check_recurrent_config(self, (*POLICY_KINDS, "cnn"))
        if self.compile and self.policy in RECURRENT_KINDS:
            from policylab.errors import ConfigError

            raise ConfigError(
                f"ppo option compile=True works with policy='mlp' only, not "
                f"policy={self.policy!r}; drop compile for a recurrent policy."
            )
        one_of(self, "baseline", ("value", "linear"))
        positive(self, "linear_reg")
        if self.target_kl is not None:
            positive(self, "target_kl")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            from policylab.errors import ConfigError

            raise ConfigError(
                f"ppo option num_minibatches={self.num_minibatches} must divide the batch "
                f"num_envs·num_steps={self.num_envs * self.num_steps}; pick a divisor."
            )


# ----------------------------------------------------------------------------- losses
def clipped_surrogate_loss(logp: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor,
                           clip_eps: float | torch.Tensor) -> torch.Tensor:
    """−L^CLIP = −E[min(r Â, clip(r, 1−ε, 1+ε) Â)], r = exp(logp − logp_old).  Shapes: (B,)."""
    ratio = torch.exp(logp - logp_old)
    return -torch.min(ratio * adv, torch.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv).mean()


def kl_penalty_loss(logp: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor,
                    kl: torch.Tensor, beta: float | torch.Tensor) -> torch.Tensor:
    """−(E[r Â] − β KL[π_old ‖ π_θ]).  Shapes: logp, logp_old, adv, kl: (B,)."""
    ratio = torch.exp(logp - logp_old)
    return -(ratio * adv).mean() + beta * kl.mean()


def value_loss(value: torch.Tensor, v_target: torch.Tensor, value_old: torch.Tensor | None = None,
               clip_eps: float | torch.Tensor | None = None) -> torch.Tensor:
    """½ E[(V − V^targ)²]; with clipping, the max of the clipped and unclipped errors."""
    err = (value - v_target) ** 2
    if clip_eps is not None and value_old is not None:
        v_clipped = value_old + torch.clamp(value - value_old, -clip_eps, clip_eps)
        err = torch.max(err, (v_clipped - v_target) ** 2)
    return 0.5 * err.mean()


def ppo_loss(policy: ActorCritic, obs: torch.Tensor, act: torch.Tensor, logp_old: torch.Tensor,
             adv: torch.Tensor, v_target: torch.Tensor, value_old: torch.Tensor,
             clip_eps: torch.Tensor, beta: torch.Tensor, idx: torch.Tensor, *, loss_kind: str,
             norm_adv: bool, clip_vloss: bool, vf_coef: float, ent_coef: float,
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """The minibatch ``idx`` of the flat rollout → (loss, stats).

    loss = pg_loss + c_v·v_loss − c_ent·entropy; stats = [pg_loss, v_loss, entropy, approx_kl,
    clip_frac]. A pure function of its inputs, so it can be compiled as one graph.
    """
    obs, act, logp_old, adv = obs[idx], act[idx], logp_old[idx], adv[idx]
    dist = policy.dist(obs)
    logp = dist.log_prob(act)
    # without a critic (baseline='linear') v_loss is the baseline's error, a constant
    value = policy.value(obs) if policy.has_critic else value_old[idx]
    if norm_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    log_ratio = logp - logp_old
    # k3 estimator of KL[π_old ‖ π_θ]: unbiased and never negative
    kl = (torch.exp(log_ratio) - 1.0) - log_ratio
    if loss_kind == "clip":
        pg_loss = clipped_surrogate_loss(logp, logp_old, adv, clip_eps)
    else:
        pg_loss = kl_penalty_loss(logp, logp_old, adv, kl, beta)
    v_loss = value_loss(value, v_target[idx], value_old[idx], clip_eps if clip_vloss else None)
    entropy = dist.entropy().mean()
    loss = pg_loss + vf_coef * v_loss - ent_coef * entropy
    with torch.no_grad():
        clip_frac = ((torch.exp(log_ratio) - 1.0).abs() > clip_eps).float().mean()
        stats = torch.stack([pg_loss, v_loss, entropy, kl.mean(), clip_frac])
    return loss, stats


STATS = ("pg_loss", "v_loss", "entropy", "approx_kl", "clip_frac")


# ----------------------------------------------------------------------------- speed path
def ppo_loss_grad(out: torch.Tensor, value: torch.Tensor, act: torch.Tensor,
                  logp_old: torch.Tensor, adv: torch.Tensor, v_target: torch.Tensor,
                  value_old: torch.Tensor, clip_eps: torch.Tensor, beta: torch.Tensor,
                  log_std: torch.Tensor | None, *, loss_kind: str, norm_adv: bool,
                  clip_vloss: bool, vf_coef: float, ent_coef: float,
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """:func:`ppo_loss`'s gradient with respect to the networks' outputs, in closed form.

    ``out`` is the actor's output on a minibatch (logits ``(B, n)``, or the Gaussian mean
    ``(B, d)`` with ``log_std`` ``(d,)``), ``value`` the critic's ``(B,)``. With r = exp(logp −
    logp_old), B the minibatch size and Â the (normalized) advantages:

        ∂(−L^CLIP)/∂logp = −Â r / B  where the unclipped term is the minimum, else 0
        ∂(−E[r Â] + β KL)/∂logp = (−Â r + β (r − 1)) / B        (k3 KL = r − 1 − log r)
        Categorical: ∂logp/∂z = onehot(a) − π,   ∂H/∂z = −π ⊙ (log π + H)
        Gaussian:    ∂logp/∂μ = (a − μ)/σ²,       ∂logp/∂log σ = ((a − μ)/σ)² − 1,  ∂H/∂log σ = 1
        ∂(c_v · ½ E[(V − V^targ)²])/∂V = c_v (V − V^targ) / B   (clipped: the larger error's)

    Returns (∂loss/∂out, ∂loss/∂value, ∂loss/∂log_std or None, stats as :func:`ppo_loss`).
    The autograd definition :func:`ppo_loss` stays the reference; a unit test holds them equal.
    """
    B = out.shape[0]
    if norm_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    if log_std is None:
        logpi = torch.log_softmax(out, -1)  # (B, n) log π
        pi = logpi.exp()
        logp = logpi.gather(1, act.long()[:, None]).squeeze(1)
        ent_rows = -(pi * logpi).sum(-1)
        entropy = ent_rows.mean()
    else:
        std = log_std.exp()
        z = (act - out) / std  # (B, d)
        logp = (-0.5 * z.square() - log_std).sum(-1) - 0.5 * math.log(2 * math.pi) * out.shape[1]
        entropy = log_std.sum() + (0.5 + 0.5 * math.log(2 * math.pi)) * out.shape[1]
    log_ratio = logp - logp_old
    ratio = log_ratio.exp()
    kl = (ratio - 1.0) - log_ratio
    if loss_kind == "clip":
        unclipped, clipped = ratio * adv, ratio.clamp(1.0 - clip_eps, 1.0 + clip_eps) * adv
        pg_loss = -torch.min(unclipped, clipped).mean()
        g_logp = torch.where(unclipped <= clipped, -adv * ratio, 0.0) / B
    else:
        pg_loss = -(ratio * adv).mean() + beta * kl.mean()
        g_logp = (-adv * ratio + beta * (ratio - 1.0)) / B
    err = value - v_target
    if clip_vloss:
        v_clipped = value_old + (value - value_old).clamp(-clip_eps, clip_eps)
        err_c = v_clipped - v_target
        inside = ((value - value_old).abs() <= clip_eps).to(value.dtype)
        e_u, e_c = err.square(), err_c.square()
        # torch.max splits the gradient evenly at a tie
        w_u = torch.where(e_u > e_c, 1.0, torch.where(e_u < e_c, 0.0, 0.5))
        v_loss = 0.5 * torch.max(e_u, e_c).mean()
        g_value = vf_coef * (w_u * err + (1.0 - w_u) * err_c * inside) / B
    else:
        v_loss = 0.5 * torch.dot(err, err) / B
        g_value = vf_coef * err / B
    g_log_std = None
    if log_std is None:
        g_out = -g_logp[:, None] * pi
        g_out.scatter_add_(1, act.long()[:, None], g_logp[:, None])
        if ent_coef:
            g_out += (ent_coef / B) * pi * (logpi + ent_rows[:, None])
    else:
        g_out = g_logp[:, None] * z / std
        g_log_std = (g_logp[:, None] * (z.square() - 1.0)).sum(0) - ent_coef
    clip_frac = ((ratio - 1.0).abs() > clip_eps).float().mean()
    stats = torch.stack([pg_loss, v_loss, entropy, kl.mean(), clip_frac])
    return g_out, g_value, g_log_std, stats


def closed_form_supported(policy: ActorCritic) -> bool:
    """The closed-form step needs separate plain-MLP actor and critic (no shared torso)."""
    return (not policy.shared and policy.v is not None and fastmlp.supports(policy._actor_net)
            and fastmlp.supports(policy.v))


def make_closed_form_step(policy: ActorCritic, opt: torch.optim.Adam, cfg: Config):
    """``step(*ppo_loss args) -> stats``: one clipped Adam step with :func:`ppo_loss_grad` and
    :func:`policylab.nn.fastmlp.mlp_backward` instead of autograd (the same numbers to float
    rounding; ~2× faster on small networks, where autograd's bookkeeping dominates)."""
    log_std = None if policy.discrete else policy.pi.log_std
    grad_kw = dict(loss_kind=cfg.loss, norm_adv=cfg.norm_adv, clip_vloss=cfg.clip_vloss,
                   vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef)

    @torch.no_grad()
    def step(obs, act, logp_old, adv, v_target, value_old, clip_eps, beta, idx):
        o = policy._flat(obs.index_select(0, idx))  # index_select: ~3× faster than obs[idx]
        out, tape_pi = fastmlp.mlp_forward(policy._actor_net, o)
        v, tape_v = fastmlp.mlp_forward(policy.v, o)
        rows = [x.index_select(0, idx) for x in (act, logp_old, adv, v_target, value_old)]
        g_out, g_v, g_ls, stats = ppo_loss_grad(out, v.squeeze(-1), *rows, clip_eps, beta,
                                                log_std, **grad_kw)
        fastmlp.mlp_backward(tape_pi, g_out)
        fastmlp.mlp_backward(tape_v, g_v[:, None])
        if log_std is not None:
            log_std.grad = g_ls
        adam_step(opt, cfg.max_grad_norm)  # clip, fused Adam, zero the gradients
        return stats

    return step

def ppo_loss_grad_numpy(out: np.ndarray, value: np.ndarray, act: np.ndarray,
                        logp_old: np.ndarray, adv: np.ndarray, v_target: np.ndarray,
                        value_old: np.ndarray, clip_eps: float, beta: float,
                        log_std: np.ndarray | None, *, loss_kind: str, norm_adv: bool,
                        clip_vloss: bool, vf_coef: float, ent_coef: float,
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`ppo_loss_grad` in NumPy, the same formulas term by term (a torch call costs
    several µs of dispatch whatever its size; NumPy's ~1 µs, and a 256-row minibatch is small).
    """
    B = out.shape[0]
    mean = np.add.reduce  # x.mean() and x.std() cost several µs of Python each on (B,) rows
    if norm_adv:
        centred = adv - mean(adv) / B
        adv = centred / (math.sqrt(float(np.dot(centred, centred)) / (B - 1)) + 1e-8)
    rows = np.arange(B)
    if log_std is None:
        shifted = out - out.max(1, keepdims=True)
        e = np.exp(shifted)
        s = e.sum(1, keepdims=True)
        pi = e / s
        logpi = shifted - np.log(s)  # (B, n) log π
        a = act.astype(np.intp)
        logp = logpi[rows, a]
        ent_rows = -(pi * logpi).sum(-1)
        entropy = mean(ent_rows) / B
    else:
        std = np.exp(log_std)
        z = (act - out) / std  # (B, d)
        logp = ((-0.5 * z * z - log_std).sum(-1)
                - 0.5 * math.log(2 * math.pi) * out.shape[1])
        entropy = log_std.sum() + (0.5 + 0.5 * math.log(2 * math.pi)) * out.shape[1]
    log_ratio = logp - logp_old
    ratio = np.exp(log_ratio)
    kl = (ratio - 1.0) - log_ratio
    if loss_kind == "clip":
        unclipped, clipped = ratio * adv, np.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv
        pg_loss = -mean(np.minimum(unclipped, clipped)) / B
        g_logp = np.where(unclipped <= clipped, -adv * ratio, 0.0) / B
    else:
        pg_loss = (beta * mean(kl) - np.dot(ratio, adv)) / B
        g_logp = (-adv * ratio + beta * (ratio - 1.0)) / B
    err = value - v_target
    if clip_vloss:
        dv = value - value_old
        err_c = value_old + np.clip(dv, -clip_eps, clip_eps) - v_target
        e_u, e_c = err * err, err_c * err_c
        # torch.max splits the gradient evenly at a tie
        w_u = np.where(e_u > e_c, 1.0, np.where(e_u < e_c, 0.0, 0.5))
        v_loss = 0.5 * mean(np.maximum(e_u, e_c)) / B
        g_value = vf_coef * (w_u * err + (1.0 - w_u) * err_c * (np.abs(dv) <= clip_eps)) / B
    else:
        v_loss = 0.5 * np.dot(err, err) / B
        g_value = (vf_coef / B) * err
    g_log_std = None
    if log_std is None:
        g_out = pi * -g_logp[:, None]
        g_out[rows, a] += g_logp
        if ent_coef:
            g_out += (ent_coef / B) * pi * (logpi + ent_rows[:, None])
    else:
        g_out = g_logp[:, None] * z / std
        g_log_std = (g_logp[:, None] * (z * z - 1.0)).sum(0) - ent_coef
    clip_frac = np.count_nonzero(np.abs(ratio - 1.0) > clip_eps) / B
    stats = np.array([pg_loss, v_loss, entropy, mean(kl) / B, clip_frac], dtype=out.dtype)
    return g_out.astype(out.dtype, copy=False), g_value.astype(out.dtype, copy=False), \
        None if g_log_std is None else g_log_std.astype(out.dtype, copy=False), stats


class _NumpyNet(NamedTuple):
    """A plain MLP as NumPy views: per layer (W, b, gW, gb, tanh?) into the flat θ and ∇θ."""

    layers: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]]


def _numpy_net(net, theta: np.ndarray, grad: np.ndarray, offset: dict[int, int]) -> _NumpyNet:
    layers = []
    for lin, act in fastmlp._layers(net):
        w, b = lin.weight, lin.bias
        ow, ob = offset[id(w)], offset[id(b)]
        layers.append((theta[ow:ow + w.numel()].reshape(w.shape), theta[ob:ob + b.numel()],
                       grad[ow:ow + w.numel()].reshape(w.shape), grad[ob:ob + b.numel()],
                       1 if act is torch.nn.ReLU else 2 if act is torch.nn.Tanh else 0))
    return _NumpyNet(layers)


def _np_forward(net: _NumpyNet, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    hs = [x]
    h = x
    for w, b, _gw, _gb, code in net.layers:
        h = h @ w.T
        h += b
        if code == 1:
            np.maximum(h, 0.0, out=h)
        elif code == 2:
            np.tanh(h, out=h)
        hs.append(h)
    return h, hs


def _np_backward(net: _NumpyNet, hs: list[np.ndarray], delta: np.ndarray) -> None:
    """∂L/∂W_l = δ_lᵀ h_{l−1}, ∂L/∂b_l = Σ δ_l, δ_{l−1} = (δ_l W_l) ⊙ φ' into the ∇θ views."""
    ones = None
    for i in range(len(net.layers) - 1, -1, -1):
        w, _b, gw, gb, code = net.layers[i]
        out = hs[i + 1]
        if code == 1:
            delta = delta * (out > 0)
        elif code == 2:  # in place on the layer's own output: 1 − h², then δ ⊙ (1 − h²)
            np.multiply(out, out, out=out)
            np.subtract(1.0, out, out=out)
            delta = np.multiply(delta, out, out=out)
        np.matmul(delta.T, hs[i], out=gw)
        if ones is None:
            ones = np.ones(delta.shape[0], delta.dtype)
        np.matmul(ones, delta, out=gb)  # Σ_rows δ as a product: ~5× faster than np.sum
        if i > 0:
            delta = delta @ w


def numpy_step_supported(policy: ActorCritic, opt: torch.optim.Adam) -> bool:
    """:func:`make_numpy_step` needs CPU float parameters, all of them in the actor's and the
    critic's plain MLPs (and log σ), in one plain Adam group."""
    params = [p for g in opt.param_groups for p in g["params"]]
    g = opt.param_groups[0]
    covered = {id(p) for net in (policy._actor_net, policy.v) for p in net.parameters()}
    if not policy.discrete:
        covered.add(id(policy.pi.log_std))
    return (closed_form_supported(policy) and len(opt.param_groups) == 1
            and not (g["weight_decay"] or g["amsgrad"] or g["maximize"])
            and {id(p) for p in params} == covered
            and all(p.device.type == "cpu" and p.dtype in (torch.float32, torch.float64)
                    for p in params))


def make_numpy_step(policy: ActorCritic, opt: torch.optim.Adam, cfg: Config):
    """:func:`make_closed_form_step` with every operation in NumPy on zero-copy views of the
    parameters and Adam's moments (:func:`policylab.optim.fused.flat_adam_state` lays them out
    as three flat vectors): the forward passes, :func:`ppo_loss_grad_numpy`, the backward
    passes, the global-norm clip and Adam (``torch.optim.Adam``'s formula and state, so
    checkpoints, resume and the torch paths stay interchangeable). CPU parameters only."""
    params = [p for g in opt.param_groups for p in g["params"]]
    group = opt.param_groups[0]
    beta1, beta2 = group["betas"]
    eps = group["eps"]
    log_std = None if policy.discrete else policy.pi.log_std
    grad_kw = dict(loss_kind=cfg.loss, norm_adv=cfg.norm_adv, clip_vloss=cfg.clip_vloss,
                   vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef)
    cache: dict = {}

    def layout() -> dict:
        # rebuilt where something re-pointed the tensors (opt.load_state_dict, module.to())
        st = opt.state.get(params[0])
        if (cache and params[0].data_ptr() == cache["ptr"] and st is not None
                and st.get("exp_avg") is cache["m0"]):
            return cache
        flat = flat_adam_state(opt, params)
        theta = flat.theta.numpy()
        grad = np.zeros_like(theta)
        base = flat.theta.data_ptr()
        offset = {id(p): (p.data_ptr() - base) // p.element_size() for p in params}
        ls = None
        if log_std is not None:
            o = offset[id(log_std)]
            ls = (theta[o:o + log_std.numel()], grad[o:o + log_std.numel()])
        # Adam's per-parameter step counters as views of one vector: one increment per step
        steps = torch.stack([torch.as_tensor(s, dtype=torch.float32).reshape(())
                             for s in flat.steps])
        for j, p in enumerate(params):
            opt.state[p]["step"] = steps[j]
        cache.clear()
        cache.update(ptr=params[0].data_ptr(), m0=opt.state[params[0]]["exp_avg"],
                     theta=theta, grad=grad, m=flat.m.numpy(), v=flat.v.numpy(),
                     steps=steps.numpy(), log_std=ls,
                     pi=_numpy_net(policy._actor_net, theta, grad, offset),
                     v_net=_numpy_net(policy.v, theta, grad, offset))
        return cache

    def step(obs, act, logp_old, adv, v_target, value_old, clip_eps, beta, idx):
        c = layout()
        i = idx.numpy()
        o = policy._flat(obs).numpy()[i]
        rows = [x.numpy()[i] for x in (act, logp_old, adv, v_target, value_old)]
        out, hs_pi = _np_forward(c["pi"], o)
        v, hs_v = _np_forward(c["v_net"], o)
        ls = None if c["log_std"] is None else c["log_std"][0]
        g_out, g_v, g_ls, stats = ppo_loss_grad_numpy(out, v[:, 0], *rows, float(clip_eps),
                                                      float(beta), ls, **grad_kw)
        _np_backward(c["pi"], hs_pi, g_out)
        _np_backward(c["v_net"], hs_v, g_v[:, None])
        if g_ls is not None:
            c["log_std"][1][:] = g_ls
        g, m, v2, theta = c["grad"], c["m"], c["v"], c["theta"]
        if cfg.max_grad_norm is not None:
            norm = math.sqrt(float(np.dot(g, g)))
            g *= min(1.0, cfg.max_grad_norm / (norm + 1e-6))
        c["steps"] += 1.0
        t = float(c["steps"][0])
        # torch.optim.Adam: m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g², θ ← θ − lr/bc₁ · m/(√v/√bc₂ + ε)
        m *= beta1
        m += (1.0 - beta1) * g
        v2 *= beta2
        g *= g
        g *= 1.0 - beta2
        v2 += g
        denom = np.sqrt(v2)
        denom /= math.sqrt(1.0 - beta2 ** t)
        denom += eps
        theta -= (float(group["lr"]) / (1.0 - beta1 ** t)) * m / denom
        return torch.from_numpy(stats)

    return step


# ----------------------------------------------------------------------------- update
STEPS_PER_CALL = 5
"""With ``compile=True`` (and no ``target_kl``) up to this many minibatch steps run as one
compiled call: ~20% faster steps on small networks, a larger graph to compile once."""


def steps_per_call(cfg: Config) -> int:
    """Minibatch steps per compiled call: the largest divisor of the iteration's step count
    up to :data:`STEPS_PER_CALL` (1 eager, or with the target-KL early stop, which is checked
    after every step)."""
    if not cfg.compile or cfg.target_kl is not None:
        return 1
    n = cfg.update_epochs * cfg.num_minibatches
    return max(k for k in range(1, STEPS_PER_CALL + 1) if n % k == 0)


def update(cfg: Config, step, buf: RolloutBuffer, clip_eps: float, beta: float
           ) -> dict[str, float]:
    """``update_epochs`` passes of minibatch steps on one rollout; returns iteration metrics.

    ``step`` is the train step from :func:`policylab.optim.fused.make_train_step`, taking
    ``K = steps_per_call(cfg)`` minibatches per call (their indices stacked).
    """
    b = buf.flat()
    batch_size = b.obs.shape[0] // cfg.num_minibatches
    clip_t, beta_t = torch.tensor(clip_eps), torch.tensor(beta)
    args = (b.obs, b.act, b.logp, b.adv, b.v_target, b.value, clip_t, beta_t)
    K = steps_per_call(cfg)
    if K > 1:
        # the same permutations, drawn in the same order, as step-by-step epochs
        idx = torch.stack([i for _ in range(cfg.update_epochs)
                           for i in buf.minibatches(batch_size)])
        stats = torch.cat([step(*args, chunk) for chunk in idx.split(K)])
        return dict(zip(STATS, stats.mean(0).tolist()))
    return run_epochs(cfg, lambda: (step(*args, idx) for idx in buf.minibatches(batch_size)))


def run_epochs(cfg: Config, epoch: Callable[[], Iterator[torch.Tensor]]) -> dict[str, float]:
    """``update_epochs`` passes of ``epoch()`` (a lazy stream of minibatch steps' STATS), stopped
    early once a step's approximate KL exceeds ``target_kl``; returns the mean STATS."""
    total = torch.zeros(len(STATS))
    n = 0
    for _epoch in range(cfg.update_epochs):
        for stats in epoch():
            total += stats
            n += 1
            if cfg.target_kl is not None and float(stats[3]) > cfg.target_kl:
                break
        else:
            continue
        break  # target-KL early stop
    return dict(zip(STATS, (total / max(n, 1)).tolist()))


class _SequencePolicy:
    """A recurrent ``policy`` seen through one minibatch of whole sequences ``mb``: ``dist`` and
    ``value`` ignore their argument and return π and V at ``mb``'s valid steps (the rows of
    ``mb.flat()``), so :func:`ppo_loss` serves recurrent policies unchanged."""

    def __init__(self, policy, mb: SequenceBatch) -> None:
        self.policy, self.mb = policy, mb
        self.has_critic = policy.has_critic

    def dist(self, _obs):
        return self.policy.dist(self.mb)

    def value(self, _obs):
        return self.policy.value(self.mb)


def make_recurrent_step(policy, opt: torch.optim.Adam, loss_fn, max_grad_norm: float):
    """``step(mb, clip_eps, beta) -> stats``: one clipped Adam step on the minibatch ``mb`` of
    whole sequences, back-propagating through the recurrence (policy='gru'/'lstm')."""

    def step(mb: SequenceBatch, clip_t: torch.Tensor, beta_t: torch.Tensor) -> torch.Tensor:
        b = mb.flat()
        loss, stats = loss_fn(_SequencePolicy(policy, mb), b.obs, b.act, b.logp, b.adv,
                              b.v_target, b.value, clip_t, beta_t, slice(None))
        loss.backward()
        adam_step(opt, max_grad_norm)  # clip, fused Adam, zero the gradients
        return stats

    return step


def update_recurrent(cfg: Config, step, buf: SequenceBuffer, clip_eps: float, beta: float
                     ) -> dict[str, float]:
    """:func:`update` for a recurrent policy: ``update_epochs`` passes over ``num_minibatches``
    groups of whole env columns (pieces of columns when there are more minibatches than
    columns; :meth:`SequenceBuffer.minibatches_seq`)."""
    clip_t, beta_t = torch.tensor(clip_eps), torch.tensor(beta)
    return run_epochs(cfg, lambda: (step(mb, clip_t, beta_t)
                                    for mb in buf.minibatches_seq(cfg.num_minibatches)))


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    if cfg.policy in RECURRENT_KINDS:
        return build_recurrent(cfg, observation_space, action_space,
                               critic=cfg.baseline == "value")
    if use_cnn(cfg.policy, observation_space):  # images: one CNN torso, two heads
        return CNNActorCritic(observation_space, action_space, critic=cfg.baseline == "value",
                              log_std_init=cfg.log_std_init)
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, log_std_init=cfg.log_std_init,
                       critic=cfg.baseline == "value")


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    # fused: one kernel per step for all parameters (the eager path; compile replaces it)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate, eps=1e-5, fused=True)
    lin = None
    if cfg.baseline == "linear":
        lin = RolloutLinearBaseline(run.observation_space.shape, cfg.num_envs, cfg.linear_reg)
    recurrent = is_recurrent(policy)
    carried = RecurrentState(policy, cfg.num_envs) if recurrent else None
    # resuming loads their saved state here (a recurrent policy's carry at the rollout boundary)
    run.track(policy=policy, optimizer=opt, **(lin.tracked() if lin is not None else {}),
              **({"recurrent_state": carried} if recurrent else {}))
    loss_fn = partial(ppo_loss, loss_kind=cfg.loss, norm_adv=cfg.norm_adv,
                      clip_vloss=cfg.clip_vloss, vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef)
    if recurrent:
        step = make_recurrent_step(policy, opt, loss_fn, cfg.max_grad_norm)
    elif not cfg.compile and cfg.closed_form and closed_form_supported(policy):
        # autograd-free, same gradient; NumPy on the CPU, where torch's dispatch dominates
        make = make_numpy_step if numpy_step_supported(policy, opt) else make_closed_form_step
        step = make(policy, opt, cfg)
    else:
        step = make_train_step(policy, loss_fn, opt, cfg.max_grad_norm, compile=cfg.compile,
                               steps_per_call=steps_per_call(cfg))
    atari.configure(run.env, cfg)  # clip_reward, terminal_on_life_loss (Atari ids only)
    run.extra.setdefault("kl_beta", cfg.kl_beta)
    buf = (SequenceBuffer.for_policy(cfg.num_steps, cfg.num_envs, run.observation_space,
                                     run.action_space, policy) if recurrent else
           RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                    run.action_space))
    obs = run.env.reset()
    while not run.done:
        frac = 1.0 - run.progress
        if cfg.anneal_lr:
            for g in opt.param_groups:
                g["lr"] = cfg.learning_rate * frac
        clip_eps = cfg.clip_eps * frac if cfg.anneal_clip else cfg.clip_eps
        policy.train()
        if recurrent:
            obs = collect_sequences_gae(run.env, buf, obs, policy, carried, cfg.gamma,
                                        cfg.gae_lambda, lin)
        else:
            obs = collect_gae(run.env, buf, obs, policy, cfg.gamma, cfg.gae_lambda, lin)
        stats = (update_recurrent if recurrent else update)(
            cfg, step, buf, max(clip_eps, 1e-8), run.extra["kl_beta"])
        if cfg.loss == "kl":
            # β adapts to keep KL near d_targ (Schulman et al. 2017, §4)
            if stats["approx_kl"] > 1.5 * cfg.kl_target:
                run.extra["kl_beta"] *= 2.0
            elif stats["approx_kl"] < cfg.kl_target / 1.5:
                run.extra["kl_beta"] /= 2.0
            stats["kl_beta"] = run.extra["kl_beta"]
        stats["explained_variance"] = explained_variance(buf.value, buf.v_target)
        stats["learning_rate"] = opt.param_groups[0]["lr"]
        run.log(**stats)
    return policy


register("ppo", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Schulman et al. 2017", summary="clipped / adaptive-KL surrogate, GAE, minibatches")
