"""Experience replay: a preallocated NumPy ring buffer for off-policy algorithms.

Transitions from ``N`` environment copies are stored time-major, row ``t`` of every array holding
the ``N`` transitions of one vector step, so one :meth:`ReplayBuffer.add` is one slice write and
each copy's transitions stay consecutive (what n-step returns need). Capacity is rounded up to a
multiple of ``N``; when full, the oldest row is overwritten.

What is stored is exactly what a bootstrapped target needs:

- ``next_obs`` is the **true** s_{t+1} (``Transition.final_obs``), not the reset observation;
- ``terminated`` (no bootstrap) and ``truncated`` (a time limit: bootstrap from s_{t+1}) are kept
  apart; ``truncated`` only cuts n-step windows, it never stops bootstrapping.

Sampling is uniform over the stored transitions with one ``rng.integers`` call. With ``n_step >
1`` each sample carries the n-step return

    R_t^(k) = Σ_{j<k} γ^j r_{t+j},   target = R_t^(k) + γ^k (1 − terminated_{t+k−1}) V(s_{t+k}),

where k ≤ n stops at the first step that ended an episode (terminated or truncated) and at the
newest stored step; ``discount`` = γ^k is returned with the batch.

The buffer is checkpointed through ``state_dict`` (NumPy arrays of the filled rows plus the
write pointer), so a resumed off-policy run continues with the same memory.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

__all__ = ["ReplayBatch", "ReplayBuffer"]


class ReplayBatch(NamedTuple):
    """A sampled minibatch as torch tensors. Shapes: obs, next_obs (B, *obs_shape); act (B,
    *act_shape); rew, terminated, discount (B,) float32 (rew is the n-step return R^(k),
    discount γ^k)."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    discount: torch.Tensor


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions from ``num_envs`` copies (see module docstring).

    Args:
        capacity: transitions kept (rounded up to a multiple of ``num_envs``).
        num_envs: copies written per :meth:`add`.
        obs_shape: per-copy observation shape.
        act_shape: per-copy action shape, ``()`` for Discrete.
        act_dtype: ``np.int64`` for Discrete, ``np.float32`` for Box.
        n_step: horizon n of the returns a sample carries (1: plain one-step transitions).
        gamma: discount γ used for n-step returns and ``discount``.
        obs_dtype: how observations are stored: float32, or an image space's own uint8 for a
            network that converts its input (a CNN: a quarter of the memory, the same values,
            since a byte's float is exact).
    """

    def __init__(self, capacity: int, num_envs: int, obs_shape: tuple[int, ...],
                 act_shape: tuple[int, ...] = (), act_dtype: Any = np.int64, *,
                 n_step: int = 1, gamma: float = 0.99, obs_dtype: Any = np.float32) -> None:
        if capacity < 1 or num_envs < 1 or n_step < 1:
            raise ValueError("capacity, num_envs and n_step must be >= 1")
        self.num_envs = int(num_envs)
        self.rows = -(-int(capacity) // self.num_envs)  # T: time steps kept per copy
        self.capacity = self.rows * self.num_envs
        self.n_step, self.gamma = int(n_step), float(gamma)
        T, N = self.rows, self.num_envs
        self.obs = np.zeros((T, N, *obs_shape), dtype=obs_dtype)  # (T, N, *obs_shape)
        self.next_obs = np.zeros((T, N, *obs_shape), dtype=obs_dtype)  # (T, N, *obs_shape)
        self.act = np.zeros((T, N, *act_shape), dtype=act_dtype)  # (T, N, *act_shape)
        self.rew = np.zeros((T, N), dtype=np.float32)  # (T, N)
        self.terminated = np.zeros((T, N), dtype=np.float32)  # (T, N) 1.0 = no bootstrap
        self.truncated = np.zeros((T, N), dtype=np.float32)  # (T, N) 1.0 = time limit
        self.pos = 0  # next row to write
        self.full = False
        # flat (T·N, ...) views: row-major, so flat index = t·N + i
        self._flat = {k: getattr(self, k).reshape(T * N, *getattr(self, k).shape[2:])
                      for k in ("obs", "next_obs", "act", "rew", "terminated", "truncated")}

    @classmethod
    def for_spaces(cls, capacity: int, num_envs: int, obs_space: Any, action_space: Any,
                   **kw: Any) -> ReplayBuffer:
        """A buffer shaped for Gymnasium spaces (Discrete actions → int64 ``()``)."""
        from gymnasium import spaces

        if isinstance(action_space, spaces.Discrete):
            return cls(capacity, num_envs, tuple(obs_space.shape), (), np.int64, **kw)
        return cls(capacity, num_envs, tuple(obs_space.shape), tuple(action_space.shape),
                   np.float32, **kw)

    # ------------------------------------------------------------------ writing
    @property
    def size(self) -> int:
        """Stored transitions (all copies together)."""
        return (self.rows if self.full else self.pos) * self.num_envs

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray | None = None) -> None:
        """Store one vector step: all arrays ``(N, ...)``; ``next_obs`` is the true s_{t+1}
        (``Transition.final_obs``)."""
        p = self.pos
        self.obs[p] = obs
        self.act[p] = act
        self.rew[p] = rew
        self.next_obs[p] = next_obs
        self.terminated[p] = terminated
        self.truncated[p] = 0.0 if truncated is None else truncated
        self.pos = p + 1
        if self.pos == self.rows:
            self.pos, self.full = 0, True

    # ------------------------------------------------------------------ sampling
    def sample_indices(self, shape: int | tuple[int, ...], rng: np.random.Generator
                       ) -> np.ndarray:
        """Uniform flat indices ``t·N + i`` into the stored transitions, any ``shape``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return rng.integers(0, self.size, size=shape)

    def sample(self, batch_size: int | tuple[int, ...], rng: np.random.Generator,
               device: torch.device | str | None = None) -> ReplayBatch:
        """A uniform minibatch; ``batch_size`` may be a shape such as ``(G, B)`` to draw ``G``
        minibatches in one call (tensors then lead with ``(G, B)``)."""
        return self.gather(self.sample_indices(batch_size, rng), device)

    def gather(self, idx: np.ndarray, device: torch.device | str | None = None) -> ReplayBatch:
        """The transitions at flat indices ``idx`` (any shape), n-step returns included."""
        f = self._flat
        if self.n_step == 1:
            rew = f["rew"][idx]
            nxt = idx
            discount = np.full(idx.shape, self.gamma, dtype=np.float32)
        else:
            rew, nxt, discount = self._n_step(idx)
        out = (f["obs"][idx], f["act"][idx], rew, f["next_obs"][nxt], f["terminated"][nxt],
               discount)
        tensors = [torch.from_numpy(np.ascontiguousarray(a)) for a in out]
        if device is not None and torch.device(device).type != "cpu":
            tensors = [t.to(device, non_blocking=True) for t in tensors]
        return ReplayBatch(*tensors)

    def _n_step(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R^(k), flat index of the window's last step, γ^k) for each index."""
        T, N, n = self.rows, self.num_envs, self.n_step
        t, i = np.divmod(idx, N)
        # steps stored at or after t in this copy's time line (the newest row is pos − 1)
        avail = (self.pos - 1 - t) % T + 1
        j = np.arange(n)
        rows = (t[..., None] + j) % T  # (..., n)
        flat = rows * N + i[..., None]
        ended = np.maximum(self._flat["terminated"][flat], self._flat["truncated"][flat])
        # step j is in the window if it is stored and no earlier step in the window ended
        before_end = np.concatenate(
            [np.ones((*idx.shape, 1), np.float32), np.cumprod(1.0 - ended[..., :-1], axis=-1)],
            axis=-1)
        inside = before_end * (j < avail[..., None])
        k = inside.sum(-1).astype(np.int64)  # ≥ 1: step t itself is always inside
        g = (self.gamma ** j).astype(np.float32)
        # R^(k) = Σ_{j<k} γ^j r_{t+j}
        rew = (self._flat["rew"][flat] * inside * g).sum(-1, dtype=np.float32)
        last = np.take_along_axis(flat, (k - 1)[..., None], axis=-1)[..., 0]
        discount = (self.gamma ** k).astype(np.float32)
        return rew, last, discount

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """The filled rows (not the empty preallocation) and the pointers."""
        used = self.rows if self.full else self.pos
        return {"pos": self.pos, "full": self.full, "rows": self.rows,
                "num_envs": self.num_envs, "n_step": self.n_step, "gamma": self.gamma,
                "data": {k: getattr(self, k)[:used].copy()
                         for k in ("obs", "next_obs", "act", "rew", "terminated", "truncated")}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["rows"]) != self.rows or int(state["num_envs"]) != self.num_envs:
            raise ValueError(
                f"replay state holds {state['rows']}×{state['num_envs']} rows×copies but this "
                f"buffer has {self.rows}×{self.num_envs}; resume with the saved config.")
        self.pos, self.full = int(state["pos"]), bool(state["full"])
        for k, v in state["data"].items():
            arr = getattr(self, k)
            arr[: len(v)] = v
            arr[len(v):] = 0
