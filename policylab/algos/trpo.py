"""TRPO — Trust Region Policy Optimization (Schulman et al. 2015, arXiv:1502.05477).

Each iteration collects ``num_steps × num_envs`` transitions with π_old, computes GAE(λ)
advantages Â (Schulman et al. 2016), and solves the trust-region problem (eq. 14)

    maximise_θ  L(θ) = E[ π_θ(a|s) / π_old(a|s) · Â ]
    subject to  KL̄(θ) = E_s[ KL(π_old(·|s) ‖ π_θ(·|s)) ] ≤ δ

approximately (appendix C): with g = ∇_θ L and F the Hessian of KL̄ at θ_old (the Fisher matrix,
plus ``cg_damping``·I), conjugate gradient gives s ≈ F⁻¹ g from Fisher-vector products only; the
full step β s with β = sqrt(2δ / sᵀFs) has quadratic KL exactly δ; a backtracking line search
along it keeps the first θ_k = θ_old + ratioᵏ β s whose *exact* KL̄ ≤ δ and whose surrogate
improves (by more than ``accept_ratio`` of the first-order prediction g·(θ_k − θ_old)).  If no
candidate passes, θ stays θ_old (logged as ``accepted = 0``).

Only the actor's parameters take this step.  The critic V_φ is a separate network fitted by Adam
to the GAE targets, minimising ½ E[(V_φ(s) − V^targ)²] over ``vf_iters`` epochs of minibatches;
``baseline='linear'`` replaces it with rllab's linear time-feature baseline (Duan et al. 2016),
ridge-fitted each iteration on the discounted returns after the advantages were computed.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, explained_variance, normalize
from policylab.data.baselines import RolloutLinearBaseline, collect_gae
from policylab.data.sequence import RecurrentState, SequenceBuffer, collect_sequences_gae
from policylab.errors import ConfigError
from policylab.fast.npg import FVP_MODES, PASSES, NumpyPasses, choose_fvp, choose_passes
from policylab.nn import ActorCritic, Distribution
from policylab.nn.fit import fit_critic, fit_recurrent_critic, value_loss
from policylab.nn.mlp import ACTIVATIONS
from policylab.nn.recurrent import build_recurrent, check_recurrent_config, is_recurrent
from policylab.optim.trust_region import (
    backtracking_line_search,
    flat_params,
    natural_gradient,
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
    max_kl: float = 0.01
    """Trust-region radius δ: the bound on the mean KL(π_old ‖ π_θ) of one step."""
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
    estimated (every Fisher-vector product of CG and sᵀFs); the gradient, the surrogate and the
    line search stay full-batch. rllab's first public commit used 0.1 (the paper's code); 1.0
    from Sept. 2016. A recurrent policy's sequences always use the whole batch."""
    passes: str = "torch"
    """Where the step's full-batch passes run: 'torch' (the definition below) or 'numpy' (the
    surrogate, its gradient, the closed-form Fisher-vector products and every line-search
    candidate's surrogate and KL through NumPy's OpenBLAS, policylab.fast.npg: equal to the
    torch passes to float rounding, not bit for bit; a feed-forward MLP policy only, any other
    keeps torch). Not part of a benchmark run's identity."""
    backtrack_ratio: float = 0.8
    """Shrink factor of the line search: candidates θ_old + ratioᵏ·β s."""
    max_backtracks: int = 15
    """Line-search candidates tried before keeping θ_old."""
    accept_ratio: float = 0.1
    """Minimum actual / expected surrogate improvement of an accepted candidate (0: any gain)."""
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
        positive(self, "num_envs", "num_steps", "max_kl", "cg_iters", "max_backtracks",
                 "vf_learning_rate", "vf_iters", "num_minibatches", "linear_reg")
        one_of(self, "baseline", ("value", "linear"))
        one_of(self, "fvp", FVP_MODES)
        one_of(self, "passes", PASSES)
        if self.passes == "numpy" and self.fvp == "autograd":
            raise ConfigError("trpo option passes='numpy' computes the Fisher-vector products "
                              "in closed form; use fvp='auto' with it, or passes='torch' to "
                              "keep fvp='autograd'.")
        non_negative(self, "cg_damping", "accept_ratio")
        in_range(self, "fvp_subsample", 0.0, 1.0, lo_open=True)
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "gae_lambda", 0.0, 1.0)
        in_range(self, "backtrack_ratio", 0.0, 1.0, lo_open=True, hi_open=True)
        in_range(self, "accept_ratio", 0.0, 1.0, hi_open=True)
        one_of(self, "activation", ACTIVATIONS)
        check_recurrent_config(self)
        if self.num_minibatches > self.num_envs * self.num_steps:
            raise ConfigError(
                f"trpo option num_minibatches={self.num_minibatches} exceeds the batch "
                f"num_envs·num_steps={self.num_envs * self.num_steps}; pick a smaller number."
            )


