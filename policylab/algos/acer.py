"""ACER — actor-critic with experience replay (Wang et al. 2017, arXiv:1611.01224, ICLR).

An off-policy actor-critic on replayed segments (seed 001, slide 40: "Off-policy actor critic
+ Retrace"). Every step stores the behaviour distribution μ(·|x) it acted with, so the importance
weight ρ_t = π(a_t|x_t) / μ(a_t|x_t) is exact at replay time.

**Retrace** (Munos et al. 2016), backwards over a segment, V(x) = Σ_a π(a|x) Q(x, a):

    Q^ret(x_t, a_t) = r_t + γ c_{t+1} [Q^ret(x_{t+1}, a_{t+1}) − Q(x_{t+1}, a_{t+1})] + γ V(x_{t+1})

with traces c = min(1, ρ) (Discrete) or min(1, ρ^{1/d}) (Box, d action dimensions), starting
from V of the segment's last next state; a terminated step bootstraps 0, a truncated one
V(final state), and neither passes a trace across the episode boundary.

**Critic**: ½ (Q^ret − Q(x_t, a_t))² (Box adds ½ (V^target − V(x_t))²,
V^target = min(1, ρ_t)(Q^ret − Q̃(x_t, a_t)) + V(x_t)).

**Policy gradient w.r.t. the distribution statistics φ** (probabilities for Discrete, mean and
log σ for Box), truncation with bias correction, c = ``c``:

    ĝ = min(c, ρ_t) ∇_φ log f(a_t|φ) [Q^ret − V(x_t)]
        + E_{a~π}[ [1 − c/ρ(a)]_+ ∇_φ log f(a|φ) (Q(x_t, a) − V(x_t)) ] + c_ent ∇_φ H(f)

The expectation is an exact sum over actions for Discrete and one sample a' ~ π for Box.
**Efficient trust region**: with k = ∇_φ KL(f(·|φ_avg) ‖ f(·|φ)) of an average policy network
θ_avg ← α θ_avg + (1 − α) θ,

    z* = ĝ − max(0, (kᵀĝ − δ) / ‖k‖²) k

per step, and −z*·φ_θ is back-propagated to θ. **Box actions** use the stochastic dueling
network Q̃(x, a) = V(x) + A(x, a) − (1/n) Σ_i A(x, u_i), u_i ~ π(·|x), n = ``sdn_samples``,
and a Gaussian whose mean is tanh-bounded to the rescaled action box (``bound_mean``).

Each iteration collects one on-policy segment of ``num_steps`` per env, updates on it, then on
n ~ Poisson(``replay_ratio``) batches of ``num_envs`` replayed segments (once the buffer holds
``replay_start`` steps).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data.rollout import collect_segment as rollout_segment
from policylab.data.segment_replay import SegmentReplay
from policylab.envs.spaces import obs_dim
from policylab.nn.heads import POLICY_OUT_GAIN, Categorical, DiagGaussian
from policylab.nn.mlp import ACTIVATIONS, init_linear, mlp
from policylab.nn.qnets import polyak
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    total_timesteps: int = 150_000
    """Environment steps to train for, summed over all environment copies. CartPole-v1 seeds
    0–4 all end at 500 after 150k; after 200k seed 4 had solved at 62k and fallen to 256.9."""
    learning_rate: float = 3e-4
    """Adam step size (baselines: RMSprop 7e-4; 3e-4 with Adam is steadier on CartPole),
    annealed linearly to 0 when anneal_lr."""
    anneal_lr: bool = False
    """Anneal the step size linearly to 0 over total_timesteps (baselines' ``lr_schedule``
    'linear'). Off by default: annealed, CartPole seed 2 ended at 232.8 after 200k steps."""
    num_envs: int = 4
    """Parallel environment copies (also the segments per replayed batch)."""
    num_steps: int = 20
    """Segment length T: steps per copy per on-policy update (baselines: 20)."""
    gamma: float = 0.99
    """Discount factor γ."""
    buffer_size: int = 50_000
    """Replay capacity in env steps (stored as whole segments of num_steps)."""
    replay_ratio: float = 4.0
    """Mean of the Poisson number of replay updates after each on-policy one."""
    replay_start: int = 1_000
    """Env steps stored before replay updates begin."""
    c: float = 10.0
    """Truncation threshold c of the importance weights in the policy gradient."""
    q_coef: float = 0.5
    """Weight of the critic loss."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient c_ent (inside ĝ)."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    trust_region: bool = True
    """Project ĝ onto the efficient trust region of the average policy."""
    alpha: float = 0.99
    """Decay α of the average policy network, θ_avg ← α θ_avg + (1 − α) θ."""
    delta: float = 1.0
    """Trust-region bound δ on kᵀz."""
    sdn_samples: int = 5
    """Samples u_i ~ π of the stochastic dueling network (Box actions)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor and critic MLPs."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = -0.5
    """Initial log σ of the Gaussian policy (Box actions)."""
    bound_mean: bool = True
    """Box: squash the Gaussian's mean with tanh into the (rescaled) action box [−1, 1], as
    chainerrl's continuous ACER does (``bound_mean=True``). Unbounded, the mean drifts past the
    bounds where the env clips and the critic extrapolates (Pendulum: |μ| ≈ 5 after 15k steps)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before learning (chainerrl's gym ACER uses 0.01)."""
    log_interval: int = 1_000
    """Env steps per logged iteration (checkpoints land on these boundaries)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "num_steps", "buffer_size", "c",
                 "max_grad_norm", "delta", "sdn_samples", "reward_scale", "log_interval")
        non_negative(self, "replay_ratio", "replay_start", "q_coef", "ent_coef")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "alpha", 0.0, 1.0)
        one_of(self, "activation", ACTIVATIONS)


# ----------------------------------------------------------------------------- networks
class ACERNet(nn.Module):
    """Actor f(·|φ_θ(x)) and critic. Discrete: Q(x, ·) over n actions, V = Σ_a π Q. Box:
    V(x) and A(x, a) heads (the stochastic dueling network), a state-independent log σ, the
    mean tanh-bounded to the action box when ``bound_mean``.

    Shapes: obs (B, obs_dim); Discrete actions (B,) long, Box (B, d).
    """

    def __init__(self, o_dim: int, action_space: gym.Space, hidden: tuple[int, ...],
                 activation: str, log_std_init: float, bound_mean: bool = False) -> None:
        super().__init__()
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        self.bound_mean = bool(bound_mean) and not self.discrete
        if self.discrete:
            n = int(action_space.n)
            self.pi = mlp(o_dim, hidden, n, activation, out_gain=POLICY_OUT_GAIN)
            self.q = mlp(o_dim, hidden, n, activation, out_gain=1.0)
        else:
            d = int(np.prod(action_space.shape))
            self.pi = mlp(o_dim, hidden, d, activation, out_gain=POLICY_OUT_GAIN)
            self.log_std = nn.Parameter(torch.full((d,), float(log_std_init)))
            self.v = mlp(o_dim, hidden, 1, activation, out_gain=1.0)
            self.adv = mlp(o_dim + d, hidden, 1, activation, out_gain=1.0)
            init_linear(self.adv[-1], 1.0)

    def mean_or_logits(self, obs: Tensor) -> Tensor:
        """Logits (B, n), or the Gaussian's mean (B, d), tanh-bounded when ``bound_mean``."""
        out = self.pi(obs)
        return torch.tanh(out) if self.bound_mean else out

    def dist(self, obs: Tensor) -> Categorical | DiagGaussian:
        """π(·|x) of a batch."""
        out = self.mean_or_logits(obs)
        return Categorical(out) if self.discrete else DiagGaussian(out, self.log_std)

    def stats(self, obs: Tensor) -> Tensor:
        """φ_θ(x): probabilities (B, n), or mean and log σ concatenated (B, 2d)."""
        out = self.mean_or_logits(obs)
        if self.discrete:
            return torch.softmax(out, dim=-1)
        return torch.cat([out, self.log_std.expand_as(out)], dim=-1)

    def advantage(self, obs: Tensor, act: Tensor) -> Tensor:
        """A(x, a) (Box), (B,); ``act`` may carry an extra sample axis first: (K, B, d)."""
        x = obs.expand(*act.shape[:-1], obs.shape[-1]) if act.dim() > obs.dim() else obs
        return self.adv(torch.cat([x, act], dim=-1)).squeeze(-1)

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = True) -> Tensor:
        d = self.dist(obs)
        return d.mode() if deterministic else d.sample()


