"""Tile coding (Sutton & Barto 2018, §9.5.4): a bounded observation box cut into ``num_tilings``
grids, each shifted by 1/num_tilings of a tile along every dimension, so that a state activates
exactly one tile per tiling. The linear methods (``linear_q``'s Q(s, a) = wᵀψ(s, a),
``copdac_q``'s actor and critic) are sums of weights over these active indices.
"""

from __future__ import annotations

import numpy as np

from policylab.errors import EnvError

__all__ = ["TileCoder"]


class TileCoder:
    """The feature map φ(s): ``tiles(obs (B, d)) -> (B, num_tilings)`` active feature indices
    out of ``num_features = num_tilings · (tiles_per_dim + 1)^d`` (k + 1 tiles per dimension
    cover the shift).

    ``who`` names the algorithm in the error for an unbounded observation box.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, num_tilings: int, tiles_per_dim: int,
                 who: str = "tile coding") -> None:
        low, high = np.asarray(low, np.float64).ravel(), np.asarray(high, np.float64).ravel()
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise EnvError(f"{who} tile-codes the observation box, so it needs finite "
                           "observation bounds; wrap the environment to clip observations.")
        self.low, self.width = low, (high - low) / tiles_per_dim
        self.T, self.k1, self.d = num_tilings, tiles_per_dim + 1, low.size
        self.offsets = np.arange(num_tilings)[:, None] / num_tilings  # (T, 1) in tile units
        self.strides = self.k1 ** np.arange(self.d)  # (d,)
        self.per_tiling = self.k1 ** self.d
        self.num_features = num_tilings * self.per_tiling

    def tiles(self, obs: np.ndarray) -> np.ndarray:
        """Active feature index of every tiling, ``(B, T)`` int64."""
        x = (np.asarray(obs, np.float64) - self.low) / self.width  # (B, d) in tile units
        idx = np.floor(x[:, None, :] + self.offsets[None]).astype(np.int64)  # (B, T, d)
        idx = np.clip(idx, 0, self.k1 - 1)
        return (idx @ self.strides) + np.arange(self.T) * self.per_tiling
