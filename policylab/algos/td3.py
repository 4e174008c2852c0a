"""TD3 — Twin Delayed DDPG (Fujimoto et al. 2018, arXiv:1802.09477).

DDPG with three fixes for overestimation: clipped double Q-learning, target policy smoothing
and delayed actor updates. With target actor μ_φ̄ and target critics Q_θ̄k:

    a' = clip(μ_φ̄(s') + clip(ε, −c, c), −1, 1),   ε ~ N(0, σ̃²)        (target smoothing)
    y  = r + γ (1 − terminated) min_k Q_θ̄k(s', a')                     (clipped double Q)
    J_Q = Σ_k ½ E[(Q_θk(s, a) − y)²]
    every ``policy_frequency`` steps:  J_μ = −E[Q_θ1(s, μ_φ(s))],  θ̄ ← τθ + (1−τ)θ̄,  φ̄ ← τφ + (1−τ)φ̄

Exploration adds N(0, σ²) (or Ornstein–Uhlenbeck) noise to μ_φ(s). Box actions only (the
policy's [−1, 1]; the environment rescales). The twin critics are one batched ensemble; on actor
steps both losses share one backward pass (the actor reads the critic through constant weights).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data.replay import ReplayBatch, ReplayBuffer
from policylab.envs.spaces import obs_dim
from policylab.explore import make_noise
from policylab.nn.qnets import (
    DeterministicActor,
    EnsembleQ,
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
    """Adam step size of actor and critics."""
    num_envs: int = 1
    """Parallel environment copies."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions."""
    gamma: float = 0.99
    """Discount factor γ."""
    tau: float = 0.005
    """Polyak rate of the target networks."""
    batch_size: int = 128
    """Minibatch size of each gradient step."""
    learning_starts: int = 1_000
    """Env steps of uniformly random actions before learning starts."""
    train_frequency: int = 1
    """Vector steps between rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""
    policy_frequency: int = 2
    """Critic steps per actor (and target) update: the delay d."""
    policy_noise: float = 0.2
    """σ̃ of the target-smoothing noise (in the [−1, 1] action scale)."""
    noise_clip: float = 0.5
    """c: the smoothing noise is clipped to [−c, c]."""
    exploration_noise: float = 0.1
    """σ of the exploration noise added to μ(s)."""
    noise_type: str = "gaussian"
    """Exploration noise: 'gaussian' or 'ou' (Ornstein–Uhlenbeck)."""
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
                 "train_frequency", "gradient_steps", "policy_frequency", "n_step",
                 "log_interval")
        non_negative(self, "learning_starts", "policy_noise", "noise_clip", "exploration_noise")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "tau", 0.0, 1.0, lo_open=True)
        one_of(self, "noise_type", ("gaussian", "ou"))


# ----------------------------------------------------------------------------- losses
def smoothed_target_action(mu_next: Tensor, policy_noise: float, noise_clip: float) -> Tensor:
    """a' = clip(μ_φ̄(s') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ̃²). Shapes: (B, act_dim)."""
    eps = (torch.randn_like(mu_next) * policy_noise).clamp(-noise_clip, noise_clip)
    return (mu_next + eps).clamp(-1.0, 1.0)


def td3_target(rew: Tensor, discount: Tensor, terminated: Tensor, q_next: Tensor) -> Tensor:
    """y = r + γ (1 − terminated) min_k Q_θ̄k(s', a'). Shapes: q_next (K, B); rest (B,)."""
    return rew + discount * (1.0 - terminated) * q_next.min(dim=0).values


def critic_loss(q: Tensor, y: Tensor) -> Tensor:
    """J_Q = Σ_k ½ E[(Q_k(s, a) − y)²]. Shapes: q (K, B), y (B,)."""
    return 0.5 * (q - y).pow(2).mean(dim=1).sum()


STATS = ("q_loss", "pi_loss", "q_mean")


# ----------------------------------------------------------------------------- update
def td3_loss(cfg: Config, actor: DeterministicActor, actor_target: DeterministicActor,
             critic: EnsembleQ, critic_target: EnsembleQ, b: ReplayBatch, actor_step: bool
             ) -> tuple[Tensor, Tensor]:
    """J_Q (+ J_μ on actor steps) of one minibatch; returns (loss, STATS)."""
    with torch.no_grad():
        a_next = smoothed_target_action(actor_target(b.next_obs), cfg.policy_noise,
                                        cfg.noise_clip)
        y = td3_target(b.rew, b.discount, b.terminated, critic_target(b.next_obs, a_next))
    q = critic(b.obs, b.act)
    loss = q_loss = critic_loss(q, y)
    pi_loss = torch.zeros(())
    if actor_step:
        # J_μ = −E[Q_θ1(s, μ_φ(s))]; constant critic weights: the gradient reaches φ only
        pi_loss = -critic(b.obs, actor(b.obs), frozen=True)[0].mean()
        loss = loss + pi_loss
    return loss, torch.stack([q_loss.detach(), pi_loss.detach(), q.detach().mean()])


def update(cfg: Config, nets: tuple, opt: torch.optim.Optimizer, replay: ReplayBuffer,
           rng: np.random.Generator, n_updates: int) -> tuple[Tensor, int]:
    """``gradient_steps`` TD3 steps; returns (summed STATS, actor steps taken)."""
    actor, actor_target, critic, critic_target = nets
    total, actor_steps = torch.zeros(len(STATS)), 0
    for g in range(cfg.gradient_steps):
        actor_step = (n_updates + g + 1) % cfg.policy_frequency == 0
        b = replay.sample(cfg.batch_size, rng)
        loss, stats = td3_loss(cfg, actor, actor_target, critic, critic_target, b, actor_step)
        loss.backward()
        adam_step(opt)  # parameters without a gradient (the actor on critic-only steps) skip
        if actor_step:
            polyak(critic_target, critic, cfg.tau)
            polyak(actor_target, actor, cfg.tau)
            actor_steps += 1
        total += stats
    return total, actor_steps


def build_policy(cfg: Config, observation_space, action_space) -> DeterministicActor:
    return DeterministicActor(obs_dim(observation_space), int(np.prod(action_space.shape)),
                              cfg.hidden, cfg.activation)


def train(cfg: Config, run: Run) -> DeterministicActor:
    with flush_denormal():  # see policylab.nn.qnets.flush_denormal
        return _train(cfg, run)


def _train(cfg: Config, run: Run) -> DeterministicActor:
    o_dim, a_dim = obs_dim(run.observation_space), int(np.prod(run.action_space.shape))
    actor = build_policy(cfg, run.observation_space, run.action_space)
    actor_target = build_policy(cfg, run.observation_space, run.action_space)
    critic = EnsembleQ(o_dim, a_dim, cfg.hidden, 2, cfg.activation)
    critic_target = EnsembleQ(o_dim, a_dim, cfg.hidden, 2, cfg.activation)
    actor_target.load_state_dict(actor.state_dict())
    critic_target.load_state_dict(critic.state_dict())
    actor_target.requires_grad_(False)
    critic_target.requires_grad_(False)
    opt = adam([*critic.parameters(), *actor.parameters()], cfg.learning_rate)
    N = run.num_envs
    replay = ReplayBuffer.for_spaces(cfg.buffer_size, N, run.observation_space, run.action_space,
                                     n_step=cfg.n_step, gamma=cfg.gamma)
    noise = make_noise(cfg.noise_type, N, a_dim, cfg.exploration_noise)
    run.track(policy=actor, actor_target=actor_target, critic=critic,
              critic_target=critic_target, optimizer=opt, replay=replay, noise=noise)
    rng = run.np_rng
    nets = (actor, actor_target, critic, critic_target)
    steps_per_iter = max(1, cfg.log_interval // N)
    obs = run.env.reset()
    while not run.done:
        total, n, n_actor = torch.zeros(len(STATS)), 0, 0
        for _ in range(steps_per_iter):
            if run.timesteps < cfg.learning_starts:
                act = rng.uniform(-1.0, 1.0, size=(N, a_dim)).astype(np.float32)
            else:
                mu = actor.act(torch.as_tensor(obs, dtype=torch.float32)).numpy()
                act = np.clip(mu + noise.sample(rng), -1.0, 1.0)
            tr = run.env.step(act)
            replay.add(obs, act, tr.rew, tr.final_obs, tr.terminated, tr.truncated)
            noise.reset(tr.terminated | tr.truncated)
            obs = tr.obs
            if (run.timesteps >= cfg.learning_starts
                    and (run.timesteps // N) % cfg.train_frequency == 0):
                # derived from the step count, so a resumed run keeps the actor delay in phase
                n_updates = ((run.timesteps - cfg.learning_starts) // N // cfg.train_frequency
                             * cfg.gradient_steps)
                stats, k = update(cfg, nets, opt, replay, rng, n_updates)
                total += stats
                n += cfg.gradient_steps
                n_actor += k
            if run.done:
                break
        if n:
            stats = {"q_loss": float(total[0]) / n, "pi_loss": float(total[1]) / max(1, n_actor),
                     "q_mean": float(total[2]) / n}
        else:
            stats = dict.fromkeys(STATS, np.nan)
        run.log(**stats, replay_size=len(replay))
    return actor


register("td3", Config, build_policy, train, action_spaces=("box",),
         paper="Fujimoto et al. 2018",
         summary="clipped double Q, target policy smoothing, delayed actor updates")
