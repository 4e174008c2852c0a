"""PCL — path consistency learning (Nachum et al. 2017a, arXiv:1702.08892, NIPS) and Trust-PCL
(Nachum et al. 2017b, arXiv:1707.01891, ICLR 2018): "a unified view of policy gradients and
Q-learning" and "off-policy TRPO" (seed 001, slide 40).

The entropy-regularised objective E[Σ_i γ^i (r_i − τ log π(a_i|s_i) − λ log(π/π̃)(a_i|s_i))]
(λ = 0: PCL; π̃ a lagged prior policy: Trust-PCL) has, for deterministic dynamics, an optimum
V*, π* that satisfies on **every** sub-path s_{i:i+d}, whatever policy produced it:

    C(s_{i:i+d}) = −V(s_i) + γ^d V(s_{i+d})
                   + Σ_{j<d} γ^j [r_{i+j} − (τ + λ) log π_θ(a_{i+j}|s_{i+j})
                                  + λ log π̃(a_{i+j}|s_{i+j})]
                 = 0

(``policylab.tabular.soft_value_iteration`` solves for V*, π*). Both networks minimise ½ C²
over windows of ``rollout`` = d steps from on-policy segments and from replay; the gradients
used are those of pcl_rl's objective.py (the policy's divided by τ + λ, as chainerrl does):

    Δθ ∝ C Σ_j γ^j ∇_θ log π_θ(a_{i+j}|s_{i+j}),    Δφ ∝ C (∇_φ V(s_i) − γ^d ∇_φ V(s_{i+d}))

A window stops at an episode end (terminated: V = 0 after it; truncated: V of the true final
state) and at the segment's end (bootstrap from V of the next state), so near ends d shrinks.

Trust-PCL: the prior θ̃ ← α θ̃ + (1 − α) θ after every update (α = ``prior_lag``), and λ is
set from a KL budget ε: with the last 20 episode returns R_k, bisect λ ∈ [0, 1000] so that
KL(p_λ ‖ uniform) = ε · (mean episode length), p_λ ∝ exp(R/λ), then λ ← 0.99 λ + 0.01 λ_new
(controller.py ``find_best_eps_lambda``).

Replay holds segments of ``num_steps`` steps of one env copy with a priority — the collection
step (``prioritize_by="step"``, recency) or the segment's reward (``"rewards"``) — sampled
with p ∝ exp(α (priority − max priority)). (The reference compares the flag with ``'reward'``
while it only accepts ``'rewards'`` or ``'step'``, so it always prioritises by recency; here
both settings do what they say.) Discrete and Box actions (``bound_mean``: the Gaussian's
mean through tanh into the rescaled action box).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data.rollout import collect_segment as rollout_segment
from policylab.data.segment_replay import SegmentReplay
from policylab.envs.spaces import obs_dim
from policylab.nn import ActorCritic
from policylab.nn.bounded import BoundedActorCritic
from policylab.nn.mlp import ACTIVATIONS
from policylab.nn.qnets import polyak
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    total_timesteps: int = 200_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 1e-3
    """Adam step size (annealed linearly to 0 when anneal_lr)."""
    anneal_lr: bool = False
    """Anneal the step size linearly to 0 over total_timesteps."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_steps: int = 20
    """Segment length collected per copy per on-policy update."""
    rollout: int = 10
    """Path length d of the consistency windows."""
    gamma: float = 0.99
    """Discount factor γ."""
    tau: float = 0.01
    """Entropy temperature τ."""
    critic_weight: float = 1.0
    """Weight of the value loss."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before learning (chainerrl uses 0.01 on CartPole)."""
    clip_norm: float = 5.0
    """Global gradient-norm clip."""
    clip_adv: float | None = None
    """Clip C to [−clip_adv, clip_adv] in the gradients (None: no clipping)."""
    buffer_size: int = 50_000
    """Replay capacity in env steps."""
    replay_batch: int = 8
    """Segments per replayed batch."""
    replay_updates: int = 1
    """Replay updates after each on-policy update."""
    replay_start: int = 1_000
    """Env steps stored before replay updates begin."""
    replay_alpha: float = 0.001
    """α of the priority softmax p ∝ exp(α (priority − max)) (0: uniform)."""
    prioritize_by: str = "step"
    """Priority of a segment: 'step' (when it was collected) or 'rewards' (its reward sum)."""
    trust_region: bool = False
    """Trust-PCL: add the relative entropy λ log(π/π̃) to a lagged prior π̃."""
    prior_lag: float = 0.99
    """α of the prior policy, θ̃ ← α θ̃ + (1 − α) θ (Trust-PCL)."""
    max_divergence: float = 0.01
    """KL budget ε per step of episode (Trust-PCL's λ search)."""
    lam: float = 0.0
    """Initial / fixed λ (adapted from max_divergence when update_lambda)."""
    update_lambda: bool = True
    """Adapt λ to the KL budget (Trust-PCL)."""
    use_target_values: bool = False
    """Bootstrap V(s_{i+d}) from the lagged copy of the critic."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy and value MLPs."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = -0.5
    """Initial log σ of the Gaussian policy (Box actions)."""
    bound_mean: bool = False
    """Box: squash the Gaussian's mean with tanh into the (rescaled) action box [−1, 1].
    Unbounded, τ = 0 leaves nothing to hold the mean where the env clips (Pendulum: |μ| ≈ 8
    after 28k steps, a saturated policy)."""
    log_interval: int = 1_000
    """Env steps per logged iteration (checkpoints land on these boundaries)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "num_steps", "rollout", "clip_norm",
                 "buffer_size", "replay_batch", "reward_scale", "log_interval")
        non_negative(self, "tau", "critic_weight", "replay_updates", "replay_start",
                     "replay_alpha", "max_divergence", "lam")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "prior_lag", 0.0, 1.0)
        one_of(self, "prioritize_by", ("step", "rewards"))
        one_of(self, "activation", ACTIVATIONS)
        if self.clip_adv is not None:
            positive(self, "clip_adv")


