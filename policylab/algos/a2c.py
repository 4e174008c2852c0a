"""A2C — synchronous advantage actor-critic (Mnih et al. 2016, arXiv:1602.01783).

The synchronous variant of A3C (OpenAI Baselines, Stable-Baselines3): ``num_envs`` copies step
together for ``num_steps`` steps, then one gradient step on the whole ``T × N`` batch. The
critic's TD error drives the advantage (seed 001, slides 27–28):

    δ_t = r_t + γ (1 − terminated_t) V(s_{t+1}) − V(s_t)
    Â_t = Σ_{l≥0} (γλ)^l δ_{t+l}   (within the episode and the rollout; GAE, Schulman et al. 2016)

λ = 1 (the default) gives A3C's n-step advantage Â_t = Σ_{k=t}^{T−1} γ^{k−t} r_k
+ γ^{T−t} V(s_T) − V(s_t); the critic regresses on V^targ_t = Â_t + V(s_t). The loss minimised is

    L(θ) = −E[log π_θ(a_t|s_t) Â_t] + c_v E[(V_θ(s_t) − V^targ_t)²] − c_ent E[H[π_θ(·|s_t)]]

with RMSprop (α = 0.99, ε = 1e-5) and gradient-norm clipping, as in Baselines / SB3.
``baseline='linear'`` puts rllab's linear time-feature baseline (Duan et al. 2016) in V's place:
no critic network, no value loss.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, explained_variance, normalize
from policylab.data.baselines import RolloutLinearBaseline, collect_gae
from policylab.data.sequence import RecurrentState, SequenceBuffer, collect_sequences_gae
from policylab.envs import atari
from policylab.errors import ConfigError
from policylab.nn import ActorCritic
from policylab.nn.cnn import CNNActorCritic, rollout_storage, use_cnn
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
    total_timesteps: int = 200_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 7e-4
    """Optimizer step size (annealed linearly to 0 when anneal_lr)."""
    anneal_lr: bool = False
    """Decay the learning rate linearly to 0 over training."""
    optimizer: str = "rmsprop"
    """'rmsprop' (Mnih et al. 2016, Baselines, SB3) or 'adam'."""
    rms_alpha: float = 0.99
    """RMSprop smoothing constant α (optimizer='rmsprop')."""
    eps: float = 1e-5
    """Denominator ε of RMSprop / Adam."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_workers: int = 0
    """Ray rollout workers sharing the num_envs copies (0: sample in this process)."""
    num_steps: int = 5
    """Steps per copy per update (the n of n-step returns)."""
    gamma: float = 0.98
    """Discount factor γ. 0.98 is RL-Zoo's tuned CartPole-v1 γ (its PPO entry; SB3's A2C default
    is 0.99): with 0.99 training swings between ≈ 500 and ≈ 100 for long stretches and seed 4
    ended at 167.9 after 200k steps; 0.98 halves the value scale and all of seeds 0–4 end at 500
    (docs/defaults.md). Set 0.99 for SB3's A2C option for option, or for long-horizon tasks."""
    gae_lambda: float = 1.0
    """GAE λ: 1 gives A3C's n-step advantage, 0 the one-step TD error."""
    baseline: str = "value"
    """V in the advantages: 'value' (the critic, trained in the loss) or 'linear' (rllab's
    time-feature baseline, ridge-fitted on each batch's returns; no critic, no value loss)."""
    linear_reg: float = 1e-5
    """Initial ridge coefficient of the linear baseline (×10 while the solve is ill-posed)."""
    norm_adv: bool = False
    """Standardize advantages over each batch."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient c_ent."""
    vf_coef: float = 0.5
    """Value-loss coefficient c_v."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor and critic MLPs."""
    activation: str = "tanh"
    """Hidden activation."""
    shared: bool = False
    """One torso for actor and critic (A3C's network) instead of two MLPs."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    policy: str = "mlp"
    """'mlp' (feed-forward, ``hidden``; for uint8 image observations the CNN of
    :mod:`policylab.nn.cnn`, one torso for actor and critic), 'cnn' (that CNN for any (C, H, W)
    Box), or 'gru' / 'lstm': one recurrent layer fed [obs, previous action], with its own
    recurrent critic; the carry crosses rollouts, gradients stop at their boundary
    (docs/internals.md, "Recurrent policies")."""
    rnn_hidden: int = 32
    """Units of the recurrent layer (policy='gru'/'lstm'; rllab: 32)."""
    clip_reward: bool = True
    """Atari ids only: the learner sees sign(r) (episode returns stay the game's score)."""
    terminal_on_life_loss: bool = False
    """Atari ids only: a lost life ends the learner's episode, the game goes on (docs/envs.md)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "num_steps", "eps", "max_grad_norm",
                 "linear_reg")
        one_of(self, "baseline", ("value", "linear"))
        non_negative(self, "ent_coef", "vf_coef")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "gae_lambda", 0.0, 1.0)
        in_range(self, "rms_alpha", 0.0, 1.0, hi_open=True)
        one_of(self, "optimizer", ("rmsprop", "adam"))
        check_recurrent_config(self, (*POLICY_KINDS, "cnn"))
        if self.shared and self.policy in RECURRENT_KINDS:
            raise ConfigError(
                f"a2c option shared=True works with policy='mlp' only; a policy={self.policy!r} "
                "actor and its critic are separate recurrent nets, so drop shared."
            )


# ----------------------------------------------------------------------------- losses
def policy_gradient_loss(logp: Tensor, adv: Tensor) -> Tensor:
    """−E[log π_θ(a_t|s_t) Â_t] (Â held constant).  Shapes: (B,)."""
    return -(logp * adv.detach()).mean()


def value_loss(value: Tensor, v_target: Tensor) -> Tensor:
    """E[(V_θ(s_t) − V^targ_t)²] (mean squared TD target error; Baselines' ½ sits in vf_coef).

    Shapes: (B,)."""
    return ((value - v_target.detach()) ** 2).mean()


def a2c_loss(logp: Tensor, adv: Tensor, value: Tensor, v_target: Tensor, entropy: Tensor,
             vf_coef: float, ent_coef: float) -> tuple[Tensor, Tensor, Tensor]:
    """L = pg_loss + c_v v_loss − c_ent E[H].  Returns (loss, pg_loss, v_loss).

    Shapes: logp, adv, value, v_target, entropy (B,)."""
    pg_loss = policy_gradient_loss(logp, adv)
    v_loss = value_loss(value, v_target)
    loss = pg_loss + vf_coef * v_loss - ent_coef * entropy.mean()
    return loss, pg_loss, v_loss


# ----------------------------------------------------------------------------- update
def make_optimizer(cfg: Config, params: Iterable[torch.nn.Parameter]) -> torch.optim.Optimizer:
    """RMSprop(α, ε) like Baselines/SB3, or Adam(ε)."""
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.learning_rate, eps=cfg.eps)
    return torch.optim.RMSprop(params, lr=cfg.learning_rate, alpha=cfg.rms_alpha, eps=cfg.eps)


def update(cfg: Config, policy: ActorCritic, opt: torch.optim.Optimizer,
           buf: RolloutBuffer) -> dict[str, float]:
    """One gradient step on the whole rollout (``buf.adv``, ``buf.v_target`` filled)."""
    b = buf.flat()
    adv = normalize(b.adv) if cfg.norm_adv else b.adv
    # what π and V read: the observations, or (recurrent) all env columns as whole sequences
    x = buf.sequences() if is_recurrent(policy) else b.obs
    dist = policy.dist(x)
    logp = dist.log_prob(b.act)
    entropy = dist.entropy()
    # without a critic (baseline='linear') v_loss is the baseline's error, a constant
    value = policy.value(x) if policy.has_critic else b.value
    loss, pg_loss, v_loss = a2c_loss(logp, adv, value, b.v_target, entropy, cfg.vf_coef,
                                     cfg.ent_coef)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
    opt.step()
    return {"pg_loss": pg_loss.item(), "v_loss": v_loss.item(),
            "entropy": entropy.mean().item()}


def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    if cfg.policy in RECURRENT_KINDS:
        return build_recurrent(cfg, observation_space, action_space,
                               critic=cfg.baseline == "value")
    if use_cnn(cfg.policy, observation_space):  # images: one CNN torso, two heads
        return CNNActorCritic(observation_space, action_space, critic=cfg.baseline == "value",
                              log_std_init=cfg.log_std_init)
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, shared=cfg.shared,
                       log_std_init=cfg.log_std_init, critic=cfg.baseline == "value")


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    opt = make_optimizer(cfg, policy.parameters())
    lin = None
    if cfg.baseline == "linear":
        lin = RolloutLinearBaseline(run.observation_space.shape, cfg.num_envs, cfg.linear_reg)
    carried = RecurrentState(policy, cfg.num_envs) if is_recurrent(policy) else None
    run.track(policy=policy, optimizer=opt, **(lin.tracked() if lin is not None else {}),
              **({} if carried is None else {"recurrent_state": carried}))
    # image rollouts as uint8 in the CNN's memory order (the same numbers as float32 copies)
    buf = (RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                    run.action_space,
                                    **rollout_storage(policy, run.observation_space))
           if carried is None else
           SequenceBuffer.for_policy(cfg.num_steps, cfg.num_envs, run.observation_space,
                                     run.action_space, policy))
    atari.configure(run.env, cfg)  # clip_reward, terminal_on_life_loss (Atari ids only)
    obs = run.env.reset()
    while not run.done:
        if cfg.anneal_lr:
            for g in opt.param_groups:
                g["lr"] = cfg.learning_rate * (1.0 - run.progress)
        policy.train()
        # Â (n-step when λ = 1), V^targ = Â + V
        if carried is None:
            obs = collect_gae(run.env, buf, obs, policy, cfg.gamma, cfg.gae_lambda, lin)
        else:
            obs = collect_sequences_gae(run.env, buf, obs, policy, carried, cfg.gamma,
                                        cfg.gae_lambda, lin)
        stats = update(cfg, policy, opt, buf)
        stats["explained_variance"] = explained_variance(buf.value, buf.v_target)
        stats["learning_rate"] = opt.param_groups[0]["lr"]
        run.log(**stats)
    return policy


register("a2c", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Mnih et al. 2016",
         summary="synchronous advantage actor-critic, n-step/GAE returns, RMSprop")
