"""REINFORCE — Monte-Carlo policy gradient (Williams 1992), with an optional baseline.

The likelihood-ratio (score-function) identity ∇_θ E_τ[R(τ)] = E_τ[∇_θ log p_θ(τ) R(τ)] with
causality (an action cannot change rewards that came before it) gives, for the discounted
objective η(θ) = E_{s_0∼ρ0}[V^π(s_0)],

    ∇_θ η = E_π[ Σ_t γ^t ∇_θ log π_θ(a_t|s_t) (Ĝ_t − b(s_t)) ],   Ĝ_t = Σ_{k≥t} γ^{k−t} r_k,

for any baseline b that does not depend on a_t (seed 001, slides 18–22; seed 002). Like every
practical implementation (rllab, Spinning Up) the algorithm drops the γ^t weight and minimises

    L(θ) = −E_{(s_t, a_t) ∈ batch}[ log π_θ(a_t|s_t) Â_t ],   Â_t = Ĝ_t − b(s_t),

with one Adam step per batch of ``num_envs × num_steps`` transitions (Â standardized when
``norm_adv``). Baselines: ``"none"`` (b = 0), ``"value"`` (a critic MLP regressed on Ĝ with its
own Adam) or ``"linear"`` — rllab's linear time-feature baseline (Duan et al. 2016), ridge-fitted
each iteration on the batch's returns *after* the advantages were computed with the previous fit.
Episodes that the end of the batch (or a time limit) cuts bootstrap Ĝ from the baseline.

:func:`reinforce_loss` also takes the γ^t weights, which makes it the exact unbiased estimator
of ∇η (tests/unit/test_reinforce.py checks it against the exact tabular gradient).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import (
    RolloutBuffer,
    collect,
    discounted_returns,
    explained_variance,
    normalize,
)
from policylab.data.baselines import RolloutLinearBaseline
from policylab.data.sequence import RecurrentState, SequenceBuffer, collect_sequences
from policylab.nn import ActorCritic
from policylab.nn.fit import fit_critic, fit_recurrent_critic
from policylab.nn.recurrent import build_recurrent, check_recurrent_config, is_recurrent
from policylab.nn.score import (
    GRAD_MODES,
    choose,
    numpy_dist,
    weighted_logp_backward,
)
from policylab.registry import register
from policylab.run import Run


@dataclass
class Config(BaseConfig):
    speed_options: ClassVar[frozenset[str]] = frozenset({"gradient"})
    total_timesteps: int = 200_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 5e-3
    """Adam step size of the policy (annealed linearly to 0 when anneal_lr)."""
    anneal_lr: bool = False
    """Decay both learning rates linearly to 0 over training."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_workers: int = 0
    """Ray rollout workers sharing the num_envs copies (0: sample in this process)."""
    num_steps: int = 250
    """Steps per copy per iteration; the batch is num_envs·num_steps transitions."""
    gamma: float = 0.99
    """Discount factor γ of the reward-to-go Ĝ_t."""
    baseline: str = "value"
    """b(s_t): 'none', 'value' (a learned critic) or 'linear' (rllab's time-feature baseline)."""
    norm_adv: bool = True
    """Standardize Â = Ĝ − b over the batch (a constant shift and a step-size rescale)."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient (0: plain REINFORCE)."""
    max_grad_norm: float | None = None
    """Clip the policy gradient's global norm to this (None: no clipping)."""
    vf_learning_rate: float = 1e-3
    """Adam step size of the critic (baseline='value')."""
    vf_iters: int = 5
    """Passes of minibatch regression of the critic on Ĝ per iteration (baseline='value')."""
    vf_batch_size: int = 256
    """Minibatch size of the critic regression (baseline='value')."""
    linear_reg: float = 1e-5
    """Initial ridge coefficient of the linear baseline (×10 while the solve is ill-posed)."""
    bootstrap_truncated: bool = True
    """With the linear baseline: at a time-limit cut, bootstrap the advantages and the baseline's
    return targets from b(final observation) (True), or end the path there with value 0, as
    rllab's sampler does for every path end, horizon cuts included (False: the paper's code)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy (and critic) MLPs."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    policy: str = "mlp"
    """'mlp' (feed-forward, ``hidden``), or 'gru' / 'lstm': one recurrent layer fed [obs,
    previous action] (and a recurrent critic with baseline='value'); the gradient goes through
    whole env columns (docs/internals.md, "Recurrent policies")."""
    rnn_hidden: int = 32
    """Units of the recurrent layer (policy='gru'/'lstm'; rllab: 32)."""
    gradient: str = "auto"
    """The policy gradient's computation: 'closed_form' (policylab.nn.score: the MLP's backward
    written out, in NumPy), 'autograd', or 'auto' (the closed form where the policy is a plain
    MLP). The same gradient up to float rounding; not part of a benchmark run's identity."""

    def validate(self) -> None:
        super().validate()
        one_of(self, "gradient", GRAD_MODES)
        positive(self, "learning_rate", "num_envs", "num_steps", "vf_learning_rate", "vf_iters",
                 "vf_batch_size", "linear_reg")
        non_negative(self, "ent_coef")
        in_range(self, "gamma", 0.0, 1.0)
        one_of(self, "baseline", ("none", "value", "linear"))
        check_recurrent_config(self)
        if self.max_grad_norm is not None:
            positive(self, "max_grad_norm")


