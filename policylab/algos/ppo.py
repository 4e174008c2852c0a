"""PPO — Proximal Policy Optimization (Schulman et al. 2017, arXiv:1707.06347).

Each iteration collects ``num_steps × num_envs`` transitions with the current policy π_old,
computes GAE(λ) advantages Â (Schulman et al. 2016), then takes ``update_epochs`` passes of
minibatch Adam steps on one of the paper's two surrogate objectives:

Clipped surrogate (§3), with r(θ) = π_θ(a|s) / π_old(a|s):

    L^CLIP(θ) = E[ min( r(θ) Â, clip(r(θ), 1 − ε, 1 + ε) Â ) ]

Adaptive KL penalty (§4): maximise E[ r(θ) Â ] − β KL[π_old ‖ π_θ]; after each iteration
β ← β·2 if KL > 1.5 d_targ, β ← β/2 if KL < d_targ / 1.5.

The loss minimised is  −L + c_v (V_θ(s) − V^targ)² − c_ent H[π_θ(·|s)]  (eq. 9).
Options: value clipping, target-KL early stop, linear learning-rate (and clip-range) annealing,
``baseline='linear'`` (rllab's linear time-feature baseline in place of the critic).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial

import torch

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, explained_variance
from policylab.data.baselines import RolloutLinearBaseline, collect_gae
from policylab.data.rollout import take_rows
from policylab.data.sequence import (
    RecurrentState,
    SequenceBatch,
    SequenceBuffer,
    collect_sequences_gae,
)
from policylab.envs import atari
from policylab.fast.ppo import choose_step
from policylab.nn import ActorCritic
from policylab.nn.cnn import CNNActorCritic, rollout_storage, use_cnn
from policylab.nn.qnets import adam_step
from policylab.nn.recurrent import (
    POLICY_KINDS,
    RECURRENT_KINDS,
    build_recurrent,
    check_recurrent_config,
    is_recurrent,
)
from policylab.registry import register
from policylab.run import Run


@dataclass
class Config(BaseConfig):
    """Defaults: RL-Zoo's tuned CartPole-v1 settings (8 × 32 steps, one 256-row minibatch, 20
    epochs, γ 0.98, λ 0.8, Adam 1e-3 and ε 0.2 both annealed to 0, 100k steps), which solve
    CartPole-v1 on seeds 0-4 (docs/defaults.md); continuous control wants longer rollouts
    (docs/algos/ppo.md)."""

    total_timesteps: int = 100_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 1e-3
    """Adam step size (annealed linearly to 0 when anneal_lr)."""
    anneal_lr: bool = True
    """Decay the learning rate linearly to 0 over training."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_workers: int = 0
    """Ray rollout workers sharing the num_envs copies (0: sample in this process)."""
    num_steps: int = 32
    """Steps per copy per iteration (rollout length T)."""
    gamma: float = 0.98
    """Discount factor γ."""
    gae_lambda: float = 0.8
    """GAE λ: 0 gives the one-step TD error, 1 the Monte-Carlo return."""
    baseline: str = "value"
    """V in the GAE advantages: 'value' (the critic, trained in the loss) or 'linear' (rllab's
    time-feature baseline, ridge-fitted on each batch's returns; no critic, no value loss)."""
    linear_reg: float = 1e-5
    """Initial ridge coefficient of the linear baseline (×10 while the solve is ill-posed)."""
    num_minibatches: int = 1
    """Minibatches per epoch; batch_size = num_envs·num_steps / num_minibatches."""
    update_epochs: int = 20
    """Passes over each rollout."""
    loss: str = "clip"
    """Surrogate: 'clip' (L^CLIP) or 'kl' (adaptive KL penalty)."""
    clip_eps: float = 0.2
    """Clip range ε of the probability ratio."""
    anneal_clip: bool = True
    """Decay clip_eps linearly to 0 over training (RL-Zoo style)."""
    kl_target: float = 0.01
    """d_targ of the adaptive KL penalty (loss='kl')."""
    kl_beta: float = 0.1
    """Initial KL coefficient β (loss='kl'); it adapts within a few iterations."""
    clip_vloss: bool = False
    """Clip the value update to ±clip_eps around the old value estimate."""
    norm_adv: bool = True
    """Standardize advantages within each minibatch."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient c_ent."""
    vf_coef: float = 0.5
    """Value-loss coefficient c_v."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    target_kl: float | None = None
    """Stop the epochs of an iteration early once the approximate KL exceeds this."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor and critic MLPs."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    policy: str = "mlp"
    """'mlp' (feed-forward, ``hidden``; for uint8 image observations the CNN of
    :mod:`policylab.nn.cnn`, one torso for actor and critic), 'cnn' (that CNN for any (C, H, W)
    Box), or 'gru' / 'lstm': one recurrent layer fed [obs, previous action], with its own
    recurrent critic; minibatches of whole env columns (docs/internals.md, "Recurrent
    policies")."""
    rnn_hidden: int = 32
    """Units of the recurrent layer (policy='gru'/'lstm'; rllab: 32)."""
    clip_reward: bool = True
    """Atari ids only: the learner sees sign(r) (episode returns stay the game's score)."""
    terminal_on_life_loss: bool = False
    """Atari ids only: a lost life ends the learner's episode, the game goes on (docs/envs.md)."""
    closed_form: bool = True
    """Eager steps with the hand-derived gradient of the loss
    (:func:`policylab.fast.ppo.ppo_loss_grad`) instead of autograd, for plain-MLP actor and
    critic; the same numbers to float rounding. On the CPU the whole step runs in NumPy
    (:func:`policylab.fast.ppo.make_numpy_step`)."""
    compile: bool = False
    """torch.compile the train step, 5 minibatch steps per call. Against the eager NumPy step
    only ~10% faster on a 64-64 network, for ~50 s of CPU to compile the first time and ~4 s
    from PyTorch's cache: it pays for runs of millions of steps or wider networks
    (docs/algos/ppo.md, "When compile=True pays")."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "num_steps", "num_minibatches",
                 "update_epochs", "clip_eps", "kl_target", "max_grad_norm")
        non_negative(self, "ent_coef", "vf_coef", "kl_beta")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "gae_lambda", 0.0, 1.0)
        one_of(self, "loss", ("clip", "kl"))
        check_recurrent_config(self, (*POLICY_KINDS, "cnn"))
        if self.compile and self.policy in RECURRENT_KINDS:
            from policylab.errors import ConfigError

            raise ConfigError(
                f"ppo option compile=True works with policy='mlp' only, not "
                f"policy={self.policy!r}; drop compile for a recurrent policy."
            )
        one_of(self, "baseline", ("value", "linear"))
        positive(self, "linear_reg")
        if self.target_kl is not None:
            positive(self, "target_kl")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            from policylab.errors import ConfigError

            raise ConfigError(
                f"ppo option num_minibatches={self.num_minibatches} must divide the batch "
                f"num_envs·num_steps={self.num_envs * self.num_steps}; pick a divisor."
            )


# ----------------------------------------------------------------------------- losses
def clipped_surrogate_loss(logp: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor,
                           clip_eps: float | torch.Tensor) -> torch.Tensor:
    """−L^CLIP = −E[min(r Â, clip(r, 1−ε, 1+ε) Â)], r = exp(logp − logp_old).  Shapes: (B,)."""
    ratio = torch.exp(logp - logp_old)
    return -torch.min(ratio * adv, torch.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv).mean()


def kl_penalty_loss(logp: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor,
                    kl: torch.Tensor, beta: float | torch.Tensor) -> torch.Tensor:
    """−(E[r Â] − β KL[π_old ‖ π_θ]).  Shapes: logp, logp_old, adv, kl: (B,)."""
    ratio = torch.exp(logp - logp_old)
    return -(ratio * adv).mean() + beta * kl.mean()


def value_loss(value: torch.Tensor, v_target: torch.Tensor, value_old: torch.Tensor | None = None,
               clip_eps: float | torch.Tensor | None = None) -> torch.Tensor:
    """½ E[(V − V^targ)²]; with clipping, the max of the clipped and unclipped errors."""
    err = (value - v_target) ** 2
    if clip_eps is not None and value_old is not None:
        v_clipped = value_old + torch.clamp(value - value_old, -clip_eps, clip_eps)
        err = torch.max(err, (v_clipped - v_target) ** 2)
    return 0.5 * err.mean()


def ppo_loss(policy: ActorCritic, obs: torch.Tensor, act: torch.Tensor, logp_old: torch.Tensor,
             adv: torch.Tensor, v_target: torch.Tensor, value_old: torch.Tensor,
             clip_eps: torch.Tensor, beta: torch.Tensor, idx: torch.Tensor, *, loss_kind: str,
             norm_adv: bool, clip_vloss: bool, vf_coef: float, ent_coef: float,
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """The minibatch ``idx`` of the flat rollout → (loss, stats).

    loss = pg_loss + c_v·v_loss − c_ent·entropy; stats = [pg_loss, v_loss, entropy, approx_kl,
    clip_frac]. A pure function of its inputs, so it can be compiled as one graph.
    """
    obs = take_rows(obs, idx)  # = obs[idx], in the rollout's memory order
    act, logp_old, adv = act[idx], logp_old[idx], adv[idx]
    dist = policy.dist(obs)
    logp = dist.log_prob(act)
    # without a critic (baseline='linear') v_loss is the baseline's error, a constant
    value = policy.value(obs) if policy.has_critic else value_old[idx]
    if norm_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    log_ratio = logp - logp_old
    # k3 estimator of KL[π_old ‖ π_θ]: unbiased and never negative
    kl = (torch.exp(log_ratio) - 1.0) - log_ratio
    if loss_kind == "clip":
        pg_loss = clipped_surrogate_loss(logp, logp_old, adv, clip_eps)
    else:
        pg_loss = kl_penalty_loss(logp, logp_old, adv, kl, beta)
    v_loss = value_loss(value, v_target[idx], value_old[idx], clip_eps if clip_vloss else None)
    entropy = dist.entropy().mean()
    loss = pg_loss + vf_coef * v_loss - ent_coef * entropy
    with torch.no_grad():
        clip_frac = ((torch.exp(log_ratio) - 1.0).abs() > clip_eps).float().mean()
        stats = torch.stack([pg_loss, v_loss, entropy, kl.mean(), clip_frac])
    return loss, stats


STATS = ("pg_loss", "v_loss", "entropy", "approx_kl", "clip_frac")
"""The stats row of :func:`ppo_loss` (and of every train step, :mod:`policylab.fast.ppo`'s too)."""


# ----------------------------------------------------------------------------- update
STEPS_PER_CALL = 5
"""With ``compile=True`` (and no ``target_kl``) up to this many minibatch steps run as one
compiled call: ~20% faster steps on small networks, a larger graph to compile once."""


def steps_per_call(cfg: Config) -> int:
    """Minibatch steps per compiled call: the largest divisor of the iteration's step count
    up to :data:`STEPS_PER_CALL` (1 eager, or with the target-KL early stop, which is checked
    after every step)."""
    if not cfg.compile or cfg.target_kl is not None:
        return 1
    n = cfg.update_epochs * cfg.num_minibatches
    return max(k for k in range(1, STEPS_PER_CALL + 1) if n % k == 0)


def update(cfg: Config, step, buf: RolloutBuffer, clip_eps: float, beta: float
           ) -> dict[str, float]:
    """``update_epochs`` passes of minibatch steps on one rollout; returns iteration metrics.

    ``step`` is the train step from :func:`policylab.fast.ppo.choose_step`, taking
    ``K = steps_per_call(cfg)`` minibatches per call (their indices stacked).
    """
    b = buf.flat()
    batch_size = b.obs.shape[0] // cfg.num_minibatches
    clip_t, beta_t = torch.tensor(clip_eps), torch.tensor(beta)
    args = (b.obs, b.act, b.logp, b.adv, b.v_target, b.value, clip_t, beta_t)
    K = steps_per_call(cfg)
    if K > 1:
        # the same permutations, drawn in the same order, as step-by-step epochs
        idx = torch.stack([i for _ in range(cfg.update_epochs)
                           for i in buf.minibatches(batch_size)])
        stats = torch.cat([step(*args, chunk) for chunk in idx.split(K)])
        return dict(zip(STATS, stats.mean(0).tolist()))
    return run_epochs(cfg, lambda: (step(*args, idx) for idx in buf.minibatches(batch_size)))


def run_epochs(cfg: Config, epoch: Callable[[], Iterator[torch.Tensor]]) -> dict[str, float]:
    """``update_epochs`` passes of ``epoch()`` (a lazy stream of minibatch steps' STATS), stopped
    early once a step's approximate KL exceeds ``target_kl``; returns the mean STATS."""
    total = torch.zeros(len(STATS))
    n = 0
    for _epoch in range(cfg.update_epochs):
        for stats in epoch():
            total += stats
            n += 1
            if cfg.target_kl is not None and float(stats[3]) > cfg.target_kl:
                break
        else:
            continue
        break  # target-KL early stop
    return dict(zip(STATS, (total / max(n, 1)).tolist()))


class _SequencePolicy:
    """A recurrent ``policy`` seen through one minibatch of whole sequences ``mb``: ``dist`` and
    ``value`` ignore their argument and return π and V at ``mb``'s valid steps (the rows of
    ``mb.flat()``), so :func:`ppo_loss` serves recurrent policies unchanged."""

    def __init__(self, policy, mb: SequenceBatch) -> None:
        self.policy, self.mb = policy, mb
        self.has_critic = policy.has_critic

    def dist(self, _obs):
        return self.policy.dist(self.mb)

    def value(self, _obs):
        return self.policy.value(self.mb)


def make_recurrent_step(policy, opt: torch.optim.Adam, loss_fn, max_grad_norm: float):
    """``step(mb, clip_eps, beta) -> stats``: one clipped Adam step on the minibatch ``mb`` of
    whole sequences, back-propagating through the recurrence (policy='gru'/'lstm')."""

    def step(mb: SequenceBatch, clip_t: torch.Tensor, beta_t: torch.Tensor) -> torch.Tensor:
        b = mb.flat()
        loss, stats = loss_fn(_SequencePolicy(policy, mb), b.obs, b.act, b.logp, b.adv,
                              b.v_target, b.value, clip_t, beta_t, slice(None))
        loss.backward()
        adam_step(opt, max_grad_norm)  # clip, fused Adam, zero the gradients
        return stats

    return step


def update_recurrent(cfg: Config, step, buf: SequenceBuffer, clip_eps: float, beta: float
                     ) -> dict[str, float]:
    """:func:`update` for a recurrent policy: ``update_epochs`` passes over ``num_minibatches``
    groups of whole env columns (pieces of columns when there are more minibatches than
    columns; :meth:`SequenceBuffer.minibatches_seq`)."""
    clip_t, beta_t = torch.tensor(clip_eps), torch.tensor(beta)
    return run_epochs(cfg, lambda: (step(mb, clip_t, beta_t)
                                    for mb in buf.minibatches_seq(cfg.num_minibatches)))


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    if cfg.policy in RECURRENT_KINDS:
        return build_recurrent(cfg, observation_space, action_space,
                               critic=cfg.baseline == "value")
    if use_cnn(cfg.policy, observation_space):  # images: one CNN torso, two heads
        return CNNActorCritic(observation_space, action_space, critic=cfg.baseline == "value",
                              log_std_init=cfg.log_std_init)
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, log_std_init=cfg.log_std_init,
                       critic=cfg.baseline == "value")


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    # fused: one kernel per step for all parameters (the eager path; compile replaces it)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate, eps=1e-5, fused=True)
    lin = None
    if cfg.baseline == "linear":
        lin = RolloutLinearBaseline(run.observation_space.shape, cfg.num_envs, cfg.linear_reg)
    recurrent = is_recurrent(policy)
    carried = RecurrentState(policy, cfg.num_envs) if recurrent else None
    # resuming loads their saved state here (a recurrent policy's carry at the rollout boundary)
    run.track(policy=policy, optimizer=opt, **(lin.tracked() if lin is not None else {}),
              **({"recurrent_state": carried} if recurrent else {}))
    loss_fn = partial(ppo_loss, loss_kind=cfg.loss, norm_adv=cfg.norm_adv,
                      clip_vloss=cfg.clip_vloss, vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef)
    # the speed paths (closed form, NumPy, compiled) live in policylab/fast/ppo.py
    step = (make_recurrent_step(policy, opt, loss_fn, cfg.max_grad_norm) if recurrent
            else choose_step(policy, opt, cfg, loss_fn, steps_per_call(cfg)))
    atari.configure(run.env, cfg)  # clip_reward, terminal_on_life_loss (Atari ids only)
    run.extra.setdefault("kl_beta", cfg.kl_beta)
    buf = (SequenceBuffer.for_policy(cfg.num_steps, cfg.num_envs, run.observation_space,
                                     run.action_space, policy) if recurrent else
           RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                    run.action_space,
                                    **rollout_storage(policy, run.observation_space)))
    obs = run.env.reset()
    while not run.done:
        frac = 1.0 - run.progress
        if cfg.anneal_lr:
            for g in opt.param_groups:
                g["lr"] = cfg.learning_rate * frac
        clip_eps = cfg.clip_eps * frac if cfg.anneal_clip else cfg.clip_eps
        policy.train()
        if recurrent:
            obs = collect_sequences_gae(run.env, buf, obs, policy, carried, cfg.gamma,
                                        cfg.gae_lambda, lin)
        else:
            obs = collect_gae(run.env, buf, obs, policy, cfg.gamma, cfg.gae_lambda, lin)
        stats = (update_recurrent if recurrent else update)(
            cfg, step, buf, max(clip_eps, 1e-8), run.extra["kl_beta"])
        if cfg.loss == "kl":
            # β adapts to keep KL near d_targ (Schulman et al. 2017, §4)
            if stats["approx_kl"] > 1.5 * cfg.kl_target:
                run.extra["kl_beta"] *= 2.0
            elif stats["approx_kl"] < cfg.kl_target / 1.5:
                run.extra["kl_beta"] /= 2.0
            stats["kl_beta"] = run.extra["kl_beta"]
        stats["explained_variance"] = explained_variance(buf.value, buf.v_target)
        stats["learning_rate"] = opt.param_groups[0]["lr"]
        run.log(**stats)
    return policy


register("ppo", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Schulman et al. 2017", summary="clipped / adaptive-KL surrogate, GAE, minibatches")
