"""DDPG — Deep Deterministic Policy Gradient (Silver et al. 2014, deterministic policy-gradient
theorem; Lillicrap et al. 2015, arXiv:1509.02971, the deep off-policy algorithm).

A deterministic actor μ_φ(s) and a critic Q_θ(s, a), each with a Polyak-averaged target copy:

    y   = r + γ (1 − terminated) Q_θ̄(s', μ_φ̄(s'))
    J_Q = ½ E[(Q_θ(s, a) − y)²]
    ∇_φ J = E[∇_a Q_θ(s, a)|_{a=μ_φ(s)} ∇_φ μ_φ(s)]   (Silver et al. 2014, eq. 7),
            i.e. minimise J_μ = −E[Q_θ(s, μ_φ(s))]
    θ̄ ← τ θ + (1 − τ) θ̄,   φ̄ ← τ φ + (1 − τ) φ̄

Exploration adds Ornstein–Uhlenbeck (the paper's choice) or Gaussian noise to μ_φ(s). Box
actions only (the policy's [−1, 1]; the environment rescales). Both losses share one backward
pass; the actor reads the critic through constant weights, so its gradient reaches φ only.

Speed: ``update='auto'`` runs the same update with its backward written out
(:mod:`policylab.fast.ddpg`: the same kernels in the same order, no autograd graph; bit for bit
the autograd update, ``tests/unit/test_ddpg_fast.py``); ``'numpy'`` the same passes in NumPy
(OpenBLAS: ~3× faster products than MKL's reproducible branch at batch 32; equal to float
rounding); ``'autograd'`` runs the definition below.

Reporting: by default an iteration reports the episodes the noisy behaviour policy ended in it.
``report='evaluation'`` reports what rllab's DDPG logs as ``AverageReturn`` (its
``evaluate()``, after each epoch once the pool holds ``min_pool_size``): whole episodes of μ(s)
alone on a separate copy of the env, in a fixed order, each kept while the lengths before it sum
to less than ``eval_samples`` (:func:`evaluate_actor`). The evaluation draws on no training RNG,
so training is the same bit for bit in both modes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data.replay import ReplayBatch, ReplayBuffer
from policylab.envs import VecEnv, make_vec
from policylab.envs.spaces import obs_dim
from policylab.errors import ConfigError
from policylab.explore import OUNoise, make_noise
from policylab.fast.ddpg import Step, choose_step
from policylab.nn.qnets import (
    DeterministicActor,
    EnsembleQ,
    adam,
    adam_step,
    flush_denormal,
    polyak,
    rllab_init_,
)
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    speed_options: ClassVar[frozenset[str]] = frozenset({"update", "eval_envs"})
    total_timesteps: int = 20_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 1e-3
    """Adam step size of actor and critic (unless set apart below)."""
    actor_learning_rate: float | None = None
    """Adam step size of the actor (None: learning_rate; Duan et al. 2016: 1e-4)."""
    critic_learning_rate: float | None = None
    """Adam step size of the critic (None: learning_rate; Duan et al. 2016: 1e-3)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this before they are stored (Duan et al. 2016: 0.1)."""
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
    """Env steps before learning starts (acting as ``warmup`` says)."""
    train_frequency: int = 1
    """Vector steps between rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""
    exploration_noise: float = 0.1
    """σ of the exploration noise added to μ(s) (in the [−1, 1] action scale)."""
    noise_type: str = "gaussian"
    """Exploration noise: 'gaussian' or 'ou' (Ornstein–Uhlenbeck, as in the paper)."""
    ou_theta: float = 0.15
    """θ, the mean-reversion rate of the OU noise (noise_type='ou')."""
    ou_dt: float = 1e-2
    """dt of one env step in the OU process (rllab's discrete process: 1)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of actor and critic."""
    activation: str = "relu"
    """Hidden activation."""
    n_step: int = 1
    """Horizon n of the bootstrapped return."""
    log_interval: int = 1_000
    """Env steps per logged iteration (checkpoints land on these boundaries)."""
    init: str = "torch"
    """Initial weights of actor and critic: 'torch' (nn.Linear's default, U(±1/√fan_in)) or
    'rllab' (rllab 450f0f7's DDPG networks, after Lillicrap et al. 2015: He-uniform hidden
    weights U(±√(3/fan_in)), zero hidden biases, output weights and biases U(±3·10⁻³))."""
    warmup: str = "uniform"
    """Actions while the replay fills (the first ``learning_starts`` steps): 'uniform' random
    actions, or 'policy': μ(s) plus the exploration noise, as rllab's DDPG fills its pool."""
    report: str = "training"
    """What each logged iteration's returns are: 'training' (the episodes the noisy behaviour
    policy ended during it) or 'evaluation' (rllab's DDPG ``evaluate()``: once learning has
    started, whole episodes of μ(s) without noise on a separate env copy, kept in order while
    the lengths before each sum to less than ``eval_samples``; before that, no episodes)."""
    eval_samples: int = 10_000
    """report='evaluation': env steps the evaluation episodes must reach in total (rllab's
    ``eval_samples``); the evaluation costs about this many extra env steps an iteration."""
    eval_envs: int = 10
    """report='evaluation': env copies the evaluation steps in lockstep. Episode j of an
    evaluation is seeded alike whatever their number, so the episodes are the same up to the
    float rounding of a batched forward pass; a speed setting, not part of a benchmark run's
    identity."""
    update: str = "auto"
    """How a gradient step is computed: 'auto' (policylab.fast.ddpg's written-out backward in
    torch where the networks allow it, else autograd; bit for bit the autograd update),
    'autograd', or 'numpy' (the written-out passes in NumPy: ~2× faster at the paper's 400-300
    networks, equal to autograd to float rounding only). Not part of a benchmark run's
    identity."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "reward_scale", "ou_theta", "ou_dt", "num_envs",
                 "buffer_size", "batch_size", "train_frequency", "gradient_steps", "n_step",
                 "log_interval", "eval_samples", "eval_envs")
        non_negative(self, "learning_starts", "exploration_noise")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "tau", 0.0, 1.0, lo_open=True)
        one_of(self, "noise_type", ("gaussian", "ou"))
        one_of(self, "update", ("auto", "autograd", "numpy"))
        one_of(self, "init", ("torch", "rllab"))
        one_of(self, "warmup", ("uniform", "policy"))
        one_of(self, "report", ("training", "evaluation"))
        for name in ("actor_learning_rate", "critic_learning_rate"):
            if getattr(self, name) is not None:
                positive(self, name)


# ----------------------------------------------------------------------------- losses
def ddpg_target(rew: Tensor, discount: Tensor, terminated: Tensor, q_next: Tensor) -> Tensor:
    """y = r + γ (1 − terminated) Q_θ̄(s', μ_φ̄(s')). Shapes: (B,)."""
    return rew + discount * (1.0 - terminated) * q_next


def ddpg_loss(actor: DeterministicActor, actor_target: DeterministicActor, critic: EnsembleQ,
              critic_target: EnsembleQ, b: ReplayBatch) -> tuple[Tensor, Tensor]:
    """J_Q + J_μ of one minibatch for one backward pass; returns (loss, STATS)."""
    with torch.no_grad():
        y = ddpg_target(b.rew, b.discount, b.terminated,
                        critic_target(b.next_obs, actor_target(b.next_obs))[0])
    q = critic(b.obs, b.act)[0]
    q_loss = 0.5 * (q - y).pow(2).mean()  # J_Q = ½ E[(Q(s, a) − y)²]
    pi_loss = -critic(b.obs, actor(b.obs), frozen=True)[0].mean()  # J_μ = −E[Q(s, μ(s))]
    return q_loss + pi_loss, torch.stack([q_loss.detach(), pi_loss.detach(), q.detach().mean()])


STATS = ("q_loss", "pi_loss", "q_mean")


# ----------------------------------------------------------------------------- update
def update(cfg: Config, nets: tuple, opt: torch.optim.Optimizer, replay: ReplayBuffer,
           rng: np.random.Generator, actor_opt: torch.optim.Optimizer | None = None,
           fast: Step | None = None) -> Tensor:
    """``gradient_steps`` DDPG steps; returns summed STATS. ``actor_opt``: the actor's own Adam
    when its learning rate differs (``opt`` then holds the critic only). ``fast``: the same step
    from :func:`policylab.fast.ddpg.choose_step` (None: autograd on ``ddpg_loss``)."""
    actor, actor_target, critic, critic_target = nets
    total = torch.zeros(len(STATS))
    for _ in range(cfg.gradient_steps):
        if fast is not None:
            total += fast(replay.sample(cfg.batch_size, rng))
            continue
        loss, stats = ddpg_loss(actor, actor_target, critic, critic_target,
                                replay.sample(cfg.batch_size, rng))
        loss.backward()
        adam_step(opt)
        if actor_opt is not None:
            adam_step(actor_opt)
        polyak(critic_target, critic, cfg.tau)
        polyak(actor_target, actor, cfg.tau)
        total += stats
    return total


# ----------------------------------------------------------------------------- evaluation
_EVAL_STREAM = 0x6576616C  # "eval": the evaluation's own seed stream, apart from training's


def evaluation_seed(seed: int, iteration: int) -> int:
    """The seed of the first episode of the evaluation that ends iteration ``iteration`` (from
    1) of a run seeded ``seed``; its episode j is seeded this + j."""
    ss = np.random.SeedSequence([int(seed), _EVAL_STREAM, int(iteration)])
    return int(ss.generate_state(1, np.uint32)[0])


def until_total(lengths: Any, total: int) -> int:
    """How many of the episodes of ``lengths`` (in order) rllab's sampler keeps: each while the
    lengths before it sum to less than ``total`` (so the kept ones sum to at least ``total``
    where there are enough)."""
    before = np.concatenate([[0], np.cumsum(np.asarray(lengths, dtype=np.int64))[:-1]])
    return int(np.count_nonzero(before < total)) if len(lengths) else 0


def evaluate_actor(actor: DeterministicActor, venv: VecEnv, first_seed: int, eval_samples: int,
                   normalize: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths of whole episodes of μ(s) (no noise), episode j seeded
    ``first_seed + j``, kept as :func:`until_total` says. The ``venv``'s N copies run episodes
    j = rN … rN + N − 1 in lockstep (a reset with seed ``first_seed + rN`` seeds copy i with
    ``first_seed + rN + i``), round after round until the kept episodes are known; a copy's
    later episodes in a round are not counted. ``normalize``: maps raw observations to the
    actor's input (the run's frozen statistics), or None."""
    n = venv.num_envs
    rets: list[float] = []
    lens: list[int] = []
    total = 0
    while total < eval_samples:  # the next episode is kept: run another round
        obs = venv.reset(seed=first_seed + len(rets))
        ret = np.zeros(n)
        length = np.zeros(n, dtype=np.int64)
        done = np.zeros(n, dtype=bool)
        while True:
            x = obs if normalize is None else normalize(obs)
            act = actor.act(torch.as_tensor(x, dtype=torch.float32)).numpy()
            tr = venv.step(act)
            obs = tr.obs
            ended = (tr.episode_length > 0) & ~done
            if not ended.any():
                continue
            ret[ended] = tr.episode_return[ended]
            length[ended] = tr.episode_length[ended]
            done |= ended
            acc = total  # known: every episode still needed has ended
            for i in range(n):
                if acc >= eval_samples or not done[i]:
                    break
                acc += int(length[i])
            if acc >= eval_samples or done.all():
                break
        for i in range(n):
            if total >= eval_samples:
                break
            rets.append(float(ret[i]))
            lens.append(int(length[i]))
            total += int(length[i])
    return np.asarray(rets, dtype=float), np.asarray(lens, dtype=np.int64)