@dataclass
class TrustConfig(Config):
    """Trust-PCL: PCL plus the relative entropy to a lagged prior, λ from a KL budget."""

    tau: float = 0.0
    """Entropy temperature τ (the Trust-PCL MuJoCo command uses 0: only λ regularises)."""
    max_divergence: float = 0.05
    """KL budget ε per step of episode (the reference sweeps 0.0005–0.002 on MuJoCo; 0.05
    learns CartPole fastest of the values tried)."""
    trust_region: bool = True
    """Trust-PCL: add the relative entropy λ log(π/π̃) to a lagged prior π̃."""
    use_target_values: bool = True
    """Bootstrap V(s_{i+d}) from the lagged copy of the critic."""
    anneal_lr: bool = True
    """Anneal the step size linearly to 0 (constant, CartPole seed 1 ended at 367.7 after
    200k steps; annealed, seeds 0–4 end at ≥ 493)."""


# ----------------------------------------------------------------------------- losses
def window_masks(done: Tensor, d: int) -> Tensor:
    """M[j, i] = 1 when step i + j belongs to the window starting at i: inside the segment and
    no episode ended at steps i..i+j−1. Shapes: done (T, N) → (d, T, N)."""
    T = done.shape[0]
    out = torch.zeros(d, *done.shape, dtype=done.dtype)
    alive = torch.ones_like(done)
    for j in range(d):
        if j > 0:
            # step i + j is inside if step i + j − 1 was and did not end the episode
            prev_done = torch.ones_like(done)
            prev_done[: T - j] = done[j - 1: T - 1]
            alive = alive * (1.0 - prev_done)
        inside = torch.zeros_like(done)
        inside[: T - j] = 1.0
        out[j] = alive * inside
    return out


def shift(x: Tensor, j: int) -> Tensor:
    """x_{i+j} aligned at i (zeros past the end). Shapes: (T, N, ...) → same."""
    out = torch.zeros_like(x)
    if j < x.shape[0]:
        out[: x.shape[0] - j] = x[j:]
    return out


