"""COPDAC — compatible off-policy deterministic actor-critic (Silver, Lever, Heess, Degris,
Wierstra & Riedmiller 2014, ICML, §4.3; seed 001, slides 32–33).

The deterministic policy gradient theorem, off-policy form (states from a behaviour policy β):

    ∇_θ J_β(μ_θ) ≈ E_{s~ρ^β}[ ∇_θ μ_θ(s) ∇_a Q^μ(s, a)|_{a=μ_θ(s)} ]

needs no importance sampling over actions. A linear actor μ_θ(s) = Θᵀφ(s) over tile-coded
features φ(s) (:class:`policylab.nn.tiles.TileCoder`, shared with ``linear_q``) and the
compatible critic

    Q^w(s, a) = (a − μ_θ(s))ᵀ ∇_θ μ_θ(s)ᵀ w + V^v(s),    V^v(s) = vᵀφ(s)

(whose action gradient ∇_a Q^w = ∇_θ μ_θ(s)ᵀ w may replace ∇_a Q^μ without bias, Thm 3) give,
with ψ(s, a) = ∇_θ μ_θ(s)(a − μ_θ(s)) = φ(s) ⊗ (a − μ_θ(s)) the compatible features,

    δ_t = r_t + γ (1 − terminated_t) Q^w(s_{t+1}, μ_θ(s_{t+1})) − Q^w(s_t, a_t)
        = r_t + γ (1 − terminated_t) V^v(s_{t+1}) − Q^w(s_t, a_t)
    θ ← θ + α_θ ∇_θ μ_θ(s_t) (∇_θ μ_θ(s_t)ᵀ w)                                  (actor)
    w ← w + α_w δ_t ψ(s_t, a_t) − α_w γ ψ(s_{t+1}, μ_θ(s_{t+1})) (ψ(s_t, a_t)ᵀ u)
    v ← v + α_v δ_t φ(s_t) − α_v γ φ(s_{t+1}) (ψ(s_t, a_t)ᵀ u)
    u ← u + α_u (δ_t − ψ(s_t, a_t)ᵀ u) ψ(s_t, a_t)

``critic="gq"`` is this gradient Q-learning critic (COPDAC-GQ, eqs. 27–30); ``critic="q"`` drops
the correction terms and u (COPDAC-Q, eqs. 24–26). ψ(s', μ(s')) = 0, so w's correction always
vanishes. Behaviour: a = μ_θ(s) + noise (Gaussian or Ornstein–Uhlenbeck), clipped to [−1, 1] for the
environment but learned from unclipped (so a − μ is the noise). Step sizes are divided
by ``num_tilings`` (each φ has that many ones). Box actions, bounded Box observations; NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.explore import make_noise
from policylab.nn.tiles import TileCoder
from policylab.registry import register

if TYPE_CHECKING:
    from policylab.run import Run


@dataclass
class Config(BaseConfig):
    total_timesteps: int = 40_000
    """Environment steps to train for, summed over all environment copies. The car reaches the
    goal by 15–25k steps; later the discounted objective (γ < 1 rewards arriving sooner) trades
    action cost for speed, so the undiscounted return slowly falls (≈ 98 at 20k, 94–96 at 40k,
    86–94 at 100k on seeds 0–4)."""
    num_envs: int = 1
    """Parallel environment copies."""
    gamma: float = 0.99
    """Discount factor γ."""
    actor_lr: float = 0.01
    """α_θ before division by num_tilings."""
    critic_lr: float = 0.1
    """α_w and α_v before division by num_tilings."""
    gq_lr: float = 0.01
    """α_u of the gradient-correction weights (critic='gq')."""
    critic: str = "gq"
    """'gq' (gradient Q-learning, COPDAC-GQ) or 'q' (plain Q-learning, COPDAC-Q)."""
    num_tilings: int = 8
    """Number of offset tilings."""
    tiles_per_dim: int = 8
    """Tiles per observation dimension in each tiling."""
    noise: str = "gaussian"
    """Behaviour noise: 'gaussian' or 'ou' (temporally correlated)."""
    noise_sigma: float = 1.0
    """Scale σ of the behaviour noise (actions are clipped to [−1, 1])."""
    v_init: float = 0.0
    """Initial V^v(s) of every state (optimism drives the actor towards unvisited states)."""
    log_interval: int = 1_000
    """Env steps per logged iteration (checkpoints land on these boundaries)."""

    def validate(self) -> None:
        super().validate()
        positive(self, "num_envs", "actor_lr", "critic_lr", "num_tilings", "tiles_per_dim",
                 "log_interval")
        non_negative(self, "gq_lr", "noise_sigma")
        in_range(self, "gamma", 0.0, 1.0)
        one_of(self, "critic", ("gq", "q"))
        one_of(self, "noise", ("gaussian", "ou"))


# ----------------------------------------------------------------------------- actor-critic
class LinearDPG(nn.Module):
    """μ_θ(s) = Θᵀφ(s) with the compatible critic's weights W, v and the GQ weights U.

    Shapes: Θ, W, U (F, d); v (F,), F = num_tilings · (tiles_per_dim + 1)^obs_dim.
    ``act(obs) -> (B, d)`` μ_θ(s) clipped to [−1, 1].
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, act_dim: int, num_tilings: int,
                 tiles_per_dim: int) -> None:
        super().__init__()
        self.coder = TileCoder(low, high, num_tilings, tiles_per_dim, who="copdac_q")
        F = self.coder.num_features
        for name, shape in (("theta", (F, act_dim)), ("w", (F, act_dim)), ("v", (F,)),
                            ("u", (F, act_dim))):
            self.register_buffer(name, torch.zeros(*shape, dtype=torch.float64))

    def tiles(self, obs: np.ndarray) -> np.ndarray:
        """Active feature indices, (B, T)."""
        return self.coder.tiles(obs)

    def load_state_dict(self, state_dict: Any, *args: Any, **kwargs: Any) -> Any:
        # agents saved while the tile coder was linear_q's Q-module kept its empty (0, F)
        # weights as "coder.w"; they hold nothing, so they are dropped and those agents load
        state_dict = {k: v for k, v in state_dict.items() if k != "coder.w"}
        return super().load_state_dict(state_dict, *args, **kwargs)

    def mu(self, tiles: np.ndarray) -> np.ndarray:
        """μ_θ(s) = Σ_t Θ[tile_t], (B, d)."""
        return self.theta.numpy()[tiles].sum(1)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        mu = self.mu(self.tiles(obs.detach().cpu().numpy()))
        return torch.from_numpy(np.clip(mu, -1.0, 1.0).astype(np.float32))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.act(obs)


