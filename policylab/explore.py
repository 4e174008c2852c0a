"""Exploration for off-policy learning: ε-greedy schedules and action noise.

- :func:`linear_epsilon` — ε decays linearly from ``start_e`` to ``end_e`` over the first
  ``exploration_fraction`` of training, then stays (Mnih et al. 2015). A pure function of the
  step count, so a resumed run continues the schedule exactly.
- :class:`GaussianNoise` — ε ~ N(0, σ²) per action dimension (Fujimoto et al. 2018).
- :class:`OUNoise` — the Ornstein–Uhlenbeck process of Lillicrap et al. 2015,
  x ← x + θ (μ − x) dt + σ √dt ξ,  ξ ~ N(0, I), one process per environment copy, reset where an
  episode ends. Its state is checkpointed (``state_dict`` of NumPy arrays).

Noise draws come from the caller's ``np.random.Generator`` (the run's, which is checkpointed).
Noise acts in the policy's action space [−1, 1]; callers clip.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["GaussianNoise", "OUNoise", "epsilon_greedy", "linear_epsilon", "make_noise"]


def linear_epsilon(step: int, total_timesteps: int, start_e: float, end_e: float,
                   exploration_fraction: float) -> float:
    """ε at env step ``step``: start_e → end_e linearly over exploration_fraction · total."""
    duration = exploration_fraction * total_timesteps
    if duration <= 0:
        return end_e
    return start_e + (end_e - start_e) * min(1.0, step / duration)


def epsilon_greedy(greedy: Callable[[], np.ndarray], epsilon: float, n_actions: int,
                   num: int, rng: np.random.Generator) -> np.ndarray:
    """With probability ε a uniform random action, else ``greedy()``'s. Shapes: (num,) int64.

    Both draws are always made, so the RNG stream does not depend on ε; ``greedy`` (e.g. an
    argmax over a Q-network) is called only when some copy does not explore.
    """
    explore = rng.random(num) < epsilon
    random = rng.integers(0, n_actions, size=num)
    if explore.all():
        return random
    return np.where(explore, random, greedy())


class GaussianNoise:
    """Uncorrelated N(0, σ²) action noise. Shapes: ``sample(rng) -> (N, act_dim)``."""

    def __init__(self, num_envs: int, act_dim: int, sigma: float) -> None:
        self.shape, self.sigma = (num_envs, act_dim), float(sigma)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return (self.sigma * rng.standard_normal(self.shape)).astype(np.float32)

    def reset(self, done: np.ndarray) -> None:
        """Nothing to reset (stateless)."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class OUNoise:
    """Ornstein–Uhlenbeck action noise, one process per copy (Lillicrap et al. 2015).

    x_{k+1} = x_k + θ (μ − x_k) dt + σ √dt ξ_k,  ξ_k ~ N(0, I); reset to μ where an episode ends.
    Shapes: state x ``(N, act_dim)``.
    """

    def __init__(self, num_envs: int, act_dim: int, sigma: float, theta: float = 0.15,
                 dt: float = 1e-2, mu: float = 0.0) -> None:
        self.sigma, self.theta, self.dt, self.mu = float(sigma), float(theta), float(dt), mu
        self.x = np.full((num_envs, act_dim), mu, dtype=np.float64)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        xi = rng.standard_normal(self.x.shape)
        self.x = self.x + self.theta * (self.mu - self.x) * self.dt + (
            self.sigma * np.sqrt(self.dt) * xi)
        return self.x.astype(np.float32)

    def reset(self, done: np.ndarray) -> None:
        """Restart the process of every copy whose episode ended (``done`` (N,) bool)."""
        self.x[np.asarray(done, dtype=bool)] = self.mu

    def state_dict(self) -> dict[str, Any]:
        return {"x": self.x.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.x = np.array(state["x"], dtype=np.float64)


def make_noise(kind: str, num_envs: int, act_dim: int, sigma: float) -> GaussianNoise | OUNoise:
    """``"gaussian"`` or ``"ou"`` exploration noise of scale σ."""
    if kind == "ou":
        return OUNoise(num_envs, act_dim, sigma)
    return GaussianNoise(num_envs, act_dim, sigma)
