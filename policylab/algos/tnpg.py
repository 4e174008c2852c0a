"""TNPG — Truncated Natural Policy Gradient (Kakade 2001; Duan et al. 2016, §4).

The natural policy gradient ascends the surrogate L(θ) = E[π_θ(a|s)/π_old(a|s) · Â] along
F⁻¹ g, with g = ∇_θ L and F the Fisher matrix of π (the Hessian of the mean
KL̄(θ) = E_s[KL(π_old(·|s) ‖ π_θ(·|s))] at θ_old).  "Truncated": F⁻¹ g is never formed but
approximated by a few conjugate-gradient iterations on Fisher-vector products (Schulman et al.
2015, appendix C).  The step length is fixed by the KL that the quadratic model assigns it:

    θ ← θ_old + α s,   s ≈ F⁻¹ g,   α = sqrt(2δ / (gᵀ F⁻¹ g))   so that ½ (αs)ᵀ F (αs) ≈ δ

— TRPO's direction and radius without the line search, so the exact KL of a step may exceed δ.
Advantages are GAE(λ) (Schulman et al. 2016); the critic V_φ is a separate network fitted by
Adam to the GAE targets, minimising ½ E[(V_φ(s) − V^targ)²] (or, ``baseline='linear'``, rllab's
linear time-feature baseline, as in Duan et al. 2016).  The surrogate, KL and critic fit are
TRPO's (:mod:`policylab.algos.trpo`); the direction is
:func:`policylab.optim.trust_region.natural_gradient`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import torch
from torch import Tensor

from policylab.algos.trpo import (
    batch_loop,
    fisher_rows,
    frozen,
    mean_kl,
    surrogate,
)
from policylab.algos.trpo import update as trpo_update
from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer
from policylab.errors import ConfigError
from policylab.fast.npg import FVP_MODES, PASSES, NumpyPasses, choose_fvp, choose_passes
from policylab.nn import ActorCritic
from policylab.nn.mlp import ACTIVATIONS
from policylab.nn.recurrent import build_recurrent, check_recurrent_config
from policylab.optim.trust_region import (
    flat_params,
    natural_gradient,
    natural_step_size,
    set_flat_params,
)
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    # the closed-form Fisher-vector product and the NumPy passes compute autograd's numbers
    # another way
    speed_options: ClassVar[frozenset[str]] = frozenset({"fvp", "passes"})
    total_timesteps: int = 100_000
    """Environment steps to train for, summed over all environment copies."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_workers: int = 0
    """Ray rollout workers sharing the num_envs copies (0: sample in this process)."""
    num_steps: int = 256
    """Steps per copy per iteration (rollout length T); the batch is num_envs·num_steps."""
    gamma: float = 0.99
    """Discount factor γ."""
    gae_lambda: float = 0.97
    """GAE λ: 0 gives the one-step TD error, 1 the Monte-Carlo return."""
    norm_adv: bool = True
    """Standardize the advantages of each batch (mean 0, std 1)."""
    max_kl: float = 0.03
    """δ: the KL the quadratic model assigns to every step (α = sqrt(2δ / gᵀF⁻¹g)); not enforced."""
    cg_iters: int = 10
    """Conjugate-gradient iterations for s ≈ F⁻¹ g."""
    cg_damping: float = 0.1
    """λ added to the Fisher matrix, (F + λI) s = g: regularises CG (rllab uses 1e-5)."""
    fvp: str = "auto"
    """Fisher-vector products: 'autograd' (double backprop through the mean KL, the
    reference), 'closed_form' (F = E[Jᵀ M J] for a feed-forward MLP policy: one forward-mode
    and one backward pass, policylab.nn.fisher) or 'auto' (the closed form where it applies)."""
    fvp_subsample: float = 1.0
    """Fraction of the batch, drawn anew each iteration without replacement, on which F is
    estimated (TRPO's option; rllab's first public commit used 0.1); the gradient and the step
    stay full-batch. A recurrent policy's sequences always use the whole batch."""
    passes: str = "torch"
    """Where the step's full-batch passes run: 'torch' (the definition below) or 'numpy' (the
    surrogate, its gradient, the closed-form Fisher-vector products and the KL through NumPy's
    OpenBLAS, policylab.fast.npg: equal to the torch passes to float rounding, not bit for bit;
    a feed-forward MLP policy only, any other keeps torch). Not part of a benchmark run's
    identity."""
    baseline: str = "value"
    """V in the GAE advantages: 'value' (the critic below) or 'linear' (rllab's time-feature
    baseline, ridge-fitted on the returns of each batch)."""
    linear_reg: float = 1e-5
    """Initial ridge coefficient of the linear baseline (×10 while the solve is ill-posed)."""
    bootstrap_truncated: bool = True
    """With the linear baseline: at a time-limit cut, bootstrap the advantages and the baseline's
    return targets from b(final observation) (True), or end the path there with value 0, as
    rllab's sampler does for every path end, horizon cuts included (False: the paper's code)."""
    vf_learning_rate: float = 1e-3
    """Adam step size of the critic."""
    vf_iters: int = 5
    """Critic epochs over each batch."""
    num_minibatches: int = 16
    """Critic minibatches per epoch; minibatch size = num_envs·num_steps / num_minibatches."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor and of the critic MLP."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    policy: str = "mlp"
    """'mlp' (feed-forward, ``hidden``), or 'gru' / 'lstm': one recurrent layer fed [obs,
    previous action] (rllab's PO-task policy), with its own recurrent critic; the Fisher-vector
    products back-propagate through the recurrence (docs/internals.md, "Recurrent policies")."""
    rnn_hidden: int = 32
    """Units of the recurrent layer (policy='gru'/'lstm'; rllab: 32)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "num_envs", "num_steps", "max_kl", "cg_iters", "vf_learning_rate",
                 "vf_iters", "num_minibatches", "linear_reg")
        one_of(self, "baseline", ("value", "linear"))
        one_of(self, "fvp", FVP_MODES)
        one_of(self, "passes", PASSES)
        if self.passes == "numpy" and self.fvp == "autograd":
            raise ConfigError("tnpg option passes='numpy' computes the Fisher-vector products "
                              "in closed form; use fvp='auto' with it, or passes='torch' to "
                              "keep fvp='autograd'.")
        non_negative(self, "cg_damping")
        in_range(self, "fvp_subsample", 0.0, 1.0, lo_open=True)
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "gae_lambda", 0.0, 1.0)
        one_of(self, "activation", ACTIVATIONS)
        check_recurrent_config(self)
        if self.num_minibatches > self.num_envs * self.num_steps:
            raise ConfigError(
                f"tnpg option num_minibatches={self.num_minibatches} exceeds the batch "
                f"num_envs·num_steps={self.num_envs * self.num_steps}; pick a smaller number."
            )