def compatible_q(W: np.ndarray, v: np.ndarray, tiles: np.ndarray, act: np.ndarray,
                 mu: np.ndarray) -> np.ndarray:
    """Q^w(s, a) = (a − μ(s))ᵀ Σ_t W[tile_t] + Σ_t v[tile_t], (B,)."""
    return ((act - mu) * W[tiles].sum(1)).sum(-1) + v[tiles].sum(1)


def action_gradient(W: np.ndarray, tiles: np.ndarray) -> np.ndarray:
    """∇_a Q^w(s, a) = ∇_θ μ_θ(s)ᵀ w = Σ_t W[tile_t], (B, d) (the same at every a)."""
    return W[tiles].sum(1)


def copdac_step(net: LinearDPG, tiles: np.ndarray, act: np.ndarray, rew: np.ndarray,
                terminated: np.ndarray, next_tiles: np.ndarray, gamma: float, a_theta: float,
                a_w: float, a_v: float, a_u: float, gq: bool) -> np.ndarray:
    """One COPDAC update from a batch of transitions (see the module docstring); returns δ.

    Shapes: tiles, next_tiles (B, T); act (B, d); rew, terminated (B,).
    """
    Th, W, v, U = (net.theta.numpy(), net.w.numpy(), net.v.numpy(), net.u.numpy())
    mu = Th[tiles].sum(1)  # μ_θ(s), (B, d)
    diff = act - mu  # a − μ_θ(s): ψ(s, a) = φ(s) ⊗ diff
    # δ = r + γ (1 − terminated) V(s') − Q^w(s, a)
    delta = rew + gamma * (1.0 - terminated) * v[next_tiles].sum(1) - compatible_q(
        W, v, tiles, act, mu)
    grad_a = action_gradient(W, tiles)  # ∇_θμᵀ w, (B, d)
    psi_u = (diff * U[tiles].sum(1)).sum(-1) if gq else None  # ψ(s, a)ᵀ u, (B,)
    T = tiles.shape[1]
    rows = tiles.reshape(-1)  # every active tile of every transition
    rep = lambda x: np.repeat(x, T, axis=0)  # noqa: E731  per-transition value → per tile
    # θ ← θ + α_θ ∇_θμ (∇_θμᵀ w): each active tile row of Θ moves by α_θ ∇_a Q^w
    np.add.at(Th, rows, a_theta * rep(grad_a))
    # w ← w + α_w δ ψ(s, a)
    np.add.at(W, rows, a_w * rep(delta[:, None] * diff))
    # v ← v + α_v δ φ(s) (− α_v γ φ(s') ψᵀu for GQ)
    np.add.at(v, rows, a_v * rep(delta))
    if gq:
        assert psi_u is not None
        np.add.at(v, next_tiles.reshape(-1), -a_v * gamma * rep((1.0 - terminated) * psi_u))
        # u ← u + α_u (δ − ψᵀu) ψ
        np.add.at(U, rows, a_u * rep((delta - psi_u)[:, None] * diff))
    return delta


