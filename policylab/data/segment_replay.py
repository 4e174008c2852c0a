"""Replay of whole segments: a ring buffer of T-step pieces of one env copy's trajectory, for
the off-policy actor-critics that learn from replayed sequences (ACER's Retrace, PCL's path
consistency), optionally prioritised by a number per segment.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["SegmentReplay"]


class SegmentReplay:
    """Ring buffer of whole segments (T steps of one env copy), optionally prioritised.

    ``fields`` maps each stored name to its per-step (shape, dtype); a rollout is added as a
    NamedTuple of time-major (T, N, ...) tensors and sampled back as a dict of (T, n, ...)
    tensors. Sampling is uniform, or with ``priority`` (one number per segment, set by the
    caller) softmax-weighted, p_i ∝ exp(α (priority_i − max priority)) (Nachum et al.'s
    PrioritizedReplayBuffer).
    """

    def __init__(self, slots: int, T: int, fields: dict[str, tuple[tuple[int, ...], Any]]
                 ) -> None:
        self.slots, self.T = int(slots), int(T)
        self.fields = tuple(fields)
        self.data = {k: np.zeros((self.slots, T, *shape), dtype=dtype)
                     for k, (shape, dtype) in fields.items()}  # each (slots, T, ...)
        self.priority = np.zeros(self.slots)  # (slots,)
        self.pos, self.full = 0, False

    def __len__(self) -> int:
        """Stored env steps."""
        return self.stored * self.T

    @property
    def stored(self) -> int:
        """Stored segments."""
        return self.slots if self.full else self.pos

    def add(self, seg: Any, priority: np.ndarray | None = None) -> np.ndarray:
        """Store the N segments of a rollout (time-major (T, N, ...)); returns their slots."""
        N = getattr(seg, self.fields[0]).shape[1]
        idx = (self.pos + np.arange(N)) % self.slots
        for k in self.fields:
            self.data[k][idx] = np.swapaxes(getattr(seg, k).numpy(), 0, 1)
        self.priority[idx] = 0.0 if priority is None else priority
        self.full = self.full or self.pos + N >= self.slots
        self.pos = (self.pos + N) % self.slots
        return idx

    def probabilities(self, alpha: float) -> np.ndarray:
        """p_i ∝ exp(α (priority_i − max priority)) over the stored segments (sums to 1)."""
        p = np.exp(alpha * (self.priority[: self.stored] - self.priority[: self.stored].max()))
        return p / p.sum()

    def sample(self, n: int, rng: np.random.Generator, alpha: float | None = None
               ) -> dict[str, Tensor]:
        """``n`` stored segments, time-major (T, n, ...): uniform, or prioritised with α."""
        if alpha is None:
            idx = rng.integers(0, self.stored, size=n)
        else:
            idx = rng.choice(self.stored, size=n, p=self.probabilities(alpha))
        return {k: torch.from_numpy(np.ascontiguousarray(np.swapaxes(self.data[k][idx], 0, 1)))
                for k in self.fields}

    def state_dict(self) -> dict[str, Any]:
        used = self.stored
        return {"pos": self.pos, "full": self.full, "priority": self.priority[:used].copy(),
                "data": {k: v[:used].copy() for k, v in self.data.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.pos, self.full = int(state["pos"]), bool(state["full"])
        pr = np.asarray(state["priority"])
        self.priority[: len(pr)] = pr
        for k, v in state["data"].items():
            self.data[k][: len(v)] = v