# ----------------------------------------------------------------------------- losses
def surrogate(logp: Tensor, logp_old: Tensor, adv: Tensor) -> Tensor:
    """L(θ) = E[ π_θ(a|s) / π_old(a|s) · Â ] = E[exp(logp − logp_old) Â] — to *maximise*.

    Shapes: logp, logp_old, adv ``(B,)``; returns a scalar.
    """
    ratio = torch.exp(logp - logp_old)
    return (ratio * adv).mean()


def mean_kl(old: Distribution, new: Distribution) -> Tensor:
    """KL̄ = E_s[ KL(π_old(·|s) ‖ π_θ(·|s)) ] in closed form.  Shapes: batch ``(B,)`` → scalar."""
    return old.kl(new).mean()


def frozen(dist: Distribution) -> Distribution:
    """π_old: ``dist`` detached *and copied*.

    ``dist.detach()`` alone may share storage with a parameter (a DiagGaussian's
    state-independent ``log_std`` is a view of the ``nn.Parameter``); the step overwrites the
    parameters in place, which would drag such a π_old along with π_θ and hide the KL of σ.
    """
    return copy.deepcopy(dist.detach())


def fisher_rows(obs: Tensor, fraction: float) -> Tensor:
    """The observations on which F is estimated: a uniform ``fraction`` of the rows of ``obs``
    drawn without replacement from torch's generator (rllab's ``subsample_factor``), or ``obs``
    itself for fraction 1 and for a recurrent policy's :class:`SequenceBatch`.
    Shapes: obs ``(B, *obs_shape)`` → ``(⌊fraction·B⌋, *obs_shape)``."""
    if fraction >= 1.0 or not isinstance(obs, Tensor):
        return obs
    n = obs.shape[0]
    idx = torch.randperm(n)[:max(1, int(n * fraction))]
    return obs[idx]


# The critic's loss ½ E[(V_φ(s) − V^targ)²] (value_loss) and its minibatch fit (fit_critic,
# fit_recurrent_critic) are policylab.nn.fit's, shared with TNPG, Q-Prop and RWR.