def dist_from_stats(phi: Tensor, discrete: bool) -> Categorical | DiagGaussian:
    """f(·|φ) from statistics φ (see :meth:`ACERNet.stats`)."""
    if discrete:
        return Categorical(phi.clamp_min(1e-8).log(), normalized=True)
    d = phi.shape[-1] // 2
    return DiagGaussian(phi[..., :d], phi[..., d:])


# ----------------------------------------------------------------------------- losses
def q_retrace(rew: Tensor, terminated: Tensor, done: Tensor, trace: Tensor, q_a: Tensor,
              v: Tensor, v_next: Tensor, gamma: float) -> Tensor:
    """Q^ret(x_t, a_t) by the backward recursion above. Constants (no gradient).

    Shapes: all (T, N). ``trace`` c_t (min(1, ρ_t) or min(1, ρ_t^{1/d})); ``q_a`` Q(x_t, a_t);
    ``v`` V(x_t); ``v_next`` V of the true next state s_{t+1} (the final observation where an
    episode ended); ``done`` = terminated or truncated.
    """
    T = rew.shape[0]
    out = torch.empty_like(rew)
    carry = v_next[-1]  # what follows the last step: V(x_T)
    for t in range(T - 1, -1, -1):
        # at an episode end bootstrap from the true next state, no trace across the boundary
        nxt = torch.where(done[t] > 0, (1.0 - terminated[t]) * v_next[t], carry)
        out[t] = rew[t] + gamma * nxt
        # Q^ret for step t − 1:  c_t (Q^ret_t − Q_t) + V_t
        carry = trace[t] * (out[t] - q_a[t]) + v[t]
    return out