def discounted_window_sum(x: Tensor, masks: Tensor, gamma: float) -> Tensor:
    """Σ_{j<d} γ^j M[j, i] x_{i+j}. Shapes: x (T, N), masks (d, T, N) → (T, N)."""
    return sum(gamma ** j * masks[j] * shift(x, j) for j in range(masks.shape[0]))


def path_consistency(rew: Tensor, logp: Tensor, logp_prior: Tensor, v: Tensor, v_next: Tensor,
                     terminated: Tensor, truncated: Tensor, gamma: float, tau: float,
                     lam: float, d: int) -> Tensor:
    """C(s_{i:i+k}) for every start i, k ≤ d the window length (see the module docstring).

    Shapes: all (T, N): ``v`` V(s_i), ``v_next`` V of the true next state s_{i+1} of each step
    (the final observation where an episode ended). Returns (T, N).
    """
    done = torch.maximum(terminated, truncated)
    M = window_masks(done, d)
    k = M.sum(0).long()  # window lengths, ≥ 1
    x = rew - (tau + lam) * logp + lam * logp_prior
    path = discounted_window_sum(x, M, gamma)
    # bootstrap after the window's last step t = i + k − 1: (1 − terminated_t) V(s_{t+1})
    last = torch.arange(rew.shape[0])[:, None] + k - 1  # (T, N)
    boot = ((1.0 - terminated) * v_next).gather(0, last)
    return -v + gamma ** k.to(rew.dtype) * boot + path


def pcl_losses(C: Tensor, logp: Tensor, v: Tensor, v_boot_term: Tensor, masks: Tensor,
               gamma: float, clip_adv: float | None) -> tuple[Tensor, Tensor]:
    """(policy loss −E[C Σ_j γ^j log π(a_{i+j})], value loss ½ E[C_V²]).

    ``C`` is the consistency with every term attached to the graph; the policy loss holds C
    constant (pcl_rl's gradient divided by τ + λ); ``v_boot_term`` = γ^k (1 − terminated) V of
    the bootstrap state (attached unless target values are used). Shapes: (T, N).
    """
    adv = C.detach()
    if clip_adv is not None:
        adv = adv.clamp(-clip_adv, clip_adv)
    pi_loss = -(adv * discounted_window_sum(logp, masks, gamma)).mean()
    # ½ C² with only the value terms carrying gradient (C_V has C's value)
    c_v = C.detach() - (-v.detach() + v_boot_term.detach()) + (-v + v_boot_term)
    v_loss = 0.5 * c_v.pow(2).mean()
    return pi_loss, v_loss


# ----------------------------------------------------------------------------- λ search
def kl_to_uniform(returns: np.ndarray, lam: float) -> float:
    """KL(p_λ ‖ uniform), p_λ ∝ exp(R/λ): E_p[R/λ] − log mean exp(R/λ) (λ = 0: log n)."""
    R = np.asarray(returns, dtype=np.float64)
    if lam <= 0.0:
        return math.log(len(R)) if np.ptp(R) > 0 else 0.0
    z = R / lam
    z = z - z.max()
    p = np.exp(z) / np.exp(z).sum()
    return float((p * z).sum() - np.log(np.exp(z).mean()))


def find_lambda(returns: np.ndarray, lengths: np.ndarray, max_divergence: float,
                iters: int = 30, hi: float = 1000.0) -> float:
    """λ ∈ [0, hi] with KL(p_λ ‖ uniform) = ε · mean length, by bisection (KL falls as λ
    grows). Identical returns give KL = 0 for every λ, hence λ = 0; fewer than 2 episodes
    give hi / 2 (the reference's midpoint)."""
    if len(returns) < 2:
        return hi / 2
    target = max_divergence * float(np.mean(lengths))
    lo, up = 0.0, hi
    for _ in range(iters):
        mid = 0.5 * (lo + up)
        if kl_to_uniform(returns, mid) > target:
            lo = mid  # too concentrated: raise λ
        else:
            up = mid
    return up


