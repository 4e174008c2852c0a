"""SAC — Soft Actor-Critic (Haarnoja et al. 2018, arXiv:1801.01290; automatic temperature from
Haarnoja et al. 2018b, arXiv:1812.05905).

Maximum-entropy RL: maximise E[Σ γ^t (r_t + α H(π(·|s_t)))]. A squashed Gaussian actor
a = tanh(u), u ~ N(μ_φ(s), σ_φ(s)²), twin critics Q_θ1, Q_θ2 with Polyak-averaged targets θ̄, and
per gradient step (a' ~ π(·|s'), ã ~ π(·|s) reparameterised):

    y      = r + γ (1 − terminated) (min_k Q_θ̄k(s', a') − α log π(a'|s'))
    J_Q    = Σ_k ½ E[(Q_θk(s, a) − y)²]
    J_π    = E[α log π(ã|s) − min_k Q_θk(s, ã)]
    J(α)   = E[−log α · (log π(ã|s) + H̄)],   H̄ = −dim(A)   (when autotune)
    θ̄     ← τ θ + (1 − τ) θ̄

Box actions only (in the policy's [−1, 1]; the environment rescales).

Speed: the twin critics are one batched ensemble (one ``baddbmm`` per layer for both); the
three losses share **one** backward pass and one fused Adam step — the actor's loss reads the
critics through constant weights (``EnsembleQ(..., frozen=True)``), so its gradient reaches only
φ, and J_Q's only θ. The actor is therefore updated against the critics of the start of the step
rather than the just-updated ones (the simultaneous form of the update).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, positive
from policylab.data.replay import ReplayBatch, ReplayBuffer
from policylab.envs.spaces import obs_dim
from policylab.nn.qnets import (
    EnsembleQ,
    TanhGaussianActor,
    adam,
    adam_step,
    flush_denormal,
    polyak,
)
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    total_timesteps: int = 20_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 1e-3
    """Adam step size of actor, critics and temperature."""
    num_envs: int = 1
    """Parallel environment copies."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions."""
    gamma: float = 0.99
    """Discount factor γ."""
    tau: float = 0.005
    """Polyak rate of the target critics, θ̄ ← τ θ + (1 − τ) θ̄."""
    batch_size: int = 128
    """Minibatch size of each gradient step."""
    learning_starts: int = 1_000
    """Env steps of uniformly random actions before learning starts."""
    train_frequency: int = 1
    """Vector steps between rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""
    target_network_frequency: int = 1
    """Gradient steps between target-critic updates."""
    alpha: float = 1.0
    """Entropy temperature α (its initial value when autotune)."""
    autotune: bool = True
    """Adapt α by gradient descent on J(α) towards the target entropy."""
    target_entropy: float | None = None
    """H̄ of J(α); None means −dim(A)."""
    n_critics: int = 2
    """Critics in the ensemble; the target takes their minimum."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of actor and critics."""
    activation: str = "relu"
    """Hidden activation."""
    n_step: int = 1
    """Horizon n of the bootstrapped return."""
    log_interval: int = 1_000
    """Env steps per logged iteration (checkpoints land on these boundaries)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "buffer_size", "batch_size",
                 "train_frequency", "gradient_steps", "target_network_frequency", "alpha",
                 "n_critics", "n_step", "log_interval")
        non_negative(self, "learning_starts")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "tau", 0.0, 1.0, lo_open=True)


# ----------------------------------------------------------------------------- losses
def soft_q_target(rew: Tensor, discount: Tensor, terminated: Tensor, q_next: Tensor,
                  logp_next: Tensor, alpha: Tensor) -> Tensor:
    """y = r + γ (1 − terminated) (min_k Q_θ̄k(s', a') − α log π(a'|s')).
    Shapes: q_next (K, B); the rest (B,) → (B,)."""
    return rew + discount * (1.0 - terminated) * (q_next.min(dim=0).values - alpha * logp_next)


def critic_loss(q: Tensor, y: Tensor) -> Tensor:
    """J_Q = Σ_k ½ E[(Q_k(s, a) − y)²]. Shapes: q (K, B), y (B,)."""
    return 0.5 * (q - y).pow(2).mean(dim=1).sum()


def actor_loss(logp: Tensor, q_pi: Tensor, alpha: Tensor) -> Tensor:
    """J_π = E[α log π(ã|s) − min_k Q_k(s, ã)]. Shapes: logp (B,), q_pi (K, B)."""
    return (alpha * logp - q_pi.min(dim=0).values).mean()


def alpha_loss(log_alpha: Tensor, logp: Tensor, target_entropy: float) -> Tensor:
    """J(α) = E[−log α (log π(ã|s) + H̄)]: α grows while the entropy −log π is below H̄."""
    return -(log_alpha * (logp.detach() + target_entropy)).mean()


STATS = ("q_loss", "pi_loss", "alpha_loss", "alpha", "entropy", "q_mean")


# ----------------------------------------------------------------------------- update
def sac_loss(actor: TanhGaussianActor, critic: EnsembleQ, critic_target: EnsembleQ,
             log_alpha: Tensor, b: ReplayBatch, target_entropy: float, autotune: bool
             ) -> tuple[Tensor, Tensor]:
    """J_Q + J_π (+ J(α)) of one minibatch, for one backward pass; returns (loss, STATS)."""
    alpha = log_alpha.detach().exp()
    with torch.no_grad():
        a_next, logp_next = actor.sample(b.next_obs)
        y = soft_q_target(b.rew, b.discount, b.terminated, critic_target(b.next_obs, a_next),
                          logp_next, alpha)
    q = critic(b.obs, b.act)
    q_loss = critic_loss(q, y)
    a_pi, logp = actor.sample(b.obs)
    pi_loss = actor_loss(logp, critic(b.obs, a_pi, frozen=True), alpha)
    loss = q_loss + pi_loss
    a_loss = alpha_loss(log_alpha, logp, target_entropy) if autotune else torch.zeros(())
    if autotune:
        loss = loss + a_loss
    stats = torch.stack([q_loss.detach(), pi_loss.detach(), a_loss.detach(), alpha,
                         -logp.detach().mean(), q.detach().mean()])
    return loss, stats


def update(cfg: Config, actor: TanhGaussianActor, critic: EnsembleQ, critic_target: EnsembleQ,
           log_alpha: Tensor, opt: torch.optim.Optimizer, replay: ReplayBuffer,
           rng: np.random.Generator, target_entropy: float, n_updates: int) -> Tensor:
    """``gradient_steps`` SAC steps; returns summed STATS. ``n_updates`` counts earlier steps
    (for ``target_network_frequency``)."""
    total = torch.zeros(len(STATS))
    for g in range(cfg.gradient_steps):
        b = replay.sample(cfg.batch_size, rng)
        loss, stats = sac_loss(actor, critic, critic_target, log_alpha, b, target_entropy,
                               cfg.autotune)
        loss.backward()
        adam_step(opt)
        if (n_updates + g + 1) % cfg.target_network_frequency == 0:
            polyak(critic_target, critic, cfg.tau)
        total += stats
    return total


class _Temperature(torch.nn.Module):
    """log α as a module, so it is checkpointed with the networks."""

    def __init__(self, alpha: float) -> None:
        super().__init__()
        self.log_alpha = torch.nn.Parameter(torch.tensor(float(np.log(alpha))))


def build_policy(cfg: Config, observation_space, action_space) -> TanhGaussianActor:
    return TanhGaussianActor(obs_dim(observation_space), int(np.prod(action_space.shape)),
                             cfg.hidden, cfg.activation)


def train(cfg: Config, run: Run) -> TanhGaussianActor:
    with flush_denormal():  # see policylab.nn.qnets.flush_denormal
        return _train(cfg, run)


def _train(cfg: Config, run: Run) -> TanhGaussianActor:
    o_dim, a_dim = obs_dim(run.observation_space), int(np.prod(run.action_space.shape))
    actor = build_policy(cfg, run.observation_space, run.action_space)
    critic = EnsembleQ(o_dim, a_dim, cfg.hidden, cfg.n_critics, cfg.activation)
    critic_target = EnsembleQ(o_dim, a_dim, cfg.hidden, cfg.n_critics, cfg.activation)
    critic_target.load_state_dict(critic.state_dict())
    critic_target.requires_grad_(False)
    temp = _Temperature(cfg.alpha)
    temp.requires_grad_(cfg.autotune)
    # one Adam over all parameters = separate Adams with the same settings (it is per-parameter)
    opt = adam([*critic.parameters(), *actor.parameters(), *temp.parameters()],
               cfg.learning_rate)
    N = run.num_envs
    replay = ReplayBuffer.for_spaces(cfg.buffer_size, N, run.observation_space, run.action_space,
                                     n_step=cfg.n_step, gamma=cfg.gamma)
    run.track(policy=actor, critic=critic, critic_target=critic_target, temperature=temp,
              optimizer=opt, replay=replay)
    target_entropy = -float(a_dim) if cfg.target_entropy is None else cfg.target_entropy
    rng = run.np_rng
    steps_per_iter = max(1, cfg.log_interval // N)
    obs = run.env.reset()
    while not run.done:
        total, n = torch.zeros(len(STATS)), 0
        for _ in range(steps_per_iter):
            if run.timesteps < cfg.learning_starts:
                act = rng.uniform(-1.0, 1.0, size=(N, a_dim)).astype(np.float32)
            else:
                act = actor.act(torch.as_tensor(obs, dtype=torch.float32)).numpy()
            tr = run.env.step(act)
            replay.add(obs, act, tr.rew, tr.final_obs, tr.terminated, tr.truncated)
            obs = tr.obs
            if (run.timesteps >= cfg.learning_starts
                    and (run.timesteps // N) % cfg.train_frequency == 0):
                # the update count derives from the step count, so resume continues it exactly
                n_updates = ((run.timesteps - cfg.learning_starts) // N // cfg.train_frequency
                             * cfg.gradient_steps)
                total += update(cfg, actor, critic, critic_target, temp.log_alpha, opt, replay,
                                rng, target_entropy, n_updates)
                n += cfg.gradient_steps
            if run.done:
                break
        stats = dict(zip(STATS, (total / n).tolist())) if n else dict.fromkeys(STATS, np.nan)
        run.log(**stats, replay_size=len(replay))
    return actor


register("sac", Config, build_policy, train, action_spaces=("box",),
         paper="Haarnoja et al. 2018",
         summary="squashed Gaussian actor, twin-critic ensemble, automatic entropy temperature")
