"""DQN — Deep Q-Networks (Mnih et al. 2015, Nature 518), with Double DQN (van Hasselt et al.
2016), dueling heads (Wang et al. 2016) and n-step returns as options.

An ε-greedy behaviour policy fills a replay buffer; every ``train_frequency`` vector steps,
``gradient_steps`` minibatches of it are regressed onto a bootstrapped target computed with a
slowly moving copy θ⁻ of the network (the target network):

    y = r + γ (1 − terminated) max_a' Q_θ⁻(s', a')                       (DQN)
    y = r + γ (1 − terminated) Q_θ⁻(s', argmax_a' Q_θ(s', a'))           (Double DQN)
    L(θ) = E[ huber(Q_θ(s, a) − y) ]

With n-step returns r is R^(k) = Σ_{j<k} γ^j r_{t+j} and γ becomes γ^k (see
:mod:`policylab.data.replay`). Only ``terminated`` stops bootstrapping; a time limit
(truncation) bootstraps from the true final observation. The target network is copied (τ = 1)
or Polyak-averaged, θ⁻ ← τ θ + (1 − τ) θ⁻, every ``target_network_frequency`` env steps.
Gradients are clipped to a global norm of ``max_grad_norm``. Discrete actions only.

Speed: between two target updates θ⁻ is fixed, so for plain DQN the targets of a whole round of
``gradient_steps`` minibatches are computed in one batched forward pass; the minibatches of a
round are drawn with one ``rng.integers`` call; Adam is PyTorch's fused kernel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import torch
from torch import Tensor
from torch.nn import functional as F

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data.frame_replay import FrameReplay
from policylab.data.replay import ReplayBuffer
from policylab.envs import atari
from policylab.envs.atari import AtariVecEnv
from policylab.envs.spaces import obs_dim
from policylab.explore import epsilon_greedy, linear_epsilon
from policylab.fast.dqn import choose_step
from policylab.nn.cnn import CNNQNetwork, use_cnn
from policylab.nn.qnets import QNetwork, adam, adam_step, flush_denormal, polyak
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    speed_options: ClassVar[frozenset[str]] = frozenset({"update"})
    total_timesteps: int = 50_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 2.3e-3
    """Adam step size (annealed linearly to 0 over total_timesteps when anneal_lr)."""
    anneal_lr: bool = True
    """Decay the step size linearly to 0 (per logged iteration), so the last policy settles
    instead of oscillating (with n_step=3 it makes the final CartPole policy solve 5/5 seeds)."""
    num_envs: int = 1
    """Parallel environment copies (each vector step adds num_envs transitions)."""
    buffer_size: int = 100_000
    """Replay capacity in transitions."""
    gamma: float = 0.99
    """Discount factor γ."""
    tau: float = 1.0
    """Target-network update rate: 1 copies θ⁻ ← θ, smaller values Polyak-average."""
    target_network_frequency: int = 10
    """Env steps between target-network updates."""
    batch_size: int = 64
    """Minibatch size of each gradient step."""
    start_e: float = 1.0
    """Initial exploration probability ε."""
    end_e: float = 0.04
    """Final exploration probability ε."""
    exploration_fraction: float = 0.16
    """Fraction of total_timesteps over which ε decays linearly from start_e to end_e."""
    learning_starts: int = 1_000
    """Env steps of uniformly random actions before learning starts."""
    train_frequency: int = 256
    """Vector steps between rounds of gradient steps."""
    gradient_steps: int = 128
    """Gradient steps per round."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip."""
    double: bool = True
    """Double DQN (van Hasselt et al. 2016; with n-step returns two of Rainbow's parts, Hessel et
    al. 2018): the online network picks a', the target network evaluates it. Default on since
    the pinned numerics (docs/reproducibility.md): with max over θ⁻ the final CartPole policy
    failed seed 1 (339.9); with Double DQN seeds 0–4 all end at 500 (docs/defaults.md)."""
    dueling: bool = False
    """Dueling head Q = V + A − mean A."""
    n_step: int = 3
    """Horizon n of the bootstrapped return (1: one-step Q-learning; 3 as in Rainbow: the
    greedy CartPole policy stops collapsing after it solves)."""
    loss: str = "huber"
    """Regression loss on the TD error: 'huber' (smooth L1, δ = 1) or 'mse'."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the Q-network."""
    activation: str = "relu"
    """Hidden activation."""
    policy: str = "mlp"
    """'mlp' (``hidden``; for uint8 image observations the CNN of :mod:`policylab.nn.cnn`: the
    Nature CNN for Atari frames, MinAtar's for 10 × 10 grids), or 'cnn' to force that CNN."""
    optimizer: str = "adam"
    """'adam', or 'rmsprop': centred RMSProp with α = 0.95, ε = 0.01 (MinAtar's examples/dqn.py;
    the DQN 3.0 code's setting, with PyTorch's ε outside the square root)."""
    clip_reward: bool = True
    """Atari ids only: the learner sees sign(r) (episode returns stay the game's score)."""
    terminal_on_life_loss: bool = False
    """Atari ids only: a lost life ends the learner's episode, the game goes on (docs/envs.md)."""
    checkpoint_replay: bool = True
    """Save the replay buffer with each checkpoint, so a resumed run continues with the same
    memory (Atari: chunks in run_dir/replay, ~7 GB for 10⁶ transitions); False saves disk and
    a resumed run starts with an empty buffer."""
    log_interval: int = 1_000
    """Env steps per logged iteration (checkpoints land on these boundaries)."""
    compile: bool = False
    """torch.compile the train step, 8 gradient steps per call with double=False (~30% faster
    steps; ~30 s to compile the first time, ~5 s from PyTorch's cache: it pays off only for long
    runs); Double DQN's targets need the online network of every step, so one step per call."""
    update: str = "torch"
    """'torch', or 'numpy': each round's passes (targets, forward, closed-form backward) and the
    acting pass in NumPy, whose pinned OpenBLAS kernel runs small products ~3× faster than the
    reproducible MKL branch (~2× faster MinAtar steps); the same maths to float rounding, not
    the same bits (policylab/fast/dqn.py). For plain-MLP and one-convolution (MinAtar) Q-networks
    without a dueling head on the CPU; elsewhere the torch update runs."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "buffer_size", "target_network_frequency",
                 "batch_size", "train_frequency", "gradient_steps", "max_grad_norm", "n_step",
                 "log_interval")
        non_negative(self, "learning_starts", "exploration_fraction")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "tau", 0.0, 1.0, lo_open=True)
        in_range(self, "start_e", 0.0, 1.0)
        in_range(self, "end_e", 0.0, 1.0)
        one_of(self, "loss", ("huber", "mse"))
        one_of(self, "policy", ("mlp", "cnn"))
        one_of(self, "optimizer", ("adam", "rmsprop"))
        one_of(self, "update", ("torch", "numpy"))
        if self.compile and self.update == "numpy":
            from policylab.errors import ConfigError

            raise ConfigError("dqn options compile=True and update='numpy' exclude each other; "
                              "drop one of them.")
        if self.compile and self.optimizer != "adam":
            from policylab.errors import ConfigError

            raise ConfigError("dqn option compile=True works with optimizer='adam' only; drop "
                              "compile or use Adam.")


# ----------------------------------------------------------------------------- losses
def q_target(rew: Tensor, discount: Tensor, terminated: Tensor, q_next_target: Tensor,
             q_next_online: Tensor | None = None) -> Tensor:
    """The bootstrapped regression target y. Shapes: rew, discount, terminated (B,);
    q_next_* (B, n) → (B,).

    ``discount`` is γ (γ^k for n-step returns). ``q_next_online`` given → Double DQN.
    """
    if q_next_online is None:
        # y = r + γ (1 − terminated) max_a' Q_θ⁻(s', a')
        q_next = q_next_target.max(dim=-1).values
    else:
        # y = r + γ (1 − terminated) Q_θ⁻(s', argmax_a' Q_θ(s', a'))
        a_star = q_next_online.argmax(dim=-1, keepdim=True)
        q_next = q_next_target.gather(-1, a_star).squeeze(-1)
    return rew + discount * (1.0 - terminated) * q_next


def dqn_loss(q_net: QNetwork, obs: Tensor, act: Tensor, y: Tensor, *, kind: str = "huber"
             ) -> tuple[Tensor, Tensor]:
    """L(θ) = E[ℓ(Q_θ(s, a) − y)], ℓ Huber (δ = 1) or ½x². Shapes: obs (B, obs_dim); act, y
    (B,). Returns (loss, [loss, mean Q(s, a)])."""
    q_sa = q_net(obs).gather(1, act[:, None]).squeeze(1)
    if kind == "huber":
        loss = F.smooth_l1_loss(q_sa, y)
    else:
        loss = 0.5 * F.mse_loss(q_sa, y)
    return loss, torch.stack([loss.detach(), q_sa.detach().mean()])


def dqn_loss_at(q_net: QNetwork, obs: Tensor, act: Tensor, y: Tensor, g: Tensor, *,
                kind: str = "huber") -> tuple[Tensor, Tensor]:
    """:func:`dqn_loss` on minibatch ``g`` (a ``(1,)`` index) of a round's stacked minibatches
    obs ``(G, B, obs_dim)``, act and y ``(G, B)``: the form a multi-step compiled call takes."""
    return dqn_loss(q_net, obs.index_select(0, g)[0], act.index_select(0, g)[0],
                    y.index_select(0, g)[0], kind=kind)


STATS = ("q_loss", "q_mean")


# ----------------------------------------------------------------------------- update
update_target = polyak  # θ⁻ ← τ θ + (1 − τ) θ⁻ (a copy when τ = 1)
TARGET_CHUNK = 1024
STEPS_PER_CALL = 8
"""With ``compile=True`` (plain, not Double, DQN) up to this many gradient steps of a round run
as one compiled call: their targets are known before the round starts (θ⁻ is fixed), so the
call's fixed cost is paid once for all of them (~30% faster steps at the RL-Zoo settings)."""