class LambdaState:
    """λ and the recent episodes it is fitted to (checkpointed with the run).

    Episode returns are summed from the rewards the loss sees (after ``normalize_reward`` and
    ``reward_scale``), so λ is on the scale of the consistency it weighs.
    """

    def __init__(self, lam: float, num_envs: int, keep: int = 20) -> None:
        self.lam, self.keep = float(lam), keep
        self.returns: list[float] = []
        self.lengths: list[float] = []
        self.running = [0.0] * num_envs  # the unfinished episode of each copy
        self.running_len = [0] * num_envs
        self.started = False

    def add(self, returns: np.ndarray, lengths: np.ndarray) -> None:
        self.returns = (self.returns + list(map(float, returns)))[-self.keep:]
        self.lengths = (self.lengths + list(map(float, lengths)))[-self.keep:]

    def observe(self, rew: np.ndarray, done: np.ndarray) -> None:
        """Accumulate a segment's rewards (T, N) and keep the episodes that ended."""
        for t in range(rew.shape[0]):
            for i in range(rew.shape[1]):
                self.running[i] += float(rew[t, i])
                self.running_len[i] += 1
                if done[t, i]:
                    self.add([self.running[i]], [self.running_len[i]])
                    self.running[i], self.running_len[i] = 0.0, 0

    def update(self, max_divergence: float) -> None:
        """λ ← 0.99 λ + 0.01 λ_new (the first estimate is taken as is)."""
        if len(self.returns) < 2:
            return
        new = find_lambda(np.array(self.returns), np.array(self.lengths), max_divergence)
        self.lam = new if not self.started else 0.99 * self.lam + 0.01 * new
        self.started = True

    def state_dict(self) -> dict[str, Any]:
        return {"lam": self.lam, "returns": self.returns, "lengths": self.lengths,
                "running": self.running, "running_len": self.running_len,
                "started": self.started}

    def load_state_dict(self, st: dict[str, Any]) -> None:
        self.lam, self.started = float(st["lam"]), bool(st["started"])
        self.returns, self.lengths = list(st["returns"]), list(st["lengths"])
        self.running = [float(x) for x in st["running"]]
        self.running_len = [int(x) for x in st["running_len"]]


# ----------------------------------------------------------------------------- update
class Segment(NamedTuple):
    """Shapes: obs, next_obs (T, N, obs_dim); act (T, N[, d]); rew, terminated, truncated
    (T, N) float32."""

    obs: Tensor
    act: Tensor
    rew: Tensor
    terminated: Tensor
    truncated: Tensor
    next_obs: Tensor


STATS = ("pi_loss", "v_loss", "consistency_abs", "entropy", "kl_prior")


def pcl_loss(cfg: Config, policy: ActorCritic, prior: ActorCritic, seg: Segment,
             lam: float) -> tuple[Tensor, Tensor]:
    """Policy + critic_weight · value loss of one batch of segments; returns (loss, STATS)."""
    T, N = seg.rew.shape
    B = T * N
    obs = seg.obs.reshape(B, -1)
    act = seg.act.reshape(B, *seg.act.shape[2:])
    dist = policy.dist(obs)
    logp = dist.log_prob(act).view(T, N)
    v = policy.value(obs).view(T, N)
    with torch.no_grad():
        prior_dist = prior.dist(obs)
        logp_prior = prior_dist.log_prob(act).view(T, N) if cfg.trust_region else (
            torch.zeros_like(logp))
    critic = prior if cfg.use_target_values else policy
    v_next = critic.value(seg.next_obs.reshape(B, -1)).view(T, N)
    if cfg.use_target_values:
        v_next = v_next.detach()
    rew = seg.rew * cfg.reward_scale
    lam_eff = lam if cfg.trust_region else 0.0
    C = path_consistency(rew, logp, logp_prior, v, v_next, seg.terminated, seg.truncated,
                         cfg.gamma, cfg.tau, lam_eff, cfg.rollout)
    done = torch.maximum(seg.terminated, seg.truncated)
    M = window_masks(done, cfg.rollout)
    k = M.sum(0).long()
    last = torch.arange(T)[:, None] + k - 1
    v_boot_term = cfg.gamma ** k.to(rew.dtype) * ((1.0 - seg.terminated) * v_next).gather(0,
                                                                                        last)
    pi_loss, v_loss = pcl_losses(C, logp, v, v_boot_term, M, cfg.gamma, cfg.clip_adv)
    loss = pi_loss + cfg.critic_weight * v_loss
    with torch.no_grad():
        kl = prior_dist.kl(dist).mean()
    stats = torch.stack([pi_loss.detach(), v_loss.detach(), C.detach().abs().mean(),
                         dist.entropy().mean().detach(), kl])
    return loss, stats