# ----------------------------------------------------------------------------- update
def policy_step(cfg: Config, policy: ActorCritic, obs: Tensor, act: Tensor,
                adv: Tensor, objective: Callable[[Tensor], Tensor] | None = None
                ) -> dict[str, float]:
    """One TRPO step of the actor's parameters θ on a batch; returns its metrics.

    ``adv`` is used as given (normalise before).  π_old is the policy as it is on entry.
    ``objective(logp_old)``, if given, replaces the surrogate L(θ) maximised inside the trust
    region (evaluated at the current parameters; Q-Prop's control-variate surrogate uses it).

    Shapes: obs ``(B, *obs_shape)`` (for a recurrent policy a
    :class:`~policylab.data.sequence.SequenceBatch` whose valid steps are the B rows: every
    ``policy.dist`` then recomputes the sequences, so F goes through the recurrence),
    act ``(B, *act_shape)``, adv ``(B,)``.
    """
    fast = None if objective is not None else choose_passes(cfg, policy, obs, act, adv)
    if fast is not None:  # None: the torch passes below
        return numpy_policy_step(cfg, policy, fast, obs)
    params = policy.actor_parameters()
    theta_old = flat_params(params)
    if objective is None:
        # one forward pass at θ_old gives π_old (frozen) and L(θ_old) with its graph
        dist0 = policy.dist(obs)
        old = frozen(dist0)  # π_old, fixed during the step
        logp_old = old.log_prob(act)
        L_old = surrogate(dist0.log_prob(act), logp_old, adv)
    else:
        with torch.no_grad():
            old = frozen(policy.dist(obs))
            logp_old = old.log_prob(act)
        L_old = objective(logp_old)
    # F (and so s and sᵀFs) from a subsample of the batch where cfg.fvp_subsample < 1
    obs_f = fisher_rows(obs, getattr(cfg, "fvp_subsample", 1.0))
    with torch.no_grad():
        old_f = old if obs_f is obs else frozen(policy.dist(obs_f))
    fvp = choose_fvp(getattr(cfg, "fvp", "auto"), policy, obs_f, params, cfg.cg_damping)
    ng = natural_gradient(L_old, lambda: mean_kl(old_f, policy.dist(obs_f)), params,
                          cfg.cg_damping, cfg.cg_iters, fvp=fvp)
    # β = sqrt(2δ / sᵀFs): the quadratic model ½ (βs)ᵀF(βs) of the KL equals δ
    beta = float(np.sqrt(2.0 * cfg.max_kl / ng.sFs)) if ng.sFs > 0 else 0.0
    fullstep = beta * ng.step_dir  # (P,)

    # Each candidate θ_k is evaluated once: its π_θ gives both the surrogate and the KL, and
    # the accepted one's also the step's statistics (the same numbers as a pass for each).
    last: dict[str, Any] = {}

    def neg_surrogate(theta: Tensor) -> float:  # the line search minimises −L
        set_flat_params(params, theta)
        with torch.no_grad():
            d = policy.dist(obs)
            L = (surrogate(d.log_prob(act), logp_old, adv) if objective is None
                 else objective(logp_old))
        last.update(dist=d, L=L)
        return -float(L)

    def within_trust_region(theta: Tensor) -> bool:  # parameters already set to theta
        with torch.no_grad():  # a state-independent log_std is the parameter itself
            return float(mean_kl(old, last["dist"])) <= cfg.max_kl

    theta_new, accepted, n_backtracks = backtracking_line_search(
        neg_surrogate, theta_old, fullstep,
        # expected improvement of the full step to first order: g·βs
        expected_improve=float(ng.g.dot(fullstep)) if cfg.accept_ratio > 0 else None,
        max_backtracks=cfg.max_backtracks, ratio=cfg.backtrack_ratio,
        accept=within_trust_region, accept_ratio=cfg.accept_ratio, f0=-float(L_old.detach()))
    set_flat_params(params, theta_new)  # θ_old again when nothing was accepted
    with torch.no_grad():
        if accepted:
            new, L_new = last["dist"], last["L"]
        else:
            new, L_new = policy.dist(obs), L_old.detach()
        return {
            "surrogate_improvement": float(L_new - L_old.detach()),
            "expected_improvement": float(ng.g.dot(theta_new - theta_old)),
            "kl": float(mean_kl(old, new)),
            "entropy": float(new.entropy().mean()),
            "step_size": beta,
            "backtracks": float(n_backtracks),
            "accepted": float(accepted),
        }


def numpy_policy_step(cfg: Config, policy: ActorCritic, fast: NumpyPasses,
                      obs: Tensor) -> dict[str, float]:
    """:func:`policy_step` on NumPy passes (``passes='numpy'``): the same draw of F's rows, the
    same direction, line search and metrics, to float rounding."""
    params = policy.actor_parameters()
    theta_old = flat_params(params)
    fast.set_fisher_rows(fisher_rows(obs, getattr(cfg, "fvp_subsample", 1.0)))
    ng = fast.natural_gradient(cfg.cg_damping, cfg.cg_iters)
    beta = float(np.sqrt(2.0 * cfg.max_kl / ng.sFs)) if ng.sFs > 0 else 0.0
    fullstep = beta * ng.step_dir  # (P,)
    last = {}

    def neg_surrogate(theta: Tensor) -> float:  # one pass gives L and KL̄ of a candidate
        set_flat_params(params, theta)
        last["eval"] = fast.evaluate()
        return -last["eval"].surrogate

    theta_new, accepted, n_backtracks = backtracking_line_search(
        neg_surrogate, theta_old, fullstep,
        expected_improve=float(ng.g.dot(fullstep)) if cfg.accept_ratio > 0 else None,
        max_backtracks=cfg.max_backtracks, ratio=cfg.backtrack_ratio,
        accept=lambda theta: last["eval"].kl <= cfg.max_kl, accept_ratio=cfg.accept_ratio,
        f0=-fast.surrogate_old)
    set_flat_params(params, theta_new)  # θ_old again when nothing was accepted
    new = last["eval"] if accepted else fast.evaluate()
    return {
        "surrogate_improvement": (new.surrogate - fast.surrogate_old) if accepted else 0.0,
        "expected_improvement": float(ng.g.dot(theta_new - theta_old)),
        "kl": new.kl,
        "entropy": new.entropy,
        "step_size": beta,
        "backtracks": float(n_backtracks),
        "accepted": float(accepted),
    }