def trust_region_step(g: Tensor, k: Tensor, delta: float) -> Tensor:
    """z* = g − max(0, (kᵀg − δ)/‖k‖²) k, per row: the closest z to g with kᵀz ≤ δ.

    Shapes: g, k (B, m) → (B, m)."""
    kg = (k * g).sum(-1, keepdim=True)
    kk = (k * k).sum(-1, keepdim=True).clamp_min(1e-12)
    return g - ((kg - delta) / kk).clamp_min(0.0) * k


def policy_objective(phi: Tensor, discrete: bool, act: Tensor, rho_a: Tensor, adv_ret: Tensor,
                     c: float, ent_coef: float, *, rho_all: Tensor | None = None,
                     pi_all: Tensor | None = None, adv_all: Tensor | None = None,
                     act_prime: Tensor | None = None, rho_prime: Tensor | None = None,
                     adv_prime: Tensor | None = None) -> Tensor:
    """Per-step objective whose gradient w.r.t. φ is ĝ (to maximise), (B,).

    Discrete: ``rho_all``, ``pi_all``, ``adv_all`` (B, n) are ρ(a), π(a) and Q(x, a) − V(x) for
    every action (exact bias-correction sum). Box: ``act_prime`` a' ~ π, ``rho_prime`` ρ(a'),
    ``adv_prime`` Q̃(x, a') − V(x). All weights are constants; gradients reach only φ.
    """
    f = dist_from_stats(phi, discrete)
    logf_a = f.log_prob(act)
    # truncated importance weight:  min(c, ρ_t) log f(a_t) [Q^ret − V]
    obj = rho_a.clamp(max=c) * logf_a * adv_ret
    if discrete:
        assert rho_all is not None and pi_all is not None and adv_all is not None
        # bias correction, exact:  Σ_a π(a) [1 − c/ρ(a)]_+ log f(a) (Q(a) − V)
        w = (1.0 - c / rho_all.clamp_min(1e-8)).clamp_min(0.0) * pi_all * adv_all
        obj = obj + (w * f.logits).sum(-1)
    else:
        assert act_prime is not None and rho_prime is not None and adv_prime is not None
        w = (1.0 - c / rho_prime.clamp_min(1e-8)).clamp_min(0.0) * adv_prime
        obj = obj + w * f.log_prob(act_prime)
    return obj + ent_coef * f.entropy()