# ----------------------------------------------------------------------------- update
def policy_step(cfg: Config, policy: ActorCritic, obs: Tensor, act: Tensor,
                adv: Tensor) -> dict[str, float]:
    """One natural-gradient step θ ← θ_old + α s of the actor's parameters; returns metrics.

    ``adv`` is used as given (normalise before).  π_old is the policy as it is on entry.

    Shapes: obs ``(B, *obs_shape)`` (for a recurrent policy a
    :class:`~policylab.data.sequence.SequenceBatch` whose valid steps are the B rows),
    act ``(B, *act_shape)``, adv ``(B,)``.
    """
    fast = choose_passes(cfg, policy, obs, act, adv)  # None: the torch passes below
    if fast is not None:
        return numpy_policy_step(cfg, policy, fast, obs)
    params = policy.actor_parameters()
    dist0 = policy.dist(obs)  # one pass at θ_old: π_old (frozen) and L(θ_old) with its graph
    old = frozen(dist0)  # π_old (a copy: the step overwrites θ in place)
    logp_old = old.log_prob(act)
    theta_old = flat_params(params)
    L_old = surrogate(dist0.log_prob(act), logp_old, adv)
    obs_f = fisher_rows(obs, getattr(cfg, "fvp_subsample", 1.0))  # F on a subsample, if asked
    with torch.no_grad():
        old_f = old if obs_f is obs else frozen(policy.dist(obs_f))
    fvp = choose_fvp(getattr(cfg, "fvp", "auto"), policy, obs_f, params, cfg.cg_damping)
    ng = natural_gradient(L_old, lambda: mean_kl(old_f, policy.dist(obs_f)), params,
                          cfg.cg_damping, cfg.cg_iters, fvp=fvp)
    # α = sqrt(2δ / gᵀF⁻¹g), with s ≈ F⁻¹g from CG
    alpha = natural_step_size(ng.g, ng.step_dir, cfg.max_kl)
    set_flat_params(params, theta_old + alpha * ng.step_dir)
    with torch.no_grad():
        new = policy.dist(obs)
        L_new = surrogate(new.log_prob(act), logp_old, adv)
        return {
            "surrogate_improvement": float(L_new - L_old.detach()),
            "expected_improvement": alpha * ng.gFg,
            "kl": float(mean_kl(old, new)),
            "entropy": float(new.entropy().mean()),
            "step_size": alpha,
        }


def numpy_policy_step(cfg: Config, policy: ActorCritic, fast: NumpyPasses,
                      obs: Tensor) -> dict[str, float]:
    """:func:`policy_step` on NumPy passes (``passes='numpy'``): the same draw of F's rows, the
    same direction, step length and metrics, to float rounding."""
    params = policy.actor_parameters()
    theta_old = flat_params(params)
    fast.set_fisher_rows(fisher_rows(obs, getattr(cfg, "fvp_subsample", 1.0)))
    ng = fast.natural_gradient(cfg.cg_damping, cfg.cg_iters)
    alpha = natural_step_size(ng.g, ng.step_dir, cfg.max_kl)  # sqrt(2δ / gᵀF⁻¹g)
    set_flat_params(params, theta_old + alpha * ng.step_dir)
    new = fast.evaluate()
    return {
        "surrogate_improvement": new.surrogate - fast.surrogate_old,
        "expected_improvement": alpha * ng.gFg,
        "kl": new.kl,
        "entropy": new.entropy,
        "step_size": alpha,
    }


def update(cfg: Config, policy: ActorCritic, vf_opt: torch.optim.Optimizer | None,
           buf: RolloutBuffer) -> dict[str, float]:
    """The natural-gradient actor step, then the critic fit (none with the linear baseline,
    ``vf_opt=None``), on one rollout: TRPO's update with :func:`policy_step` in place of the
    line-searched step."""
    return trpo_update(cfg, policy, vf_opt, buf, step_fn=policy_step)


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    if cfg.policy != "mlp":
        return build_recurrent(cfg, observation_space, action_space,
                               critic=cfg.baseline == "value")
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, log_std_init=cfg.log_std_init,
                       critic=cfg.baseline == "value")


def train(cfg: Config, run: Run) -> ActorCritic:
    # TRPO's loop (baseline, recurrent carry, collection), with this file's update
    return batch_loop(cfg, run, build_policy(cfg, run.observation_space, run.action_space),
                      update)


register("tnpg", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Kakade 2001; Duan et al. 2016",
         summary="truncated natural gradient: CG direction, fixed KL-sized step, GAE, critic")