def steps_per_call(cfg: Config) -> int:
    """Gradient steps per compiled call: the largest divisor of ``gradient_steps`` up to
    :data:`STEPS_PER_CALL`; 1 eager or with Double DQN (its targets need the online network
    of every step)."""
    if not cfg.compile or cfg.double:
        return 1
    return max(k for k in range(1, STEPS_PER_CALL + 1) if cfg.gradient_steps % k == 0)


def update(cfg: Config, q_net: QNetwork, target: QNetwork, step, replay: ReplayBuffer,
           rng: np.random.Generator) -> Tensor:
    """One round of ``gradient_steps`` minibatch steps; returns the summed STATS ``(2,)``.

    ``step(obs, act, y) -> stats`` is the train step from
    :func:`policylab.fast.dqn.choose_step`; with ``K = steps_per_call(cfg) > 1`` it is
    ``step(obs, act, y, g) -> stats (K, 2)`` on the round's stacked minibatches (``g``: the
    ``(K, 1)`` minibatch indices of the call).
    """
    G, B = cfg.gradient_steps, cfg.batch_size
    b = replay.sample((G, B), rng)  # all minibatches of the round in one draw
    total = torch.zeros(len(STATS))
    with torch.no_grad():
        # θ⁻ is fixed during the round: evaluate all G·B next states together, in chunks of
        # TARGET_CHUNK rows so the activations stay in cache (~25% faster than one batch)
        next_obs = b.next_obs.flatten(0, 1)
        q_next_t = torch.cat([target(c) for c in next_obs.split(TARGET_CHUNK)]).view(G, B, -1)
        if not cfg.double:
            y_all = q_target(b.rew, b.discount, b.terminated, q_next_t)
    K = steps_per_call(cfg)
    if K > 1:
        for g in torch.arange(G).view(G, 1).split(K):
            total += step(b.obs, b.act, y_all, g).sum(0)
        return total
    for g in range(G):
        if cfg.double:  # the online network moves every step, so its argmax is per step
            with torch.no_grad():
                y = q_target(b.rew[g], b.discount[g], b.terminated[g], q_next_t[g],
                             q_net(b.next_obs[g]))
        else:
            y = y_all[g]
        total += step(b.obs[g], b.act[g], y)
    return total