# ----------------------------------------------------------------------------- replay
class Segments(NamedTuple):
    """A batch of segments. Shapes: obs, next_obs (T, N, obs_dim); act (T, N[, d]); rew,
    terminated, truncated (T, N); mu (T, N, n) behaviour probabilities or (T, N, 2d) its mean
    and log σ."""

    obs: Tensor
    act: Tensor
    rew: Tensor
    terminated: Tensor
    truncated: Tensor
    next_obs: Tensor
    mu: Tensor


# ----------------------------------------------------------------------------- update
STATS = ("pi_loss", "q_loss", "entropy", "rho_mean", "kl_avg", "tr_active")


def acer_loss(cfg: Config, net: ACERNet, avg: ACERNet, seg: Segments) -> tuple[Tensor, Tensor]:
    """The ACER loss of a batch of segments (on-policy or replayed); returns (loss, STATS)."""
    T, N = seg.rew.shape
    B = T * N
    obs = seg.obs.reshape(B, -1)
    act = seg.act.reshape(B, *seg.act.shape[2:])
    done = torch.maximum(seg.terminated, seg.truncated)
    rew = seg.rew * cfg.reward_scale
    phi_theta = net.stats(obs)  # (B, m) attached to θ
    phi = phi_theta.detach().requires_grad_(True)  # the leaf ĝ is taken w.r.t.
    mu = seg.mu.reshape(B, -1)
    f = dist_from_stats(phi.detach(), net.discrete)
    f_mu = dist_from_stats(mu, net.discrete)
    rho_a = torch.exp(f.log_prob(act) - f_mu.log_prob(act))  # (B,)
    if net.discrete:
        q_all = net.q(obs)  # (B, n)
        pi_all = f.probs
        v = (pi_all * q_all).sum(-1).detach()
        q_a = q_all.gather(-1, act.long()[:, None]).squeeze(-1)
        with torch.no_grad():
            nxt = net.q(seg.next_obs.reshape(B, -1))
            v_next = (net.dist(seg.next_obs.reshape(B, -1)).probs * nxt).sum(-1)
        trace = rho_a.clamp(max=1.0)
        q_ret = q_retrace(rew, seg.terminated, done, trace.view(T, N),
                          q_a.detach().view(T, N), v.view(T, N), v_next.view(T, N),
                          cfg.gamma).reshape(B)
        q_loss = 0.5 * (q_ret - q_a).pow(2).mean()
        obj = policy_objective(phi, True, act, rho_a, q_ret - v, cfg.c, cfg.ent_coef,
                               rho_all=pi_all / mu.clamp_min(1e-8), pi_all=pi_all,
                               adv_all=(q_all - v[:, None]).detach())
    else:
        d = act.shape[-1]
        n = cfg.sdn_samples
        u = f.sample()[None] if n == 1 else torch.stack([f.sample() for _ in range(n)])
        v_x = net.v(obs).squeeze(-1)  # (B,)
        a_mean = net.advantage(obs, u).mean(0)  # (1/n) Σ_i A(x, u_i)
        q_tilde = v_x + net.advantage(obs, act) - a_mean  # Q̃(x_t, a_t)
        with torch.no_grad():
            v_next = net.v(seg.next_obs.reshape(B, -1)).squeeze(-1)
        trace = rho_a.pow(1.0 / d).clamp(max=1.0)
        q_ret = q_retrace(rew, seg.terminated, done, trace.view(T, N),
                          q_tilde.detach().view(T, N), v_x.detach().view(T, N),
                          v_next.view(T, N), cfg.gamma).reshape(B)
        v_target = rho_a.clamp(max=1.0) * (q_ret - q_tilde.detach()) + v_x.detach()
        q_loss = 0.5 * (q_ret - q_tilde).pow(2).mean() + 0.5 * (v_target - v_x).pow(2).mean()
        a_prime = f.sample()
        with torch.no_grad():
            adv_prime = net.advantage(obs, a_prime) - a_mean
        rho_prime = torch.exp(f.log_prob(a_prime) - f_mu.log_prob(a_prime))
        obj = policy_objective(phi, False, act, rho_a, q_ret - v_x.detach(), cfg.c,
                               cfg.ent_coef, act_prime=a_prime, rho_prime=rho_prime,
                               adv_prime=adv_prime.detach())
    g = torch.autograd.grad(obj.sum(), phi)[0]  # ĝ per step, (B, m)
    with torch.no_grad():
        phi_avg = avg.stats(obs)
    kl = dist_from_stats(phi_avg, net.discrete).kl(dist_from_stats(phi, net.discrete))
    if cfg.trust_region:
        k = torch.autograd.grad(kl.sum(), phi)[0]  # ∇_φ KL(f_avg ‖ f_φ)
        z = trust_region_step(g, k, cfg.delta)
        active = ((k * g).sum(-1) > cfg.delta).float().mean()
    else:
        z, active = g, torch.zeros(())
    pi_loss = -(z.detach() * phi_theta).sum(-1).mean()  # ∂/∂θ = −E[z*ᵀ ∂φ/∂θ]
    loss = pi_loss + cfg.q_coef * q_loss
    stats = torch.stack([pi_loss.detach(), q_loss.detach(), f.entropy().mean(),
                         rho_a.mean(), kl.detach().mean(), active])
    return loss, stats


