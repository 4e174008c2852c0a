"""Off-PAC — off-policy actor-critic (Degris, White & Sutton 2012, arXiv:1205.4839).

Actions come from a behaviour policy β; the target policy π_θ is improved from that data with
the per-decision importance weight ρ = π_θ(a|s) / β(a|s). The paper's updates (§3, with
eligibility traces e ← ρ (∇ + γλ e)) are

    δ_t  = r_t + γ (1 − terminated_t) V_w(s_{t+1}) − V_w(s_t)
    critic  w ← w + α_v δ_t e_v,    actor  θ ← θ + α_u δ_t e_u,
            e_u ← ρ_t (∇_θ log π_θ(a_t|s_t) + γλ e_u)

Their forward view over a batch of ``num_steps`` steps is the ρ-weighted λ-advantage

    A_t = ρ_t (δ_t + γλ (1 − done_t) A_{t+1}),   A_T = 0 past the rollout,

(the off-policy λ-return G^λ_t = V(s_t) + A_t, Sutton & Barto 2018, eq. 12.26), and the losses
minimised are J_π = −E_β[A_t log π_θ(a_t|s_t)] − c_ent E[H[π_θ(·|s)]] and the semi-gradient
critic loss J_V = ½ E_β[(G^λ_t − V_w(s_t))²] (G^λ a constant). λ = 0 gives the one-step
Off-PAC update A_t = ρ_t δ_t. A semi-gradient TD critic replaces the paper's GTD(λ) (the
gradient-correction term is dropped); updates use batches of ``num_envs × num_steps``
transitions, as A2C does. ρ may be truncated at ``rho_max`` (None: exact weights).

The behaviour policy is recorded with every action, so ρ is exact:
``behaviour="mixture"`` — β(·|s) = (1 − ε) π_θ_old(·|s) + ε / |A| (the policy at collection time,
mixed with uniform); ``behaviour="uniform"`` — β = 1/|A| (the paper's fixed random behaviour).
Discrete actions only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, collect
from policylab.nn import ActorCritic
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    total_timesteps: int = 100_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 1e-3
    """Adam step size of actor and critic."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_steps: int = 16
    """Steps per copy per update."""
    gamma: float = 0.99
    """Discount factor γ."""
    gae_lambda: float = 0.9
    """Trace decay λ of the ρ-weighted λ-advantage (0: one-step Off-PAC)."""
    behaviour: str = "mixture"
    """β: 'mixture' ((1 − ε) π_old + ε uniform) or 'uniform'."""
    behaviour_epsilon: float = 0.3
    """ε of the mixture behaviour policy."""
    rho_max: float | None = None
    """Truncate ρ = π/β at this value (None: exact importance weights)."""
    vf_coef: float = 0.5
    """Weight of the critic loss J_V."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient c_ent."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of actor and critic."""
    activation: str = "tanh"
    """Hidden activation."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "num_steps", "max_grad_norm")
        non_negative(self, "vf_coef", "ent_coef")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "gae_lambda", 0.0, 1.0)
        in_range(self, "behaviour_epsilon", 0.0, 1.0)
        one_of(self, "behaviour", ("mixture", "uniform"))
        if self.rho_max is not None:
            positive(self, "rho_max")


# ----------------------------------------------------------------------------- losses
def importance_weight(logp: Tensor, logp_behaviour: Tensor, rho_max: float | None) -> Tensor:
    """ρ = π_θ(a|s) / β(a|s), optionally truncated; a constant (no gradient). Shapes: (B,)."""
    rho = torch.exp(logp.detach() - logp_behaviour)
    return rho if rho_max is None else rho.clamp(max=rho_max)


def lambda_advantage(rho: Tensor, delta: Tensor, done: Tensor, gamma: float, gae_lambda: float
                     ) -> Tensor:
    """A_t = ρ_t (δ_t + γλ (1 − done_t) A_{t+1}), A_T = 0. Shapes: all (T, N), constants."""
    adv = torch.zeros_like(delta)
    nxt = torch.zeros_like(delta[0])
    for t in range(delta.shape[0] - 1, -1, -1):
        nxt = rho[t] * (delta[t] + gamma * gae_lambda * (1.0 - done[t]) * nxt)
        adv[t] = nxt
    return adv


def offpac_loss(policy: ActorCritic, buf: RolloutBuffer, *, gamma: float, gae_lambda: float,
                rho_max: float | None, vf_coef: float, ent_coef: float) -> tuple[Tensor, Tensor]:
    """J_π + c_v J_V − c_ent H on one rollout (``buf.logp`` holds log β(a|s), ``buf.next_value``
    V(s') under the current critic); returns (loss, [pg_loss, v_loss, entropy, rho_mean])."""
    dist = policy.dist(buf.obs)  # (T, N) batch
    logp = dist.log_prob(buf.act)
    value = policy.value(buf.obs)
    rho = importance_weight(logp, buf.logp, rho_max)
    with torch.no_grad():
        # δ = r + γ (1 − terminated) V(s') − V(s)
        delta = buf.rew + gamma * (1.0 - buf.terminated) * buf.next_value - value
        done = torch.maximum(buf.terminated, buf.truncated)
        adv = lambda_advantage(rho, delta, done, gamma, gae_lambda)
        g_lambda = value + adv  # the off-policy λ-return
    pg_loss = -(adv * logp).mean()  # J_π = −E_β[A log π(a|s)]
    v_loss = 0.5 * (g_lambda - value).pow(2).mean()  # J_V = ½ E_β[(G^λ − V)²]
    entropy = dist.entropy().mean()
    loss = pg_loss + vf_coef * v_loss - ent_coef * entropy
    return loss, torch.stack([pg_loss.detach(), v_loss.detach(), entropy.detach(), rho.mean()])


STATS = ("pg_loss", "v_loss", "entropy", "rho_mean")


# ----------------------------------------------------------------------------- update
def behaviour_act(policy: ActorCritic, cfg: Config, n_actions: int):
    """``act_fn`` for :func:`policylab.data.collect`: a ~ β(·|s), returning log β(a|s)."""
    log_uniform = -math.log(n_actions)

    def act_fn(obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        probs = policy.dist(obs).probs
        if cfg.behaviour == "uniform":
            beta = torch.full_like(probs, 1.0 / n_actions)
        else:
            beta = (1.0 - cfg.behaviour_epsilon) * probs + cfg.behaviour_epsilon / n_actions
        a = torch.multinomial(beta, 1).squeeze(-1)
        logb = beta.gather(-1, a[:, None]).squeeze(-1).log()
        if cfg.behaviour == "uniform":
            logb = torch.full_like(logb, log_uniform)
        return a, logb, torch.zeros_like(logb)

    return act_fn


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation)


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    run.track(policy=policy, optimizer=opt)
    buf = RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                   run.action_space)
    act_fn = behaviour_act(policy, cfg, int(run.action_space.n))
    obs = run.env.reset()
    while not run.done:
        # next_value = V(final_obs) under no_grad: the critic of this update, a constant
        obs = collect(run.env, buf, obs, act_fn, policy.value)
        loss, stats = offpac_loss(policy, buf, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda,
                                  rho_max=cfg.rho_max, vf_coef=cfg.vf_coef,
                                  ent_coef=cfg.ent_coef)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
        opt.step()
        run.log(**dict(zip(STATS, stats.tolist())))
    return policy


register("offpac", Config, build_policy, train, action_spaces=("discrete",),
         paper="Degris et al. 2012",
         summary="off-policy actor-critic with importance weights π/β from a behaviour policy")
