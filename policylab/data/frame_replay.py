"""Replay for stacked image observations that stores each frame once (DQN on Atari / MinAtar).

An observation ``(K, H, W)`` is the last ``K`` frames; the next one shares ``K − 1`` of them. A
buffer of full stacks (SB3's ``ReplayBuffer``) therefore holds every frame ``2K`` times (K with
``optimize_memory_usage``): 56.4 GB for a million Atari transitions. :class:`FrameReplay` keeps,
per environment copy, a ring of *slots*, one frame each:

- at the start of an episode, ``K`` *pad* slots hold the ``K`` frames of its first observation
  (zeros and the reset frame for the Atari envs; whatever they are, stored exactly);
- every transition then takes one slot holding the newest frame of its next observation
  ``s_{t+1}`` (the true final one at an episode end), with its action, reward and flags.

The transition in slot ``j`` has ``s_t`` = frames of slots ``j−K … j−1`` and ``s_{t+1}`` =
``j−K+1 … j``; it is valid while those slots are not overwritten (so stacks never cross an episode
start and never read a frame the ring has reused). Sampling is uniform over the valid
transitions. With ``n_step > 1`` a sample carries R^(k) = Σ_{j<k} γ^j r_{t+j} and γ^k, the window
stopping at the first step that ended an episode (terminated or truncated) and at the newest
stored step, exactly as :class:`policylab.data.replay.ReplayBuffer` computes them.

Memory (:meth:`FrameReplay.nbytes_for`): ``S·N·(H·W·b + a + 4 + 1 + 1)`` bytes with
``S = ⌈capacity / N⌉`` slots per copy, ``b`` the frame dtype's size (1 for uint8), ``a`` the
action's (4: int32): frame, action, reward (float32), flags, validity. A million Atari slots:
10⁶ · 7,066 B = 7.07 GB. Each episode spends ``K`` slots on its first observation, so a buffer of
capacity C holds C − K·(episodes in it) transitions (Dopamine's circular buffer pads likewise).

Checkpoints: with ``checkpoint_dir`` set, :meth:`state_dict` writes the buffer as ``.npz``
chunks of ~64 MB (only those changed since the last save are written, none for slots never
written), each to a temporary
file renamed into place, named by its SHA-256, and returns the small JSON-able index the run's
atomic checkpoint stores; files no longer named by the last two indexes are deleted. So a crash
at any point leaves the last committed checkpoint's chunks intact, and nothing is pickled.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policylab.data.replay import ReplayBatch
from policylab.errors import CheckpointError, EnvError

__all__ = ["FrameReplay"]

_TERM, _TRUNC, _TRANS = 1, 2, 4  # flag bits: terminated, truncated, a transition (not a pad)
CHUNK_BYTES = 64 << 20
"""Target size of one checkpoint chunk."""


class FrameReplay:
    """Ring buffer of frames for ``num_envs`` copies (see the module docstring).

    Args:
        capacity: slots kept (rounded up to a multiple of ``num_envs``).
        num_envs: copies written per :meth:`add`.
        obs_shape: ``(K, H, W)`` (or ``(K, H, W, C)``): K stacked frames, the newest last.
        act_shape, act_dtype: per-copy action shape and dtype (Discrete: ``()``, int32).
        obs_dtype: the frames' dtype (uint8 for images).
        n_step, gamma: the returns a sample carries (as :class:`ReplayBuffer`).
    """

    def __init__(self, capacity: int, num_envs: int, obs_shape: tuple[int, ...],
                 act_shape: tuple[int, ...] = (), act_dtype: Any = np.int32, *,
                 obs_dtype: Any = np.uint8, n_step: int = 1, gamma: float = 0.99) -> None:
        if capacity < 1 or num_envs < 1 or n_step < 1:
            raise ValueError("capacity, num_envs and n_step must be >= 1")
        self.num_envs = N = int(num_envs)
        self.stack = K = int(obs_shape[0])
        self.frame_shape = tuple(int(s) for s in obs_shape[1:])
        self.slots = S = -(-int(capacity) // N)
        if S < 2 * K + n_step:
            raise ValueError(f"capacity {capacity} is too small for {N} copies of {K}-frame "
                             f"stacks; pass at least {(2 * K + n_step) * N}")
        self.capacity = S * N
        self.n_step, self.gamma = int(n_step), float(gamma)
        self.act_shape = tuple(act_shape)
        self.frames = np.zeros((S, N, *self.frame_shape), dtype=obs_dtype)  # (S, N, H, W)
        self.act = np.zeros((S, N, *self.act_shape), dtype=act_dtype)  # (S, N, *act_shape)
        self.rew = np.zeros((S, N), dtype=np.float32)  # (S, N)
        self.flags = np.zeros((S, N), dtype=np.uint8)  # (S, N) bits _TERM | _TRUNC | _TRANS
        self.valid = np.zeros((S, N), dtype=bool)  # (S, N) a transition whose window is intact
        self.pos = np.zeros(N, dtype=np.int64)  # (N,) next slot to write, per copy
        self.written = np.zeros(N, dtype=np.int64)  # (N,) slots written so far (unbounded)
        self.starting = np.ones(N, dtype=bool)  # (N,) the next add begins an episode
        self.n_valid = 0
        self.checkpoint_dir: Path | None = None
        """Where :meth:`state_dict` writes its chunks (None: it returns the arrays)."""
        self._rows_per_chunk = max(1, CHUNK_BYTES // max(1, self.nbytes // S))
        self._dirty: set[int] = set()  # chunks written since the last state_dict
        # chunk index of the last state_dict; a chunk never written has no file (all zeros)
        self._saved: list[dict[str, Any]] = [{"file": None, "sha256": None}] * self.num_chunks
        self._kept: set[str] = set()  # files of the last two indexes

    @staticmethod
    def nbytes_for(capacity: int, num_envs: int, obs_shape: tuple[int, ...],
                   act_shape: tuple[int, ...] = (), act_itemsize: int = 4,
                   obs_itemsize: int = 1) -> int:
        """Bytes a buffer of ``capacity`` slots allocates: ``S·N·(frame + action + 4 + 1 + 1)``
        (module docstring)."""
        slots = -(-int(capacity) // int(num_envs)) * int(num_envs)
        frame = math.prod(obs_shape[1:]) * obs_itemsize
        return slots * (frame + math.prod(act_shape) * act_itemsize + 4 + 1 + 1)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays this buffer allocated."""
        return sum(a.nbytes for a in (self.frames, self.act, self.rew, self.flags, self.valid))

    @property
    def num_chunks(self) -> int:
        return -(-self.slots // self._rows_per_chunk)

    @property
    def size(self) -> int:
        """Valid transitions stored (all copies together)."""
        return self.n_valid

    def __len__(self) -> int:
        return self.n_valid

    # ------------------------------------------------------------------ writing
    def _write(self, i: int, frame: np.ndarray) -> int:
        """Put ``frame`` in copy ``i``'s next slot (a pad); invalidate what it overwrote."""
        p = int(self.pos[i])
        self._forget(p, i)
        self.frames[p, i] = frame
        self.flags[p, i] = 0
        self.pos[i] = (p + 1) % self.slots
        self.written[i] += 1
        self._dirty.add(p // self._rows_per_chunk)
        return p

    def _forget(self, p: int, i: int) -> None:
        # slot p is in the window (j−K … j) of the transitions j = p … p+K
        rows = (p + np.arange(self.stack + 1)) % self.slots
        self.n_valid -= int(self.valid[rows, i].sum())
        self.valid[rows, i] = False

    def add(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray | None = None) -> None:
        """Store one vector step, arrays ``(N, ...)`` as :meth:`ReplayBuffer.add` takes them:
        ``next_obs`` is the true s_{t+1} (``Transition.final_obs``).

        A copy whose ``obs`` does not continue its previous ``next_obs`` (an env restarted
        without reporting an end) gets its last transition marked truncated and a new episode.
        Raises :class:`EnvError` when the observations are not frame stacks that shift by one
        frame per step (``next_obs[:, :-1] == obs[:, 1:]``), which this layout relies on.
        """
        N, K = self.num_envs, self.stack
        obs, next_obs = np.asarray(obs), np.asarray(next_obs)
        if not np.array_equal(next_obs[:, :-1], obs[:, 1:]):
            raise EnvError(
                "FrameReplay needs stacked frames, newest last, that shift by one frame per "
                "step (next_obs[:, :-1] == obs[:, 1:]); these observations do not, so store "
                "them in policylab.data.ReplayBuffer instead")
        cont = np.flatnonzero(~self.starting)
        if cont.size:
            # s_t must be the stored window of the copy's previous s_{t+1}; where it is not (an
            # env restarted without an end, as a resumed run's), that episode is cut there
            # (marked truncated: it bootstraps from its stored final observation) and a new
            # one starts
            rows = (self.pos[cont, None] + np.arange(-K, 0)) % self.slots
            stored = self.frames[rows, cont[:, None]]  # (n, K, H, W)
            broken = ~(stored == obs[cont]).reshape(cont.size, -1).all(axis=1)
            for i in cont[broken]:
                self.flags[(self.pos[i] - 1) % self.slots, i] |= _TRUNC
                self.starting[i] = True
        for i in np.flatnonzero(self.starting):
            for k in range(K):
                self._write(int(i), obs[i, k])
        for i in range(N):  # one slot per copy; _forget first, as the ring reuses slots
            self._forget(int(self.pos[i]), i)
        p, cols = self.pos.copy(), np.arange(N)
        self.frames[p, cols] = next_obs[:, -1]
        self.act[p, cols] = act
        self.rew[p, cols] = rew
        term = np.asarray(terminated, dtype=bool)
        trunc = np.zeros(N, bool) if truncated is None else np.asarray(truncated, dtype=bool)
        self.flags[p, cols] = _TRANS | (term * _TERM) | (trunc * _TRUNC)
        self.valid[p, cols] = True
        self.n_valid += N
        self.pos = (p + 1) % self.slots
        self.written += 1
        self.starting = term | trunc
        self._dirty.update((p // self._rows_per_chunk).tolist())

    # ------------------------------------------------------------------ sampling
    def sample_indices(self, shape: int | tuple[int, ...], rng: np.random.Generator
                       ) -> np.ndarray:
        """Uniform flat slot indices ``j·N + i`` of valid transitions, any ``shape``
        (rejection sampling over all slots: one or two ``rng.integers`` calls)."""
        if self.n_valid == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        n, total = math.prod(shape), self.slots * self.num_envs
        flat_valid = self.valid.reshape(-1)
        got: list[np.ndarray] = []
        have = 0
        while have < n:
            need = n - have
            draw = rng.integers(0, total, size=int(need * total / self.n_valid * 1.1) + 16)
            keep = draw[flat_valid[draw]][:need]
            got.append(keep)
            have += keep.size
        return np.concatenate(got).reshape(shape)

    def sample(self, batch_size: int | tuple[int, ...], rng: np.random.Generator,
               device: torch.device | str | None = None) -> ReplayBatch:
        """A uniform minibatch (``batch_size`` may be a shape such as ``(G, B)``)."""
        return self.gather(self.sample_indices(batch_size, rng), device)

    def _stacks(self, j: np.ndarray, i: np.ndarray, offset: int) -> np.ndarray:
        """Frames of slots ``j+offset−K+1 … j+offset`` of copies ``i``: ``(..., K, H, W)``."""
        rows = (j[..., None] + offset + np.arange(1 - self.stack, 1)) % self.slots
        return self.frames[rows, i[..., None]]

    def gather(self, idx: np.ndarray, device: torch.device | str | None = None) -> ReplayBatch:
        """The transitions at flat slot indices ``idx`` (any shape; valid ones), n-step
        returns included. obs, next_obs come back in the frames' dtype (the CNN scales)."""
        idx = np.asarray(idx)
        j, i = np.divmod(idx, self.num_envs)
        if self.n_step == 1:
            last, rew = j, self.rew[j, i]
            discount = np.full(idx.shape, self.gamma, dtype=np.float32)
        else:
            last, rew, discount = self._n_step(j, i)
        obs = self._stacks(j, i, -1)
        next_obs = self._stacks(last, i, 0)
        terminated = (self.flags[last, i] & _TERM).astype(np.float32)
        act = self.act[j, i].astype(np.int64) if self.act.dtype.kind in "iu" else self.act[j, i]
        out = (obs, act, rew, next_obs, terminated, discount)
        tensors = [torch.from_numpy(np.ascontiguousarray(a)) for a in out]
        if device is not None and torch.device(device).type != "cpu":
            tensors = [t.to(device, non_blocking=True) for t in tensors]
        return ReplayBatch(*tensors)

    def _n_step(self, j: np.ndarray, i: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(slot of the window's last step, R^(k), γ^k) for transitions at slots ``j``."""
        S, n = self.slots, self.n_step
        avail = (self.pos[i] - 1 - j) % S + 1  # steps stored at or after j in this copy
        steps = np.arange(n)
        rows = (j[..., None] + steps) % S  # (..., n)
        ended = (self.flags[rows, i[..., None]] & (_TERM | _TRUNC)) > 0
        before_end = np.concatenate([np.ones((*j.shape, 1), bool),
                                     np.cumprod(~ended[..., :-1], axis=-1).astype(bool)], -1)
        inside = before_end & (steps < avail[..., None])
        k = inside.sum(-1)  # ≥ 1: step j itself
        g = (self.gamma ** steps).astype(np.float32)
        # R^(k) = Σ_{j<k} γ^j r_{t+j}
        rew = (self.rew[rows, i[..., None]] * inside * g).sum(-1, dtype=np.float32)
        last = (j + k - 1) % S
        return last, rew, (self.gamma ** k).astype(np.float32)

    # ------------------------------------------------------------------ checkpoint
    _ARRAYS = ("frames", "act", "rew", "flags", "valid")

    def _meta(self) -> dict[str, Any]:
        return {"slots": self.slots, "num_envs": self.num_envs, "stack": self.stack,
                "n_step": self.n_step, "gamma": self.gamma, "n_valid": self.n_valid,
                "pos": self.pos.tolist(), "written": self.written.tolist(),
                "starting": self.starting.tolist(), "rows_per_chunk": self._rows_per_chunk}

    def state_dict(self) -> dict[str, Any]:
        """The buffer's state: with ``checkpoint_dir``, chunk files written there and their
        index (module docstring); without, the arrays themselves."""
        meta = self._meta()
        if self.checkpoint_dir is None:
            meta["data"] = {k: getattr(self, k).copy() for k in self._ARRAYS}
            return meta
        d = Path(self.checkpoint_dir)
        d.mkdir(parents=True, exist_ok=True)
        index = list(self._saved)
        for c in sorted(self._dirty):
            rows = slice(c * self._rows_per_chunk, (c + 1) * self._rows_per_chunk)
            buf = io.BytesIO()
            np.savez(buf, **{k: getattr(self, k)[rows] for k in self._ARRAYS})
            data = buf.getvalue()
            sha = hashlib.sha256(data).hexdigest()
            name = f"chunk{c:05d}-{sha[:20]}.npz"
            if not (d / name).is_file():
                tmp = d / f".{name}.tmp"
                with open(tmp, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, d / name)
            index[c] = {"file": name, "sha256": sha}
        # keep the files of this index and of the previous one (the committed checkpoint's
        # until this one commits); anything else is a leftover
        keep = {e["file"] for e in index + self._saved if e["file"] is not None}
        for f in d.iterdir():
            if f.name.startswith("chunk") and f.name not in keep:
                f.unlink()
        self._saved, self._dirty = index, set()
        meta["chunks"] = index
        return meta

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (chunks read back from ``checkpoint_dir`` and
        checked against their SHA-256)."""
        if int(state["slots"]) != self.slots or int(state["num_envs"]) != self.num_envs or (
                int(state["stack"]) != self.stack):
            raise CheckpointError(
                f"the saved frame replay has {state['slots']}×{state['num_envs']} slots×copies "
                f"of {state['stack']}-frame stacks but this one {self.slots}×{self.num_envs} of "
                f"{self.stack}; resume with the saved config")
        if "data" in state:
            for k in self._ARRAYS:
                getattr(self, k)[...] = state["data"][k]
        else:
            d = Path(self.checkpoint_dir) if self.checkpoint_dir is not None else None
            rpc = int(state["rows_per_chunk"])
            for c, entry in enumerate(state["chunks"]):
                rows = slice(c * rpc, (c + 1) * rpc)
                if entry["file"] is None:  # never written: zeros
                    for k in self._ARRAYS:
                        getattr(self, k)[rows] = 0
                    continue
                path = None if d is None else d / entry["file"]
                if path is None or not path.is_file():
                    raise CheckpointError(
                        f"the replay chunk {entry['file']!r} is missing from "
                        f"{str(d)!r}; restore the run's replay/ directory or resume with "
                        "checkpoint_replay=False to start with an empty buffer")
                data = path.read_bytes()
                if hashlib.sha256(data).hexdigest() != entry["sha256"]:
                    raise CheckpointError(
                        f"the replay chunk {str(path)!r} was modified after it was written "
                        "(checksum mismatch); restore it or resume with checkpoint_replay=False")
                with np.load(io.BytesIO(data), allow_pickle=False) as z:
                    for k in self._ARRAYS:
                        getattr(self, k)[rows] = z[k]
            self._saved, self._dirty = list(state["chunks"]), set()
        self.n_valid = int(state["n_valid"])
        self.pos = np.asarray(state["pos"], dtype=np.int64)
        self.written = np.asarray(state["written"], dtype=np.int64)
        self.starting = np.asarray(state["starting"], dtype=bool)

    @classmethod
    def for_spaces(cls, capacity: int, num_envs: int, obs_space: Any, action_space: Any,
                   **kw: Any) -> FrameReplay:
        """A buffer shaped for an image observation space and a Discrete or Box action space."""
        from gymnasium import spaces

        if isinstance(action_space, spaces.Discrete):
            act_shape, act_dtype = (), np.int32
        else:
            act_shape, act_dtype = tuple(action_space.shape), np.float32
        return cls(capacity, num_envs, tuple(obs_space.shape), act_shape, act_dtype,
                   obs_dtype=obs_space.dtype, **kw)