def update(cfg: Config, net: ACERNet, avg: ACERNet, opt: torch.optim.Optimizer,
           seg: Segments) -> Tensor:
    """One gradient step on a batch of segments, then the average-network update."""
    loss, stats = acer_loss(cfg, net, avg, seg)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
    opt.step()
    polyak(avg, net, 1.0 - cfg.alpha)  # θ_avg ← α θ_avg + (1 − α) θ
    return stats


def collect_segment(run: Run, net: ACERNet, obs: np.ndarray, T: int
                    ) -> tuple[Segments, np.ndarray]:
    """T steps of every env copy acting with π, recording μ = π's statistics per step."""
    def act(x: Tensor) -> tuple[Tensor, Tensor]:
        phi = net.stats(x)
        return dist_from_stats(phi, net.discrete).sample(), phi

    s, obs = rollout_segment(run.env, obs, T, act)
    assert s.extra is not None
    return Segments(s.obs, s.act, s.rew, s.terminated, s.truncated, s.final_obs, s.extra), obs


def build_policy(cfg: Config, observation_space, action_space) -> ACERNet:
    return ACERNet(obs_dim(observation_space), action_space, tuple(cfg.hidden),
                   cfg.activation, cfg.log_std_init, cfg.bound_mean)


def train(cfg: Config, run: Run) -> ACERNet:
    net = build_policy(cfg, run.observation_space, run.action_space)
    avg = build_policy(cfg, run.observation_space, run.action_space)
    avg.load_state_dict(net.state_dict())
    avg.requires_grad_(False)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
    N, T = run.num_envs, cfg.num_steps
    space = run.action_space
    o_dim, f32 = obs_dim(run.observation_space), np.float32
    if net.discrete:
        act_field, mu_dim = ((), np.int64), int(space.n)
    else:
        act_field, mu_dim = (tuple(space.shape), f32), 2 * int(np.prod(space.shape))
    replay = SegmentReplay(max(N, cfg.buffer_size // T), T, {
        "obs": ((o_dim,), f32), "act": act_field, "rew": ((), f32), "terminated": ((), f32),
        "truncated": ((), f32), "next_obs": ((o_dim,), f32), "mu": ((mu_dim,), f32)})
    run.track(policy=net, average=avg, optimizer=opt, replay=replay)
    rng = run.np_rng
    obs = run.env.reset()
    while not run.done:
        total, n = torch.zeros(len(STATS)), 0
        start = run.timesteps
        while run.timesteps - start < cfg.log_interval and not run.done:
            if cfg.anneal_lr:
                for group in opt.param_groups:
                    group["lr"] = cfg.learning_rate * (1.0 - run.progress)
            seg, obs = collect_segment(run, net, obs, T)
            replay.add(seg)
            total += update(cfg, net, avg, opt, seg)
            n += 1
            if len(replay) >= cfg.replay_start:
                for _ in range(int(rng.poisson(cfg.replay_ratio))):
                    seg = Segments(**replay.sample(N, rng))
                    total += update(cfg, net, avg, opt, seg)
                    n += 1
        run.log(**dict(zip(STATS, (total / max(n, 1)).tolist())), updates=n,
                replay_size=len(replay))
    return net


register("acer", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Wang et al. 2017",
         summary="off-policy actor-critic: Retrace, truncated IS with bias correction, "
                 "efficient trust region")