def update(cfg: Config, policy: ActorCritic, vf_opt: torch.optim.Optimizer | None,
           buf: RolloutBuffer, step_fn: Callable[..., dict[str, float]] | None = None
           ) -> dict[str, float]:
    """The TRPO actor step, then the critic fit (none with ``vf_opt=None``, the linear
    baseline: ``v_loss`` is then its ½ E[(b − V^targ)²]), on one rollout; returns metrics."""
    b = buf.flat()
    adv = normalize(b.adv) if cfg.norm_adv else b.adv
    recurrent = is_recurrent(policy)
    # what π reads: the observations, or (recurrent) all env columns as whole sequences, whose
    # distribution rows are b's rows
    x = buf.sequences() if recurrent else b.obs
    # TNPG passes its fixed-step natural gradient here; TRPO's own is the line-searched step
    stats = (step_fn or policy_step)(cfg, policy, x, b.act, adv)
    if vf_opt is not None and recurrent:
        stats["v_loss"] = fit_recurrent_critic(policy, vf_opt, buf, cfg.vf_iters,
                                               cfg.num_minibatches)
    else:
        stats["v_loss"] = (fit_critic(policy, vf_opt, b.obs, b.v_target, cfg.vf_iters,
                                      cfg.num_minibatches) if vf_opt is not None
                           else float(value_loss(b.value, b.v_target)))
    stats["explained_variance"] = explained_variance(b.value, b.v_target)
    return stats


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    if cfg.policy != "mlp":
        return build_recurrent(cfg, observation_space, action_space,
                               critic=cfg.baseline == "value")
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, log_std_init=cfg.log_std_init,
                       critic=cfg.baseline == "value")


def train(cfg: Config, run: Run) -> ActorCritic:
    return batch_loop(cfg, run, build_policy(cfg, run.observation_space, run.action_space),
                      update)


def batch_loop(cfg: Any, run: Run, policy: ActorCritic,
               update_fn: Callable[[Any, ActorCritic, Any, Any], dict[str, float]]
               ) -> ActorCritic:
    """The on-policy loop TRPO and TNPG share: collect ``num_steps × num_envs`` with GAE under
    the configured baseline (a critic, or rllab's linear one), sequences for a recurrent policy,
    then ``update_fn(cfg, policy, vf_opt, buf)``; one log row per iteration."""
    vf_opt, lin = None, None
    carried = RecurrentState(policy, cfg.num_envs) if is_recurrent(policy) else None
    rec = {} if carried is None else {"recurrent_state": carried}  # the carry at the boundary
    if cfg.baseline == "value":
        vf_opt = torch.optim.Adam(policy.critic_parameters(), lr=cfg.vf_learning_rate)
        run.track(policy=policy, optimizer=vf_opt, **rec)  # resuming: loads their state here
    else:
        lin = RolloutLinearBaseline(run.observation_space.shape, cfg.num_envs, cfg.linear_reg,
                                   cfg.bootstrap_truncated)
        run.track(policy=policy, **lin.tracked(), **rec)
    buf = (RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                    run.action_space) if carried is None else
           SequenceBuffer.for_policy(cfg.num_steps, cfg.num_envs, run.observation_space,
                                     run.action_space, policy))
    obs = run.env.reset()
    while not run.done:
        if carried is None:
            obs = collect_gae(run.env, buf, obs, policy, cfg.gamma, cfg.gae_lambda, lin)
        else:
            obs = collect_sequences_gae(run.env, buf, obs, policy, carried, cfg.gamma,
                                        cfg.gae_lambda, lin)
        run.log(**update_fn(cfg, policy, vf_opt, buf))
    return policy


register("trpo", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Schulman et al. 2015",
         summary="natural gradient by CG, KL-constrained line search, GAE, separate critic")