def update(cfg: Config, policy: ActorCritic, prior: ActorCritic, opt: torch.optim.Optimizer,
           seg: Segment, lam: float) -> Tensor:
    """One Adam step on a batch of segments, then the prior's lag step."""
    loss, stats = pcl_loss(cfg, policy, prior, seg, lam)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.clip_norm)
    opt.step()
    polyak(prior, policy, 1.0 - cfg.prior_lag)  # θ̃ ← α θ̃ + (1 − α) θ
    return stats


def collect_segment(run: Run, policy: ActorCritic, obs: np.ndarray, T: int
                    ) -> tuple[Segment, np.ndarray]:
    """T steps of every copy with π; returns the segment and the next obs."""
    s, obs = rollout_segment(run.env, obs, T, lambda x: (policy.act_logp(x)[0], None))
    return Segment(s.obs, s.act, s.rew, s.terminated, s.truncated, s.final_obs), obs


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    box = isinstance(action_space, gym.spaces.Box)
    cls = BoundedActorCritic if cfg.bound_mean and box else ActorCritic
    return cls(observation_space, action_space, hidden=cfg.hidden, activation=cfg.activation,
               log_std_init=cfg.log_std_init)


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    prior = copy.deepcopy(policy)
    prior.requires_grad_(False)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    N, T = run.num_envs, cfg.num_steps
    o_dim, f32 = obs_dim(run.observation_space), np.float32
    space = run.action_space
    act_field = ((), np.int64) if policy.discrete else (tuple(space.shape), f32)
    replay = SegmentReplay(max(N, cfg.buffer_size // T), T, {
        "obs": ((o_dim,), f32), "act": act_field, "rew": ((), f32), "terminated": ((), f32),
        "truncated": ((), f32), "next_obs": ((o_dim,), f32)})
    lam = LambdaState(cfg.lam, N)
    run.track(policy=policy, prior=prior, optimizer=opt, replay=replay, lam_state=lam)
    rng = run.np_rng
    obs = run.env.reset()
    while not run.done:
        total, n = torch.zeros(len(STATS)), 0
        start = run.timesteps
        while run.timesteps - start < cfg.log_interval and not run.done:
            if cfg.anneal_lr:
                for group in opt.param_groups:
                    group["lr"] = cfg.learning_rate * (1.0 - run.progress)
            seg, obs = collect_segment(run, policy, obs, T)
            prio = (seg.rew.sum(0).numpy().astype(np.float64) if cfg.prioritize_by == "rewards"
                    else np.full(N, float(run.timesteps)))
            replay.add(seg, prio)
            lam.observe((seg.rew * cfg.reward_scale).numpy(),
                        torch.maximum(seg.terminated, seg.truncated).numpy())
            if cfg.trust_region and cfg.update_lambda:
                lam.update(cfg.max_divergence)
            total += update(cfg, policy, prior, opt, seg, lam.lam)
            n += 1
            if len(replay) >= cfg.replay_start:
                for _ in range(cfg.replay_updates):
                    batch = Segment(**replay.sample(cfg.replay_batch, rng, cfg.replay_alpha))
                    total += update(cfg, policy, prior, opt, batch, lam.lam)
                    n += 1
        run.log(**dict(zip(STATS, (total / max(n, 1)).tolist())), lam=lam.lam,
                replay_size=len(replay))
    return policy


register("pcl", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Nachum et al. 2017a",
         summary="path consistency learning: soft consistency of V and π on sub-paths, replay")
register("trust_pcl", TrustConfig, build_policy, train, action_spaces=("discrete", "box"),
         paper="Nachum et al. 2017b",
         summary="PCL with relative entropy to a lagged prior, λ from a KL budget")
