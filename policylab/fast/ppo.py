"""PPO's speed paths: the loss's gradient in closed form, and the train steps built on it.

:func:`policylab.algos.ppo.ppo_loss` (autograd) is PPO's definition; everything here computes
the same numbers faster and is held equal to it by ``tests/unit/test_ppo_closed_form.py``:

- :func:`ppo_loss_grad`: ∂loss/∂(network outputs) written out, so one step needs no autograd
  graph (the actor's and critic's backward passes are :func:`policylab.nn.fastmlp.mlp_backward`);
- :func:`make_closed_form_step`: that gradient, the closed-form backward and fused Adam in torch;
- :func:`make_numpy_step`: the same step in NumPy on zero-copy views of the parameters and
  Adam's moments (:func:`ppo_loss_grad_numpy`, :mod:`policylab.nn.fastmlp`'s NumPy MLP), where
  a torch call's dispatch costs more than a small network's arithmetic.

``ppo.py`` reaches all of it through :func:`choose_step`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from policylab.nn import ActorCritic, fastmlp
from policylab.nn.qnets import adam_step
from policylab.optim.fused import flat_adam_state, make_train_step

if TYPE_CHECKING:  # types only: the algorithm file imports this module, not the reverse
    from policylab.algos.ppo import Config

Step = Callable[..., torch.Tensor]


def choose_step(policy: ActorCritic, opt: torch.optim.Adam, cfg: Config, loss_fn,
                steps_per_call: int = 1) -> Step:
    """PPO's train step for a feed-forward ``policy``: ``step(obs, act, logp_old, adv, v_target,
    value_old, clip_eps, beta, idx) -> stats`` (the arguments of ``ppo_loss`` after ``policy``).

    ``cfg.closed_form`` (and no ``compile``) on separate plain-MLP actor and critic: the
    autograd-free step, in NumPy on the CPU (:func:`make_numpy_step`), else in torch
    (:func:`make_closed_form_step`); otherwise autograd on ``loss_fn`` through
    :func:`policylab.optim.fused.make_train_step` (compiled with ``cfg.compile``, taking
    ``steps_per_call`` minibatches per call).
    """
    if not cfg.compile and cfg.closed_form and closed_form_supported(policy):
        # autograd-free, same gradient; NumPy on the CPU, where torch's dispatch dominates
        make = make_numpy_step if numpy_step_supported(policy, opt) else make_closed_form_step
        return make(policy, opt, cfg)
    return make_train_step(policy, loss_fn, opt, cfg.max_grad_norm, compile=cfg.compile,
                           steps_per_call=steps_per_call)


def ppo_loss_grad(out: torch.Tensor, value: torch.Tensor, act: torch.Tensor,
                  logp_old: torch.Tensor, adv: torch.Tensor, v_target: torch.Tensor,
                  value_old: torch.Tensor, clip_eps: torch.Tensor, beta: torch.Tensor,
                  log_std: torch.Tensor | None, *, loss_kind: str, norm_adv: bool,
                  clip_vloss: bool, vf_coef: float, ent_coef: float,
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """``ppo_loss``'s gradient with respect to the networks' outputs, in closed form.

    ``out`` is the actor's output on a minibatch (logits ``(B, n)``, or the Gaussian mean
    ``(B, d)`` with ``log_std`` ``(d,)``), ``value`` the critic's ``(B,)``. With r = exp(logp −
    logp_old), B the minibatch size and Â the (normalized) advantages:

        ∂(−L^CLIP)/∂logp = −Â r / B  where the unclipped term is the minimum, else 0
        ∂(−E[r Â] + β KL)/∂logp = (−Â r + β (r − 1)) / B        (k3 KL = r − 1 − log r)
        Categorical: ∂logp/∂z = onehot(a) − π,   ∂H/∂z = −π ⊙ (log π + H)
        Gaussian:    ∂logp/∂μ = (a − μ)/σ²,       ∂logp/∂log σ = ((a − μ)/σ)² − 1,  ∂H/∂log σ = 1
        ∂(c_v · ½ E[(V − V^targ)²])/∂V = c_v (V − V^targ) / B   (clipped: the larger error's)

    Returns (∂loss/∂out, ∂loss/∂value, ∂loss/∂log_std or None, stats as ``ppo_loss``).
    The autograd definition :func:`policylab.algos.ppo.ppo_loss` stays the reference; a unit
    test holds them equal.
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
    """A plain MLP as NumPy views into the flat θ and ∇θ, for :mod:`policylab.nn.fastmlp`'s
    NumPy passes."""

    layers: list[tuple[np.ndarray, np.ndarray, int]]
    """(Wᵀ, b, activation code) per layer, views of θ."""
    grads: list[tuple[np.ndarray, np.ndarray]]
    """(∂W, ∂b) per layer, views of ∇θ."""


def _numpy_net(net: torch.nn.Module, theta: np.ndarray, grad: np.ndarray,
               offset: dict[int, int]) -> _NumpyNet:
    layers, grads = [], []
    for lin, code in fastmlp.coded_linears(net):
        w, b = lin.weight, lin.bias
        ow, ob = offset[id(w)], offset[id(b)]
        layers.append((theta[ow:ow + w.numel()].reshape(w.shape).T, theta[ob:ob + b.numel()],
                       code))
        grads.append((grad[ow:ow + w.numel()].reshape(w.shape), grad[ob:ob + b.numel()]))
    return _NumpyNet(layers, grads)


def _np_forward(net: _NumpyNet, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    hs = [x]
    return fastmlp.numpy_layers_forward(net.layers, x, outputs=hs), hs


def _np_backward(net: _NumpyNet, hs: list[np.ndarray], delta: np.ndarray) -> None:
    fastmlp.numpy_layers_backward(net.layers, net.grads, hs, delta)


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