def _evaluation_env(cfg: Config, run: Run) -> VecEnv:
    """A separate copy of the run's env, built as the run builds its own (the same id or
    factory, so the same time limit)."""
    spec = run.env_spec
    if isinstance(spec, (VecEnv, gym.Env)) or not (isinstance(spec, str) or callable(spec)):
        raise ConfigError(
            "report='evaluation' needs an environment id or a zero-argument factory to build a "
            "separate evaluation copy from, not an environment instance; pass the id or a "
            "factory, or use report='training'.")
    return make_vec(spec, num_envs=cfg.eval_envs, rescale_actions=True)


def build_policy(cfg: Config, observation_space, action_space) -> DeterministicActor:
    return DeterministicActor(obs_dim(observation_space), int(np.prod(action_space.shape)),
                              cfg.hidden, cfg.activation)


def train(cfg: Config, run: Run) -> DeterministicActor:
    eval_env = _evaluation_env(cfg, run) if cfg.report == "evaluation" else None
    try:
        with flush_denormal():  # see policylab.nn.qnets.flush_denormal
            return _train(cfg, run, eval_env)
    finally:
        if eval_env is not None:
            eval_env.close()


def _train(cfg: Config, run: Run, eval_env: VecEnv | None = None) -> DeterministicActor:
    o_dim, a_dim = obs_dim(run.observation_space), int(np.prod(run.action_space.shape))
    actor = build_policy(cfg, run.observation_space, run.action_space)
    actor_target = build_policy(cfg, run.observation_space, run.action_space)
    critic = EnsembleQ(o_dim, a_dim, cfg.hidden, 1, cfg.activation)
    critic_target = EnsembleQ(o_dim, a_dim, cfg.hidden, 1, cfg.activation)
    if cfg.init == "rllab":
        rllab_init_([m for m in actor.net if isinstance(m, torch.nn.Linear)])
        rllab_init_(list(critic.layers))
    actor_target.load_state_dict(actor.state_dict())
    critic_target.load_state_dict(critic.state_dict())
    actor_target.requires_grad_(False)
    critic_target.requires_grad_(False)
    lr_q = cfg.critic_learning_rate or cfg.learning_rate
    lr_mu = cfg.actor_learning_rate or cfg.learning_rate
    actor_opt = None
    if lr_q == lr_mu:
        opt = adam([*critic.parameters(), *actor.parameters()], lr_q)
    else:  # two optimizers (not two groups): each keeps adam_step's one-kernel path
        opt = adam(critic.parameters(), lr_q)
        actor_opt = adam(actor.parameters(), lr_mu)
    N = run.num_envs
    replay = ReplayBuffer.for_spaces(cfg.buffer_size, N, run.observation_space, run.action_space,
                                     n_step=cfg.n_step, gamma=cfg.gamma)
    noise = (OUNoise(N, a_dim, cfg.exploration_noise, cfg.ou_theta, cfg.ou_dt)
             if cfg.noise_type == "ou" else make_noise(cfg.noise_type, N, a_dim,
                                                       cfg.exploration_noise))
    run.track(policy=actor, actor_target=actor_target, critic=critic,
              critic_target=critic_target, optimizer=opt, replay=replay, noise=noise,
              **({} if actor_opt is None else {"actor_optimizer": actor_opt}))
    rng = run.np_rng
    nets = (actor, actor_target, critic, critic_target)
    fast = choose_step(cfg, nets, opt, actor_opt)  # None: the autograd update
    steps_per_iter = max(1, cfg.log_interval // N)
    obs = run.env.reset()
    while not run.done:
        total, n = torch.zeros(len(STATS)), 0
        for _ in range(steps_per_iter):
            if run.timesteps < cfg.learning_starts and cfg.warmup == "uniform":
                act = rng.uniform(-1.0, 1.0, size=(N, a_dim)).astype(np.float32)
            else:
                mu = actor.act(torch.as_tensor(obs, dtype=torch.float32)).numpy()
                act = np.clip(mu + noise.sample(rng), -1.0, 1.0)
            tr = run.env.step(act)
            rew = tr.rew if cfg.reward_scale == 1.0 else tr.rew * cfg.reward_scale
            replay.add(obs, act, rew, tr.final_obs, tr.terminated, tr.truncated)
            noise.reset(tr.terminated | tr.truncated)
            obs = tr.obs
            if (run.timesteps >= cfg.learning_starts
                    and (run.timesteps // N) % cfg.train_frequency == 0):
                total += update(cfg, nets, opt, replay, rng, actor_opt, fast)
                n += cfg.gradient_steps
            if run.done:
                break
        stats = dict(zip(STATS, (total / n).tolist())) if n else dict.fromkeys(STATS, np.nan)
        if eval_env is not None:  # report='evaluation': rllab's evaluate() in their place
            train_rets, _ = run.take_episodes()
            stats["train_return_mean"] = train_rets.mean() if len(train_rets) else np.nan
            if run.timesteps >= cfg.learning_starts:
                norm = run.normalizer
                rets, lens = evaluate_actor(
                    actor, eval_env, evaluation_seed(run.seed, run.iteration + 1),
                    cfg.eval_samples,
                    norm.normalize_obs if norm is not None and norm.norm_obs else None)
                run.add_episodes(rets, lens)
        run.log(**stats, replay_size=len(replay))
    return actor


register("ddpg", Config, build_policy, train, action_spaces=("box",),
         paper="Silver et al. 2014; Lillicrap et al. 2015",
         summary="deterministic actor-critic with target networks and exploration noise")