def build_policy(cfg: Config, observation_space, action_space) -> QNetwork:
    if use_cnn(cfg.policy, observation_space):
        return CNNQNetwork(observation_space, int(action_space.n), cfg.dueling)
    return QNetwork(obs_dim(observation_space), int(action_space.n), cfg.hidden, cfg.activation,
                    cfg.dueling)


def train(cfg: Config, run: Run) -> QNetwork:
    with flush_denormal():  # see policylab.nn.qnets.flush_denormal: ~10× faster Adam steps
        return _train(cfg, run)


def _train(cfg: Config, run: Run) -> QNetwork:
    q_net = build_policy(cfg, run.observation_space, run.action_space)
    target = build_policy(cfg, run.observation_space, run.action_space)
    target.load_state_dict(q_net.state_dict())
    target.requires_grad_(False)
    if cfg.optimizer == "rmsprop":
        opt = torch.optim.RMSprop(q_net.parameters(), lr=cfg.learning_rate, alpha=0.95,
                                  eps=0.01, centered=True)
    else:
        opt = adam(q_net.parameters(), cfg.learning_rate)
    N, n_actions = run.num_envs, int(run.action_space.n)
    # Atari frame stacks: each frame stored once (policylab.data.frame_replay)
    frames = isinstance(run.env.unwrapped, AtariVecEnv)
    # other image observations (MinAtar's grids) in their own bytes for the CNN, which converts
    # them exactly: a quarter of float32's memory and checkpoint
    own = (isinstance(q_net, CNNQNetwork) and not frames
           and np.dtype(run.observation_space.dtype) == np.uint8)
    replay = (FrameReplay if frames else ReplayBuffer).for_spaces(
        cfg.buffer_size, N, run.observation_space, run.action_space, n_step=cfg.n_step,
        gamma=cfg.gamma, **({"obs_dtype": np.uint8} if own else {}))
    if frames and run.run_dir is not None:
        replay.checkpoint_dir = run.run_dir / "replay"
    run.track(policy=q_net, target=target, optimizer=opt,
              **({"replay": replay} if cfg.checkpoint_replay else {}))
    atari.configure(run.env, cfg)  # clip_reward, terminal_on_life_loss (Atari ids only)
    loss_fn = partial(dqn_loss, kind=cfg.loss)
    K = steps_per_call(cfg)
    # the compiled, the closed-form and the NumPy paths live in policylab/fast/dqn.py (None: none
    # fits)
    fast = choose_step(q_net, opt, cfg, partial(dqn_loss_at, kind=cfg.loss) if K > 1 else loss_fn,
                       K, target)
    act_fn, numpy_update = q_net.act_numpy, None
    if isinstance(fast, tuple):  # update='numpy': whole rounds and the acting pass in NumPy
        (numpy_update, act_fn), fast = fast, None
    if fast is not None:
        step = fast
    elif cfg.optimizer == "rmsprop":
        def step(o: Tensor, a: Tensor, y: Tensor) -> Tensor:
            loss, stats = loss_fn(q_net, o, a, y)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(q_net.parameters(), cfg.max_grad_norm)
            opt.step()
            opt.zero_grad(set_to_none=True)
            return stats
    else:
        def step(o: Tensor, a: Tensor, y: Tensor) -> Tensor:
            loss, stats = loss_fn(q_net, o, a, y)
            loss.backward()
            adam_step(opt, cfg.max_grad_norm)  # clip, fused Adam, zero the gradients
            return stats
    rng = run.np_rng
    steps_per_iter = max(1, cfg.log_interval // N)
    target_every = max(1, cfg.target_network_frequency // N)
    obs = run.env.reset()
    while not run.done:
        total, rounds = torch.zeros(len(STATS)), 0
        if cfg.anneal_lr:  # once per logged iteration (log_interval env steps)
            for g in opt.param_groups:
                g["lr"] = cfg.learning_rate * (1.0 - run.progress)
        for _ in range(steps_per_iter):
            eps = linear_epsilon(run.timesteps, cfg.total_timesteps, cfg.start_e, cfg.end_e,
                                 cfg.exploration_fraction)
            if run.timesteps < cfg.learning_starts:
                eps = 1.0
            act = epsilon_greedy(lambda: act_fn(obs), eps, n_actions, N, rng)  # noqa: B023
            tr = run.env.step(act)
            # next state is the true s_{t+1}; only termination stops bootstrapping
            replay.add(obs, act, tr.rew, tr.final_obs, tr.terminated, tr.truncated)
            obs = tr.obs
            k = run.timesteps // N  # vector steps so far
            if run.timesteps > cfg.learning_starts:
                if k % cfg.train_frequency == 0:
                    total += (update(cfg, q_net, target, step, replay, rng)
                              if numpy_update is None else numpy_update(replay, rng))
                    rounds += 1
                if k % target_every == 0:
                    update_target(target, q_net, cfg.tau)
            if run.done:
                break
        stats = dict(zip(STATS, (total / max(1, rounds * cfg.gradient_steps)).tolist()))
        if rounds == 0:
            stats = dict.fromkeys(STATS, float("nan"))
        run.log(**stats, epsilon=eps, replay_size=len(replay))
    return q_net


register("dqn", Config, build_policy, train, action_spaces=("discrete",),
         paper="Mnih et al. 2015",
         summary="replay, target network, Huber loss, ε-greedy; Double / Dueling / n-step")
