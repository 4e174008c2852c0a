"""Linear function approximation: semi-gradient Q-learning and SARSA with tile coding
(Sutton & Barto 2018, §10.1 and §9.5.4; the course's seed 000, slide 39).

The action value is linear in a binary feature vector, Q(s, a) = wᵀψ(s, a), with ψ(s, a) the
tile coding of s placed in the block of action a: ``num_tilings`` grids of ``tiles_per_dim``
tiles per dimension over the observation box, each offset by a fraction of a tile, so exactly
one tile per tiling is active. The semi-gradient update (∇_w Q = ψ) is

    δ = r + γ (1 − terminated) Q(s', a') − Q(s, a),
        a' = argmax_b Q(s', b)  (Q-learning)   or   a' ~ ε-greedy(s')  (SARSA)
    w ← w + α δ ψ(s, a),   α = ``learning_rate`` / ``num_tilings``

Exploration is ε-greedy; with rewards of −1 per step (MountainCar) the zero-initialised values
are optimistic and drive exploration even at ε = 0. Discrete actions and bounded Box
observations only. Pure NumPy, one environment copy by default (several allowed).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.nn.tiles import TileCoder
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    total_timesteps: int = 200_000
    """Environment steps to train for, summed over all environment copies."""
    learning_rate: float = 0.5
    """Step size before division by num_tilings (α = learning_rate / num_tilings)."""
    num_envs: int = 1
    """Parallel environment copies."""
    gamma: float = 1.0
    """Discount factor γ."""
    method: str = "q_learning"
    """'q_learning' (bootstrap on max_a' Q) or 'sarsa' (on the next ε-greedy action)."""
    num_tilings: int = 8
    """Number of offset tilings."""
    tiles_per_dim: int = 8
    """Tiles per observation dimension in each tiling."""
    epsilon: float = 0.0
    """ε of the ε-greedy behaviour policy."""
    log_interval: int = 1_000
    """Env steps per logged iteration (checkpoints land on these boundaries)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "learning_rate", "num_envs", "num_tilings", "tiles_per_dim",
                 "log_interval")
        non_negative(self, "epsilon")
        in_range(self, "gamma", 0.0, 1.0)
        in_range(self, "epsilon", 0.0, 1.0)
        one_of(self, "method", ("q_learning", "sarsa"))


# ----------------------------------------------------------------------------- features
class TileCodedQ(nn.Module):
    """Q(s, a) = wᵀψ(s, a) over tile-coded features (:class:`policylab.nn.tiles.TileCoder`).
    Shapes: w (A, num_tilings · (k+1)^d). ``tiles(obs (B, d)) -> (B, num_tilings)`` active
    feature indices.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, n_actions: int, num_tilings: int,
                 tiles_per_dim: int) -> None:
        super().__init__()
        self.coder = TileCoder(low, high, num_tilings, tiles_per_dim, who="linear_q")
        self.register_buffer("w", torch.zeros(n_actions, self.coder.num_features,
                                              dtype=torch.float64))

    def tiles(self, obs: np.ndarray) -> np.ndarray:
        """Active feature index of every tiling, ``(B, T)`` int64."""
        return self.coder.tiles(obs)

    def q_values(self, tiles: np.ndarray) -> np.ndarray:
        """Q(s, ·) = Σ_t w[·, tile_t(s)], ``(B, A)``."""
        return self.w.numpy()[:, tiles].sum(-1).T

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """Greedy actions (first maximiser), ``(B,)`` long."""
        q = self.q_values(self.tiles(obs.detach().cpu().numpy()))
        return torch.from_numpy(q.argmax(-1))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.act(obs)


# ----------------------------------------------------------------------------- update
def td_error(rew: np.ndarray, terminated: np.ndarray, q_sa: np.ndarray, q_next: np.ndarray,
             gamma: float) -> np.ndarray:
    """δ = r + γ (1 − terminated) Q(s', a') − Q(s, a). Shapes: (B,)."""
    return rew + gamma * (1.0 - terminated) * q_next - q_sa


def semi_gradient_update(w: np.ndarray, tiles: np.ndarray, act: np.ndarray, delta: np.ndarray,
                         alpha: float) -> None:
    """w ← w + α δ ψ(s, a): ψ is one-hot per tiling, so add α δ to the active weights."""
    np.add.at(w, (act[:, None], tiles), alpha * delta[:, None])


def _eps_greedy(q: np.ndarray, eps: float, rng: np.random.Generator) -> np.ndarray:
    explore = rng.random(q.shape[0]) < eps
    random = rng.integers(0, q.shape[1], size=q.shape[0])
    # ties broken at random, so a zero-initialised Q does not always push one way
    noise = rng.random(q.shape) * 1e-9
    return np.where(explore, random, (q + noise).argmax(-1))


def build_policy(cfg: Config, observation_space, action_space) -> TileCodedQ:
    return TileCodedQ(observation_space.low, observation_space.high, int(action_space.n),
                      cfg.num_tilings, cfg.tiles_per_dim)


def train(cfg: Config, run: Run) -> TileCodedQ:
    q = build_policy(cfg, run.observation_space, run.action_space)
    run.track(policy=q)
    w = q.w.numpy()  # shares memory with the buffer: updates land in the module
    alpha = cfg.learning_rate / cfg.num_tilings
    rng, N = run.np_rng, run.num_envs
    steps_per_iter = max(1, cfg.log_interval // N)
    obs = run.env.reset()
    tiles = q.tiles(obs)
    if "next_action" in run.extra:  # resuming: the action already drawn before the checkpoint
        act = np.asarray(run.extra["next_action"], dtype=np.int64)
    else:
        act = _eps_greedy(q.q_values(tiles), cfg.epsilon, rng)
    while not run.done:
        abs_delta = 0.0
        for _ in range(steps_per_iter):
            tr = run.env.step(act)
            q_sa = q.q_values(tiles)[np.arange(N), act]
            next_tiles = q.tiles(tr.final_obs)  # the true s'; truncation still bootstraps
            q_next_all = q.q_values(next_tiles)
            reset_tiles = next_tiles if tr.final_obs is tr.obs else q.tiles(tr.obs)
            if cfg.method == "sarsa":
                a_next = _eps_greedy(q_next_all, cfg.epsilon, rng)
                q_next = q_next_all[np.arange(N), a_next]
            else:
                q_next = q_next_all.max(-1)
            delta = td_error(tr.rew.astype(np.float64), tr.terminated.astype(np.float64), q_sa,
                             q_next, cfg.gamma)
            semi_gradient_update(w, tiles, act, delta, alpha)
            abs_delta += float(np.abs(delta).mean())
            tiles = reset_tiles
            if cfg.method == "sarsa" and tr.final_obs is tr.obs:
                act = a_next  # on-policy: the action bootstrapped on is the one taken
            else:
                act = _eps_greedy(q.q_values(tiles), cfg.epsilon, rng)
            if run.done:
                break
        run.extra["next_action"] = act.tolist()
        run.log(abs_td_error=abs_delta / steps_per_iter)
    return q


register("linear_q", Config, build_policy, train, action_spaces=("discrete",),
         paper="Sutton & Barto 2018, ch. 10",
         summary="semi-gradient Q-learning / SARSA with tile-coded linear features")
