"""Q-Prop (Gu et al. 2017a, arXiv:1611.02247, ICLR) and the interpolated policy gradient (IPG,
Gu et al. 2017b, arXiv:1706.00387, NIPS) on top of TRPO (seed 001, slide 39: "TRPO and DPG
combined").

An off-policy critic Q_w, trained DDPG-style from replay, serves as a control variate for TRPO's
likelihood-ratio gradient. Its first-order Taylor expansion at the policy mean μ_θ(s),

    Ā(s, a) = ∇_a Q_w(s, a)|_{a=μ_θ(s)} · (a − μ_θ(s)),

is subtracted from the GAE advantage Â and its expectation under π added back analytically
(E_{a~N(μ, Σ)}[∇_θ log π(a|s) (a − μ)ᵀ] = ∇_θ μ, so the estimator stays unbiased for any fixed
η(s)):

    ∇J = E_{ρπ,π}[∇_θ log π_θ(a|s) (Â(s, a) − η Ā(s, a))]
         + E_{ρπ}[η ∇_a Q_w(s, a)|_{a=μ_θ(s)} ∇_θ μ_θ(s)]

η: ``"fixed"`` (η = ``eta_value``, 1 in the paper's standard Q-Prop), ``"conservative"``
(η_t = 1[Â_t Ā_t > 0], rllab++ ``adapt1``), ``"aggressive"`` (η_t = sign(Â_t Ā_t),
``adapt2``) or ``"optimal"`` (one η per batch, Ĉov(Â, Ā)/V̂ar(Ā) clipped to [0, 1]). The
interpolated gradient with ν ∈ [0, 1] mixes in the deterministic gradient:

    ∇J_ν = (1 − ν) [Q-Prop's two terms above] + ν E_{ρπ}[∇_a Q_w(s, μ_θ(s)) ∇_θ μ_θ(s)]

(ν = 0: Q-Prop, and with η = 0 exactly TRPO; ν = 1: a deterministic-gradient step;
``nu_anneal``: ν_t = ν (1 − t / total_timesteps), Q-Prop's unbiased estimator by the end). The
surrogate whose gradient this is,

    L(θ) = (1 − ν) E[π_θ/π_old · (Â − ηĀ)] + E[((1 − ν) η + ν) Q_w(s, μ_θ(s))],

or, in IPG's off-policy form (``ipg_states="replay"``, Gu et al. 2017b, Algorithm 1), with the
ν term over states s ~ β drawn from the replay,

    L(θ) = (1 − ν) {E_ρπ[π_θ/π_old · (Â − ηĀ)] + E_ρπ[η Q_w(s, μ_θ(s))]}
           + ν E_ρβ[Q_w(s, μ_θ(s))],

takes TRPO's KL-constrained natural-gradient step (conjugate gradient, β = sqrt(2δ/sᵀFs),
backtracking line search: ``policylab.optim.trust_region``). Like rllab++, (Â − ηĀ) is
centred and scaled by its standard deviation; unlike rllab++, the analytic term is scaled by the
same factor, so the two terms keep the paper's relative weight (TRPO's step length does not
depend on the gradient's scale).

The critic: y = r + γ (1 − terminated) Q_w̄(s', μ_θ(s')), the next action the current policy's
mean (no target policy), a Polyak target Q_w̄ (τ = 0.005; rllab++ 0.001); ``qf_updates_ratio``
× batch size Adam steps on uniform replay minibatches per iteration, before the policy step.
``qf_clip_actions`` feeds Q_w the action clipped to the box, as the environment applies it. Box
actions only.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from policylab.algos import trpo
from policylab.config import in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, collect, explained_variance, normalize
from policylab.data.replay import ReplayBuffer
from policylab.envs.spaces import obs_dim
from policylab.errors import ConfigError
from policylab.nn import ActorCritic
from policylab.nn.bounded import BoundedActorCritic
from policylab.nn.fit import fit_critic
from policylab.nn.qnets import EnsembleQ, polyak
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(trpo.Config):
    total_timesteps: int = 100_000
    """Environment steps to train for, summed over all environment copies."""
    normalize_obs: bool = True
    """Standardize observations with running statistics (PPO's and TRPO's Pendulum setting)."""
    normalize_reward: bool = True
    """Scale rewards by the running std of the discounted return."""
    num_envs: int = 4
    """Parallel environment copies."""
    num_steps: int = 250
    """Steps per copy per iteration; the batch is num_envs·num_steps (1,000: twice the
    iterations of 8 copies for the same samples, and both Q-Prop and TRPO reach −300 sooner)."""
    gamma: float = 0.9
    """Discount factor γ (Pendulum's: with 0.99 the 100k default solved 2 of 5 seeds)."""
    gae_lambda: float = 0.95
    """GAE λ. 0.95: SB3's TRPO default, which RL-Zoo's tuned Pendulum-v1 TRPO keeps (with γ 0.9;
    its PPO entry uses 0.95 too). TRPO's 0.97 (Schulman et al. 2016) left seeds 0 and 4 at −284.3
    and −492.4 after the 100k steps; 0.95 solves all of seeds 0–4 (docs/defaults.md)."""
    eta: str = "optimal"
    """η of the control variate: 'fixed' (eta_value), 'conservative', 'aggressive' or
    'optimal' (the batch's Cov(Â, Ā) / Var(Ā) clipped to [0, 1]). The per-sample
    'conservative' η depends on a_t and is biased: on 1,000-step batches it stalled at −310 on
    seed 4, where 'optimal' and TRPO reached −300 by 30k steps."""
    eta_value: float = 1.0
    """η when eta='fixed' (0 turns the control variate off: TRPO)."""
    nu: float = 0.0
    """IPG interpolation ν ∈ [0, 1]: 0 Q-Prop, 1 the deterministic policy gradient."""
    nu_anneal: bool = False
    """Anneal ν linearly to 0 over the run (ν_t = ν · (1 − t / total_timesteps)): the ν term
    early, where it is worth the most, Q-Prop's unbiased estimator late."""
    ipg_states: str = "on_policy"
    """States of the ν-weighted deterministic term E_s[Q_w(s, μ_θ(s))]: 'on_policy' (the
    batch's states, s ~ ρ^π) or 'replay' (``ipg_batch_size`` states drawn uniformly from the
    replay, s ~ ρ^β: the off-policy form of Gu et al. 2017b, Algorithm 1)."""
    ipg_batch_size: int = 0
    """Replay states per iteration for ipg_states='replay' (0: the on-policy batch size)."""
    qf_hidden: tuple[int, ...] = (100, 100)
    """Hidden layer sizes of Q_w (rllab++: 100×100 relu)."""
    qf_learning_rate: float = 1e-3
    """Adam step size of Q_w."""
    qf_batch_size: int = 64
    """Critic minibatch size."""
    qf_updates_ratio: float = 0.25
    """Critic gradient steps per iteration = ratio × batch size (rllab++: 1.0)."""
    qf_tau: float = 0.005
    """Polyak rate of the target critic per critic step. rllab++'s 0.001 assumes one critic
    step per sample; at qf_updates_ratio 0.25 it lags Q_w by ~4,000 env steps, and Â and Ā
    were a third as correlated (mean cv_corr 0.05 against 0.14 on seed 1's first 50k)."""
    qf_clip_actions: bool = False
    """Feed Q_w the action clipped to the action box, as the environment applies it, so
    Q_w(s, a) = Q_w(s, clip(a)) like the true Q and ∇_a Q_w is 0 outside the box rather than an
    extrapolation. Without it the ν term pushed the mean out of the box (Pendulum, seed 4, ν = 1,
    no reward normalization: 78 % of states with |μ| > 1 after 16k steps, never −300)."""
    bound_mean: bool = False
    """Box: the Gaussian's mean through tanh into the (rescaled) action box [−1, 1], as ACER's
    and PCL's ``bound_mean``. With clipped actions neither the likelihood-ratio term nor the
    clipped critic's ∇_a Q (0 outside the box) pulls a mean that left the box back. TRPO's
    Fisher-vector product then goes through the tanh: the autograd one (the closed form
    assumes the plain MLP mean)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions."""
    learning_starts: int = 1_000
    """Transitions stored before the critic trains and the control variate is used."""

    def validate(self) -> None:
        super().validate()
        one_of(self, "eta", ("fixed", "conservative", "aggressive", "optimal"))
        one_of(self, "ipg_states", ("on_policy", "replay"))
        non_negative(self, "ipg_batch_size")
        in_range(self, "nu", 0.0, 1.0)
        positive(self, "qf_learning_rate", "qf_batch_size", "buffer_size")
        non_negative(self, "qf_updates_ratio", "learning_starts", "eta_value")
        in_range(self, "qf_tau", 0.0, 1.0, lo_open=True)
        if self.bound_mean and self.policy != "mlp":
            raise ConfigError(f"bound_mean needs policy='mlp' (got policy={self.policy!r}); "
                              "set bound_mean=False for a recurrent policy.")
        if self.bound_mean and self.fvp == "closed_form":
            raise ConfigError("fvp='closed_form' assumes the plain MLP mean, not tanh of it; "
                              "use fvp='auto' or 'autograd' with bound_mean.")


# ----------------------------------------------------------------------------- losses
def control_variate(dq_da: Tensor, act: Tensor, mean: Tensor) -> Tensor:
    """Ā(s, a) = ∇_a Q_w(s, μ(s)) · (a − μ(s)). Shapes: (B, d) → (B,)."""
    return (dq_da * (act - mean)).sum(-1)


def eta_weights(adv: Tensor, cv: Tensor, mode: str, value: float = 1.0) -> Tensor:
    """η_t: ``value`` (fixed), 1[Â Ā > 0] (conservative), sign(Â Ā) (aggressive), or one η
    for the batch, clip(Ĉov(Â, Ā) / V̂ar(Ā), 0, 1) (optimal: the variance-minimising η* of
    Gu et al. 2017a; one number, so it hardly depends on any single a_t). (B,)."""
    if mode == "fixed":
        return torch.full_like(adv, value)
    if mode == "optimal":
        a, c = adv - adv.mean(), cv - cv.mean()
        var = float(c.square().mean())
        eta = float((a * c).mean()) / var if var > 0 else 0.0
        return torch.full_like(adv, min(max(eta, 0.0), 1.0))
    cov = adv * cv  # the per-sample estimate of Cov(Â, Ā)
    return (cov > 0).to(adv.dtype) if mode == "conservative" else torch.sign(cov)


def critic_target(rew: Tensor, discount: Tensor, terminated: Tensor, q_next: Tensor) -> Tensor:
    """y = r + γ (1 − terminated) Q_w̄(s', μ_θ(s')). Shapes: (B,)."""
    return rew + discount * (1.0 - terminated) * q_next


def qprop_surrogate(ratio: Tensor, adv_cv: Tensor, q_mu: Tensor, eta: Tensor, nu: float,
                    scale: float, q_mu_off: Tensor | None = None) -> Tensor:
    """L(θ) = (1 − ν) E_ρπ[ratio (Â − ηĀ)] + scale · E_ρπ[((1 − ν) η + ν) Q_w(s, μ_θ(s))], or,
    given ``q_mu_off`` = Q_w(s, μ_θ(s)) on off-policy states s ~ ρ^β (IPG's β),

        (1 − ν) {E_ρπ[ratio (Â − ηĀ)] + scale · E_ρπ[η Q_w(s, μ_θ(s))]}
        + ν · scale · E_ρβ[Q_w(s, μ_θ(s))].

    ``adv_cv`` is the normalised (Â − ηĀ) and ``scale`` the factor it was divided by. Shapes:
    ratio, adv_cv, q_mu, eta (B,); q_mu_off (M,)."""
    lr = (1.0 - nu) * (ratio * adv_cv).mean()
    if q_mu_off is None:
        return lr + scale * (((1.0 - nu) * eta + nu) * q_mu).mean()
    return lr + scale * ((1.0 - nu) * (eta * q_mu).mean() + nu * q_mu_off.mean())


# ----------------------------------------------------------------------------- update
def policy_step(cfg: Config, policy: ActorCritic, critic: EnsembleQ | BoxQ | None, obs: Tensor,
                act: Tensor, adv: Tensor, off_obs: Tensor | None = None) -> dict[str, float]:
    """TRPO's trust-region step on the Q-Prop / IPG surrogate. ``critic=None``: no control
    variate and no analytic term (η = ν = 0), i.e. TRPO's own surrogate, normalised as TRPO
    normalises it. ``off_obs`` (M, *obs_shape): the states of the ν term (IPG's ρ^β); the KL
    of the trust region stays on the on-policy ``obs``."""
    if critic is None:
        eta = torch.zeros_like(adv)
        cv = torch.zeros_like(adv)
        nu = 0.0
    else:
        with torch.no_grad():
            mean_old = policy.dist(obs).mean.requires_grad_(True)  # μ_θold(s)
        (dq,) = torch.autograd.grad(critic(obs, mean_old, frozen=True).sum(), mean_old)
        cv = control_variate(dq, act, mean_old.detach())
        eta = eta_weights(adv, cv, cfg.eta, cfg.eta_value)
        nu = cfg.nu
    raw = adv - eta * cv
    scale = 1.0
    if cfg.norm_adv:  # TRPO's normalisation of (Â − ηĀ); the analytic term scaled alike
        scale = 1.0 / (float(raw.std(correction=0)) + 1e-8)
        raw = normalize(raw)

    def objective(logp_old: Tensor) -> Tensor:
        d = policy.dist(obs)
        q_mu = (critic(obs, d.mean, frozen=True)[0] if critic is not None
                else torch.zeros_like(adv))
        q_off = (critic(off_obs, policy.dist(off_obs).mean, frozen=True)[0]
                 if critic is not None and off_obs is not None else None)
        return qprop_surrogate(torch.exp(d.log_prob(act) - logp_old), raw, q_mu, eta, nu,
                               scale, q_off)

    # (fvp="auto" takes the autograd product for a bounded mean: nn.fisher refuses it)
    stats = trpo.policy_step(cfg, policy, obs, act, adv, objective=objective)
    return {**stats, "eta_mean": float(eta.mean()), "cv_corr": _corr(adv, cv)}


def _corr(x: Tensor, y: Tensor) -> float:
    """Pearson correlation of Â and Ā (how much variance the control variate can remove)."""
    x, y = x - x.mean(), y - y.mean()
    den = float(x.norm() * y.norm())
    return float((x * y).sum()) / den if den > 0 else 0.0


def fit_q(cfg: Config, policy: ActorCritic, critic: EnsembleQ | BoxQ, target: EnsembleQ | BoxQ,
          opt: torch.optim.Optimizer, replay: ReplayBuffer, rng: np.random.Generator,
          steps: int) -> float:
    """``steps`` Adam steps of ½ (Q_w(s, a) − y)² on uniform minibatches; returns the mean."""
    total = 0.0
    for _ in range(steps):
        b = replay.sample(cfg.qf_batch_size, rng)
        with torch.no_grad():
            a_next = policy.dist(b.next_obs).mean
            y = critic_target(b.rew, b.discount, b.terminated, target(b.next_obs, a_next)[0])
        loss = 0.5 * (critic(b.obs, b.act)[0] - y).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        polyak(target, critic, cfg.qf_tau)
        total += float(loss.detach())
    return total / max(steps, 1)


class BoxQ(torch.nn.Module):
    """Q_w(s, clip(a, low, high)): the critic of actions as the environment applies them (the
    gradient with respect to a is 0 outside the box). Holds no parameters of its own."""

    def __init__(self, q: EnsembleQ, low: Tensor, high: Tensor) -> None:
        super().__init__()
        self.q, self.low, self.high = q, low, high

    def forward(self, obs: Tensor, act: Tensor, frozen: bool = False) -> Tensor:
        return self.q(obs, torch.clamp(act, self.low, self.high), frozen)


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    if cfg.bound_mean and isinstance(action_space, gym.spaces.Box):
        return BoundedActorCritic(observation_space, action_space, hidden=cfg.hidden,
                                  activation=cfg.activation, log_std_init=cfg.log_std_init,
                                  critic=cfg.baseline == "value")
    return trpo.build_policy(cfg, observation_space, action_space)


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    vf_opt = torch.optim.Adam(policy.critic_parameters(), lr=cfg.vf_learning_rate)
    a_dim = int(np.prod(run.action_space.shape))
    critic = EnsembleQ(obs_dim(run.observation_space), a_dim, cfg.qf_hidden, 1, "relu")
    target = copy.deepcopy(critic)
    target.requires_grad_(False)
    qf_opt = torch.optim.Adam(critic.parameters(), lr=cfg.qf_learning_rate)
    N, T = cfg.num_envs, cfg.num_steps
    replay = ReplayBuffer.for_spaces(cfg.buffer_size, N, run.observation_space,
                                     run.action_space, gamma=cfg.gamma)
    run.track(policy=policy, optimizer=vf_opt, q=critic, q_target=target, q_optimizer=qf_opt,
              replay=replay)
    if cfg.qf_clip_actions:  # the tracked modules stay the bare critics
        low, high = (torch.as_tensor(b, dtype=torch.float32) for b in
                     (run.action_space.low, run.action_space.high))
        critic, target = BoxQ(critic, low, high), BoxQ(target, low, high)
    buf = RolloutBuffer.for_spaces(T, N, run.observation_space, run.action_space)
    obs = run.env.reset()
    while not run.done:
        obs = collect(run.env, buf, obs, policy.act_logp, policy.value)
        buf.compute_gae(cfg.gamma, cfg.gae_lambda)
        for t in range(T):
            replay.add(buf.obs[t].numpy(), buf.act[t].numpy(), buf.rew[t].numpy(),
                       buf.final_obs[t].numpy(), buf.terminated[t].numpy(),
                       buf.truncated[t].numpy())
        ready = len(replay) >= cfg.learning_starts
        q_loss = fit_q(cfg, policy, critic, target, qf_opt, replay, run.np_rng,
                       int(cfg.qf_updates_ratio * N * T)) if ready else float("nan")
        b = buf.flat()
        off_obs = None
        if ready and cfg.ipg_states == "replay" and cfg.nu > 0:
            off_obs = replay.sample(cfg.ipg_batch_size or N * T, run.np_rng).obs
        step_cfg = cfg
        if cfg.nu_anneal:
            step_cfg = dataclasses.replace(
                cfg, nu=cfg.nu * max(0.0, 1.0 - run.timesteps / cfg.total_timesteps))
        stats = policy_step(step_cfg, policy, critic if ready else None, b.obs, b.act, b.adv,
                            off_obs)
        if cfg.nu_anneal:
            stats["nu"] = step_cfg.nu
        stats["v_loss"] = fit_critic(policy, vf_opt, b.obs, b.v_target, cfg.vf_iters,
                                     cfg.num_minibatches)
        stats["explained_variance"] = explained_variance(b.value, b.v_target)
        run.log(**stats, q_loss=q_loss)
    return policy


register("qprop", Config, build_policy, train, action_spaces=("box",),
         paper="Gu et al. 2017a, b",
         summary="TRPO with an off-policy Taylor-expanded critic as control variate; IPG ν")