# ----------------------------------------------------------------------------- losses
def reinforce_loss(logp: Tensor, returns: Tensor, baseline: Tensor | float = 0.0,
                   discount: Tensor | None = None) -> Tensor:
    """The score-function surrogate whose negative gradient estimates ∇η.

        L = −(1/B) Σ_i w_i log π_θ(a_i|s_i) (Ĝ_i − b(s_i)),   w_i = γ^{t_i} or 1

    ``returns − baseline`` is treated as a constant (detached). With ``discount = γ^t`` and B
    samples from E episodes, −(B/E)·∇L is the unbiased Monte-Carlo estimate of ∇η (Williams
    1992); the training loop passes ``discount=None`` (the usual biased-but-better choice) and
    an already standardized advantage as ``returns``.

    Shapes: logp, returns, discount ``(B,)``; baseline ``(B,)`` or a scalar.  Returns a scalar.
    """
    adv = (returns - baseline).detach()
    weighted = logp * adv if discount is None else discount * logp * adv
    return -weighted.mean()


# The critic's regression loss ½ E[(V(s_t) − Ĝ_t)²] (value_loss) and its minibatch fit
# (fit_critic, fit_recurrent_critic) are policylab.nn.fit's, shared with TRPO and RWR.


# ----------------------------------------------------------------------------- update
def update(cfg: Config, policy: ActorCritic, opt: torch.optim.Optimizer,
           vf_opt: torch.optim.Optimizer | None, buf: RolloutBuffer) -> dict[str, float]:
    """One Adam step on the policy with ``buf.adv``, then (baseline='value') ``vf_iters``
    passes of critic regression on ``buf.v_target`` = Ĝ.  Returns iteration metrics."""
    b = buf.flat()
    adv = normalize(b.adv) if cfg.norm_adv else b.adv
    recurrent = is_recurrent(policy)
    # what π reads: the observations, or (recurrent) all env columns as whole sequences
    x = buf.sequences() if recurrent else b.obs
    closed = not recurrent and choose(getattr(cfg, "gradient", "autograd"), policy)
    opt.zero_grad(set_to_none=True)
    if closed:  # the same gradient, the backward written out (policylab.nn.score)
        # L = −(1/B) Σ log π(a_i|s_i) Â_i − β H̄: coefficients c_i = Â_i / B
        res = weighted_logp_backward(policy, x, b.act, adv / adv.shape[0], cfg.ent_coef)
        pg_loss_v, entropy_v = res.nll, res.entropy
    else:
        dist = policy.dist(x)
        logp = dist.log_prob(b.act)
        entropy = dist.entropy().mean()
        pg_loss = reinforce_loss(logp, adv)
        loss = pg_loss - cfg.ent_coef * entropy
        loss.backward()
        pg_loss_v, entropy_v = pg_loss.item(), entropy.item()
    if cfg.max_grad_norm is not None:
        torch.nn.utils.clip_grad_norm_(policy.actor_parameters(), cfg.max_grad_norm)
    opt.step()
    with torch.no_grad():
        # k3 estimator of KL[π_old ‖ π_new] over the batch, after the step
        new = numpy_dist(policy, x) if closed else policy.dist(x)
        log_ratio = new.log_prob(b.act) - b.logp
        approx_kl = ((log_ratio.exp() - 1.0) - log_ratio).mean()
    stats = {"pg_loss": pg_loss_v, "entropy": entropy_v, "approx_kl": approx_kl.item()}
    if vf_opt is not None and recurrent:
        # groups of whole env columns (or of pieces of them) of about vf_batch_size steps
        fit_recurrent_critic(policy, vf_opt, buf, cfg.vf_iters,
                             -(-b.obs.shape[0] // cfg.vf_batch_size))
    elif vf_opt is not None:
        fit_critic(policy, vf_opt, b.obs, b.v_target, cfg.vf_iters, batch_size=cfg.vf_batch_size)
    return stats


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    """π_θ, plus the critic only when ``baseline == 'value'``."""
    if cfg.policy != "mlp":
        return build_recurrent(cfg, observation_space, action_space,
                               critic=cfg.baseline == "value")
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, critic=cfg.baseline == "value",
                       log_std_init=cfg.log_std_init)


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    opt = torch.optim.Adam(policy.actor_parameters(), lr=cfg.learning_rate)
    tracked: dict[str, Any] = {"policy": policy, "optimizer": opt}
    vf_opt = None
    if cfg.baseline == "value":
        vf_opt = torch.optim.Adam(policy.critic_parameters(), lr=cfg.vf_learning_rate)
        tracked["vf_optimizer"] = vf_opt
    lin = RolloutLinearBaseline(run.observation_space.shape, cfg.num_envs, cfg.linear_reg,
                                cfg.bootstrap_truncated)
    if cfg.baseline == "linear":
        tracked.update(lin.tracked())
    carried = RecurrentState(policy, cfg.num_envs) if is_recurrent(policy) else None
    if carried is not None:
        tracked["recurrent_state"] = carried  # the carry at the rollout boundary
    run.track(**tracked)
    buf = (RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                    run.action_space) if carried is None else
           SequenceBuffer.for_policy(cfg.num_steps, cfg.num_envs, run.observation_space,
                                     run.action_space, policy))
    obs = run.env.reset()
    while not run.done:
        frac = 1.0 - run.progress if cfg.anneal_lr else 1.0
        for o, lr in ((opt, cfg.learning_rate), (vf_opt, cfg.vf_learning_rate)):
            if o is not None:
                for g in o.param_groups:
                    g["lr"] = lr * frac
        policy.train()
        value_fn = policy.value if cfg.baseline == "value" else None
        on_tr = lin.on_transition if cfg.baseline == "linear" else None
        # baseline='value': buf.value = V(s_t) and buf.next_value = V(final_obs_t)
        if carried is None:
            obs = collect(run.env, buf, obs, policy.act_logp, value_fn, on_transition=on_tr)
        else:
            obs = collect_sequences(run.env, buf, obs, policy, carried,
                                    value=value_fn is not None, on_transition=on_tr)
        if cfg.baseline == "linear":
            lin.fill(buf)  # b(s_t), b(s_{t+1}) with the previous iteration's fit
        # Ĝ_t = Σ_k γ^{k−t} r_k, bootstrapped from the baseline where an episode is cut
        G = discounted_returns(buf.rew, buf.terminated, buf.truncated, cfg.gamma,
                               buf.next_value)
        buf.v_target.copy_(G)
        buf.adv.copy_(G - buf.value)  # Â_t = Ĝ_t − b(s_t)
        stats = update(cfg, policy, opt, vf_opt, buf)
        if cfg.baseline == "linear":
            # rllab's order: advantages used the old fit; refit on this batch for the next one
            lin.fit(buf, G)
        if cfg.baseline == "none":
            stats["v_loss"] = stats["explained_variance"] = np.nan
        else:
            stats["v_loss"] = float(0.5 * (buf.adv ** 2).mean())  # of the b used for Â
            stats["explained_variance"] = explained_variance(G - buf.adv, G)
        stats["learning_rate"] = opt.param_groups[0]["lr"]
        run.log(**stats)
    return policy


register("reinforce", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Williams 1992",
         summary="Monte-Carlo policy gradient with a value, linear or no baseline")