def build_policy(cfg: Config, observation_space, action_space) -> LinearDPG:
    return LinearDPG(observation_space.low, observation_space.high,
                     int(np.prod(action_space.shape)), cfg.num_tilings, cfg.tiles_per_dim)


def train(cfg: Config, run: Run) -> LinearDPG:
    net = build_policy(cfg, run.observation_space, run.action_space)
    net.v.fill_(cfg.v_init / cfg.num_tilings)  # Σ_t v[tile_t] = v_init
    N, d = run.num_envs, int(np.prod(run.action_space.shape))
    noise = make_noise(cfg.noise, N, d, cfg.noise_sigma)
    run.track(policy=net, noise=noise)
    k = float(cfg.num_tilings)
    a_theta, a_w, a_u = cfg.actor_lr / k, cfg.critic_lr / k, cfg.gq_lr / k
    rng = run.np_rng
    steps_per_iter = max(1, cfg.log_interval // N)
    obs = run.env.reset()
    while not run.done:
        abs_delta, n = 0.0, 0
        for _ in range(steps_per_iter):
            tiles = net.tiles(obs)
            # a ~ β(·|s), learned from unclipped: a − μ stays the noise, so ψ stays bounded
            # when μ leaves [−1, 1] (learning from clipped actions diverges there)
            act = net.mu(tiles) + noise.sample(rng)
            tr = run.env.step(np.clip(act, -1.0, 1.0).astype(np.float32))
            next_tiles = net.tiles(tr.final_obs)  # the true s'; truncation still bootstraps
            delta = copdac_step(net, tiles, act, tr.rew.astype(np.float64),
                                tr.terminated.astype(np.float64), next_tiles, cfg.gamma,
                                a_theta, a_w, a_w, a_u, cfg.critic == "gq")
            noise.reset(np.logical_or(tr.terminated, tr.truncated))
            abs_delta += float(np.abs(delta).mean())
            n += 1
            obs = tr.obs
            if run.done:
                break
        run.log(abs_td_error=abs_delta / max(n, 1),
                mu_abs=float(np.abs(net.theta.numpy()).sum(1).mean()))
    return net


register("copdac_q", Config, build_policy, train, action_spaces=("box",),
         paper="Silver et al. 2014",
         summary="linear deterministic actor, compatible critic, gradient Q-learning")
