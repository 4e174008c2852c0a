"""On-policy rollout storage: ``T`` steps of ``N`` environments in preallocated tensors.

``collect`` runs the policy in a vector env for ``T`` steps and fills a :class:`RolloutBuffer`;
``buffer.compute_gae`` fills advantages and value targets; ``buffer.flat()`` gives the
``(T*N, ...)`` :class:`Batch` that an update iterates over with ``buffer.minibatches``.

The vector env is duck-typed: ``venv.step(actions: np.ndarray)`` must return an object with the
fields of ``policylab.envs.vector.Transition`` (``obs, rew, terminated, truncated, final_obs,
episode_return, episode_length``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from policylab.data.returns import gae
from policylab.errors import ConfigError, EnvError

ActFn = Callable[[Tensor], tuple[Tensor, Tensor, Tensor | None]]
"""obs ``(N, *obs_shape)`` → ``(action (N, *act_shape), logp (N,), value (N,) or None)``."""

ValueFn = Callable[[Tensor], Tensor]
"""obs ``(B, *obs_shape)`` → V(obs) ``(B,)``."""


class Batch(NamedTuple):
    """A flattened rollout: every field has ``T*N`` rows (views into the buffer)."""

    obs: Tensor
    """s_t, ``(T*N, *obs_shape)`` in the buffer's ``obs_dtype`` (float32, or uint8 frames)."""
    act: Tensor
    """a_t, ``(T*N, *act_shape)``."""
    logp: Tensor
    """log π_old(a_t|s_t), ``(T*N,)``."""
    adv: Tensor
    """A_t, ``(T*N,)``."""
    v_target: Tensor
    """A_t + V_old(s_t), ``(T*N,)``."""
    value: Tensor
    """V_old(s_t), ``(T*N,)`` (for value clipping)."""

    def select(self, idx: Tensor) -> Batch:
        """The rows ``idx`` (an index tensor from :func:`minibatches`) of every field."""
        return Batch(*(take_rows(x, idx) for x in self))


def take_rows(x: Tensor, idx: Tensor | slice) -> Tensor:
    """``x[idx]`` along the first dimension, in ``x``'s memory order (an NHWC-stored rollout's
    minibatch stays NHWC). Rows are copied whole (``index_select`` on the dense rows: ~10× faster
    than advanced indexing on uint8 frames); the values are ``x[idx]``'s."""
    if not isinstance(idx, Tensor):
        return x[idx]
    if x.dim() == 4 and not x.is_contiguous() and x.is_contiguous(
            memory_format=torch.channels_last):
        return x.permute(0, 2, 3, 1).index_select(0, idx).permute(0, 3, 1, 2)
    return x.index_select(0, idx)


def minibatches(
    n: int,
    batch_size: int,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> Iterator[Tensor]:
    """Index tensors covering a random permutation of ``range(n)`` exactly once.

    Each has ``batch_size`` entries except the last, which holds the remaining
    ``n % batch_size`` when ``batch_size`` does not divide ``n``.  The permutation is drawn on
    the CPU from ``generator`` (torch's global RNG when None) and moved to ``device``.

    Raises:
        ConfigError: if ``batch_size < 1``.
    """
    if batch_size < 1:
        raise ConfigError(f"batch_size must be at least 1, got {batch_size}; pass a positive size.")
    perm = torch.randperm(n, generator=generator)
    if device is not None:
        perm = perm.to(device)
    for start in range(0, n, batch_size):
        yield perm[start : start + batch_size]


class RolloutBuffer:
    """Preallocated storage for ``T = num_steps`` steps of ``N = num_envs`` environments.

    Tensors (all on ``device``; ``(T, N)`` ones are float32, flags 0./1.):

    - ``obs`` ``(T, N, *obs_shape)`` of ``obs_dtype`` — s_t, what the policy acted on;
    - ``final_obs`` ``(T, N, *obs_shape)`` of ``obs_dtype`` — the true s_{t+1} (before
      autoreset);
    - ``act`` ``(T, N, *act_shape)`` of ``act_dtype``;
    - ``logp, rew, terminated, truncated, value, next_value, adv, v_target`` ``(T, N)``, where
      ``value[t] = V(s_t)`` and ``next_value[t] = V(final_obs_t)``.

    Observations are float32 by default. Image observations keep their own dtype with
    ``obs_dtype=torch.uint8`` (a quarter of the memory and of the bytes each minibatch moves;
    the CNN converts them per batch, :func:`policylab.nn.cnn.scaled_input`, with the same
    values as from a float32 copy), and with ``channels_last`` the ``(C, H, W)`` frames lie in
    NHWC memory order, the order the Nature CNN trains in on CPU (same logical shape and values;
    a minibatch is then read without a reordering copy). :func:`policylab.nn.cnn.rollout_storage`
    gives both for a policy. :attr:`nbytes` is the storage's size.
    """

    def __init__(
        self,
        num_steps: int,
        num_envs: int,
        obs_shape: Sequence[int],
        act_shape: Sequence[int],
        act_dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        obs_dtype: torch.dtype = torch.float32,
        channels_last: bool = False,
    ) -> None:
        if num_steps < 1 or num_envs < 1:
            raise ConfigError(
                f"a rollout needs num_steps >= 1 and num_envs >= 1, got {num_steps} and "
                f"{num_envs}; pass positive sizes."
            )
        self.num_steps = T = int(num_steps)
        self.num_envs = N = int(num_envs)
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.act_shape = tuple(int(s) for s in act_shape)
        self.device = torch.device(device)
        if channels_last and len(self.obs_shape) != 3:
            raise ConfigError(
                f"channels_last storage needs (C, H, W) observations, got shape "
                f"{self.obs_shape}; pass channels_last=False.")
        self.obs_dtype = obs_dtype
        f32 = {"dtype": torch.float32, "device": self.device}
        self.obs = self._obs_storage(channels_last)  # (T, N, *obs_shape)
        self.final_obs = self._obs_storage(channels_last)  # (T, N, *obs_shape)
        self.act = torch.zeros((T, N, *self.act_shape), dtype=act_dtype, device=self.device)
        self.logp = torch.zeros((T, N), **f32)  # (T, N)
        self.rew = torch.zeros((T, N), **f32)  # (T, N)
        self.terminated = torch.zeros((T, N), **f32)  # (T, N) 0./1.
        self.truncated = torch.zeros((T, N), **f32)  # (T, N) 0./1.
        self.value = torch.zeros((T, N), **f32)  # (T, N) V(s_t)
        self.next_value = torch.zeros((T, N), **f32)  # (T, N) V(final_obs_t)
        self.adv = torch.zeros((T, N), **f32)  # (T, N)
        self.v_target = torch.zeros((T, N), **f32)  # (T, N)

    def _obs_storage(self, channels_last: bool) -> Tensor:
        T, N = self.num_steps, self.num_envs
        kw = {"dtype": self.obs_dtype, "device": self.device}
        if not channels_last:
            return torch.zeros((T, N, *self.obs_shape), **kw)
        c, h, w = self.obs_shape
        # (T·N, H, W, C) rows seen as (T, N, C, H, W): each frame stack's bytes in NHWC order
        return torch.zeros((T * N, h, w, c), **kw).permute(0, 3, 1, 2).reshape(T, N, c, h, w)

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's tensors: ``2·T·N·prod(obs_shape)·b_obs`` for s_t and the
        final observations, ``T·N·prod(act_shape)·b_act`` for actions, ``8·T·N·4`` for the
        float32 ``(T, N)`` fields."""
        tensors = (self.obs, self.final_obs, self.act, self.logp, self.rew, self.terminated,
                   self.truncated, self.value, self.next_value, self.adv, self.v_target)
        return sum(t.numel() * t.element_size() for t in tensors)

    @classmethod
    def for_spaces(
        cls,
        num_steps: int,
        num_envs: int,
        obs_space: gym.Space,
        action_space: gym.Space,
        device: torch.device | str = "cpu",
        obs_dtype: torch.dtype = torch.float32,
        channels_last: bool = False,
    ) -> RolloutBuffer:
        """A buffer shaped for single-env spaces: Discrete actions are stored as long ``()``,
        Box actions as float32 ``action_space.shape``; observations as ``obs_dtype`` (in NHWC
        order with ``channels_last``; see the class docstring).

        Raises:
            EnvError: for an action space that is neither Discrete nor Box.
        """
        if isinstance(action_space, gym.spaces.Discrete):
            act_shape, act_dtype = (), torch.long
        elif isinstance(action_space, gym.spaces.Box):
            act_shape, act_dtype = tuple(action_space.shape), torch.float32
        else:
            raise EnvError(
                f"unsupported action space {action_space}; rollouts support Discrete and Box."
            )
        return cls(num_steps, num_envs, tuple(obs_space.shape), act_shape, act_dtype, device,
                   obs_dtype, channels_last)

    def compute_gae(self, gamma: float, gae_lambda: float) -> None:
        """Fill ``adv`` and ``v_target`` with :func:`policylab.data.returns.gae`."""
        adv, v_target = gae(
            self.rew,
            self.value,
            self.next_value,
            self.terminated,
            self.truncated,
            gamma,
            gae_lambda,
        )
        self.adv.copy_(adv)
        self.v_target.copy_(v_target)

    def flat(self) -> Batch:
        """The rollout as a :class:`Batch` of ``(T*N, ...)`` views (row ``t*N + i`` is step
        ``t`` of env ``i``)."""
        n = self.num_steps * self.num_envs
        return Batch(
            obs=self.obs.reshape(n, *self.obs_shape),
            act=self.act.reshape(n, *self.act_shape),
            logp=self.logp.reshape(n),
            adv=self.adv.reshape(n),
            v_target=self.v_target.reshape(n),
            value=self.value.reshape(n),
        )

    def minibatches(
        self, batch_size: int, generator: torch.Generator | None = None
    ) -> Iterator[Tensor]:
        """Index tensors into :meth:`flat` covering all ``T*N`` rows once, in random order
        (see :func:`minibatches`)."""
        return minibatches(self.num_steps * self.num_envs, batch_size, generator, self.device)


def collect(
    venv: Any,
    buffer: RolloutBuffer,
    obs: np.ndarray,
    act_fn: ActFn,
    value_fn: ValueFn | None = None,
    on_transition: Callable[[Any], None] | None = None,
    full_next_pass: bool = False,
) -> np.ndarray:
    """Run ``act_fn`` in ``venv`` for ``buffer.num_steps`` steps, filling ``buffer``.

    Each step: ``obs_t`` = ``obs`` in the buffer's ``obs_dtype``; ``action, logp, value =
    act_fn(obs_t)``; ``tr = venv.step(action.cpu().numpy())``; store ``obs_t, action, logp,
    value, tr.rew, tr.terminated, tr.truncated, tr.final_obs``; call ``on_transition(tr)``
    (e.g. the Run's episode statistics); continue from ``tr.obs``.  ``value`` may be None:
    with a ``value_fn`` the values V(s_t) are then computed after the loop in the same batched
    call as V(final_obs) (cheaper than a critic pass per step), without one they are zeros.

    After the loop, ``next_value`` = V(final_obs) in one batched call
    ``value_fn(final_obs.reshape(T*N, *obs_shape))``, so truncated episodes bootstrap from the
    real final observation, not from the reset one; ``value_fn=None`` (critic-free methods such
    as REINFORCE) leaves zeros.  Where ``act_fn`` gave the values and is a method of the same
    object as ``value_fn`` (``policy.act_logp``, ``policy.value``), the rows that did not end an
    episode take V(s_{t+1}) from the next step's ``value`` instead (the same values up to
    rounding; see :func:`_next_values_from_acted`); ``full_next_pass=True`` runs the definition
    above.  Everything runs under ``torch.no_grad()``.

    Args:
        venv: a vector env with ``step(actions) -> Transition``.
        buffer: storage; its ``num_envs`` must equal the env's.
        obs: the observation to act on first, ``(N, *obs_shape)`` (from ``venv.reset`` or the
            previous ``collect``).
        act_fn: ``obs (N, *obs_shape) → (action, logp (N,), value (N,) | None)``, e.g.
            ``ActorCritic.act_value``.
        value_fn: ``obs (B, *obs_shape) → (B,)``, e.g. ``ActorCritic.value``; None for zeros.
        on_transition: called with every ``Transition``.
        full_next_pass: V(final_obs) for every row in one batched call, even where the next
            step's value could be reused.

    Returns:
        The observation to act on next, ``(N, *obs_shape)`` — pass it to the next ``collect``.
    """
    if getattr(venv, "samples_remotely", False):  # Ray rollout workers (data/ray_sampler.py)
        return venv.collect_remote(buffer, act_fn, value_fn, on_transition)
    T, N, dev = buffer.num_steps, buffer.num_envs, buffer.device
    with torch.no_grad():
        if dev.type == "cpu":
            # NumPy views share the tensors' memory: a NumPy assignment per field costs ~1 µs
            # against several for a torch one, and this loop runs once per env step.
            o, fo, a, lp, v = (buffer.obs.numpy(), buffer.final_obs.numpy(), buffer.act.numpy(),
                               buffer.logp.numpy(), buffer.value.numpy())
            r, te, tu = buffer.rew.numpy(), buffer.terminated.numpy(), buffer.truncated.numpy()
            for t in range(T):
                o[t] = obs
                action, logp, value = act_fn(buffer.obs[t])
                a_np = action.numpy()
                tr = venv.step(a_np)
                a[t] = a_np
                lp[t] = logp.numpy()
                v[t] = 0.0 if value is None else value.numpy()
                r[t], te[t], tu[t], fo[t] = tr.rew, tr.terminated, tr.truncated, tr.final_obs
                if on_transition is not None:
                    on_transition(tr)
                obs = tr.obs
        else:
            for t in range(T):
                obs_t = torch.as_tensor(obs, dtype=buffer.obs_dtype, device=dev)
                action, logp, value = act_fn(obs_t)
                tr = venv.step(action.cpu().numpy())
                buffer.obs[t] = obs_t
                buffer.act[t] = action
                buffer.logp[t] = logp
                buffer.value[t] = 0.0 if value is None else value
                buffer.rew[t] = torch.as_tensor(np.asarray(tr.rew, np.float32), device=dev)
                buffer.terminated[t] = torch.as_tensor(tr.terminated.astype(np.float32), device=dev)
                buffer.truncated[t] = torch.as_tensor(tr.truncated.astype(np.float32), device=dev)
                buffer.final_obs[t] = torch.as_tensor(tr.final_obs, dtype=buffer.obs_dtype,
                                                      device=dev)
                if on_transition is not None:
                    on_transition(tr)
                obs = tr.obs
        if value_fn is None:
            buffer.next_value.zero_()
        elif value is None:
            # act_fn gave no values: V(s_t) and V(s_{t+1}) for the whole rollout in one call
            both = torch.cat([buffer.obs, buffer.final_obs]).reshape(2 * T * N, *buffer.obs_shape)
            v_both = value_fn(both).reshape(2, T, N)
            buffer.value.copy_(v_both[0])
            buffer.next_value.copy_(v_both[1])
        elif full_next_pass or not _same_module(act_fn, value_fn):
            final_obs = buffer.final_obs.reshape(T * N, *buffer.obs_shape)
            buffer.next_value.copy_(value_fn(final_obs).reshape(T, N))
        else:
            _next_values_from_acted(buffer, value_fn)
    return obs


def _same_module(act_fn: Any, value_fn: Any) -> bool:
    """Whether ``act_fn`` and ``value_fn`` are methods of one object (so the values ``act_fn``
    returns are ``value_fn``'s, e.g. ``policy.act_logp`` and ``policy.value``)."""
    owner = getattr(act_fn, "__self__", None)
    return owner is not None and owner is getattr(value_fn, "__self__", None)


def _next_values_from_acted(buffer: RolloutBuffer, value_fn: ValueFn) -> None:
    """``next_value`` = V(final_obs) with a value pass over only the rows that need one.

    Where step t did not end an episode, final_obs_t *is* s_{t+1}, the observation acted on at
    step t+1, whose V the policy gave while acting: ``next_value[t] = value[t+1]``. Only the rows
    that ended an episode (terminated or truncated: the true last observation, before the reset)
    and the rollout's last step go through ``value_fn``: on Atari ~N rows instead of T·N, ~1 s of
    Nature-CNN passes an iteration at 8 × 128. The same values as the full pass up to rounding
    (a row's value depends in its last bits on the batch it is computed in); `collect`'s
    ``full_next_pass=True`` is the definition, tested against this."""
    T, N = buffer.num_steps, buffer.num_envs
    nv = buffer.next_value
    nv[:-1] = buffer.value[1:]
    need = (buffer.terminated + buffer.truncated) > 0  # (T, N)
    need[-1] = True
    rows = need.reshape(T * N).nonzero().squeeze(1)
    final_obs = buffer.final_obs.reshape(T * N, *buffer.obs_shape)
    nv.view(T * N)[rows] = value_fn(take_rows(final_obs, rows)).reshape(-1)


class Segment(NamedTuple):
    """T steps of every env copy, stacked along time, for the methods that replay whole segments
    (ACER, PCL). Shapes: obs, final_obs (T, N, *obs_shape); act (T, N[, d]); rew, terminated,
    truncated (T, N) float32; extra (T, N, …) what the policy returned beside each action, or
    None."""

    obs: Tensor
    act: Tensor
    rew: Tensor
    terminated: Tensor
    truncated: Tensor
    final_obs: Tensor
    extra: Tensor | None


def collect_segment(venv: Any, obs: np.ndarray, T: int,
                    act_fn: Callable[[Tensor], tuple[Tensor, Tensor | None]]
                    ) -> tuple[Segment, np.ndarray]:
    """Step every copy of ``venv`` T times from ``obs``; ``act_fn(obs (N, *obs_shape) float32)``
    returns the actions and, optionally, statistics to keep per step (ACER's μ). Returns the
    segment and the next observations."""
    o, a, r, te, tr_, nx, ex = [], [], [], [], [], [], []
    with torch.no_grad():
        for _ in range(T):
            x = torch.as_tensor(obs, dtype=torch.float32)
            act, extra = act_fn(x)
            tr = venv.step(act.numpy())
            o.append(x)
            a.append(act)
            ex.append(extra)
            r.append(tr.rew)
            te.append(tr.terminated)
            tr_.append(tr.truncated)
            nx.append(tr.final_obs)
            obs = tr.obs

    def arr(xs: list[np.ndarray]) -> Tensor:  # (T, N, ...) float32
        return torch.from_numpy(np.stack(xs).astype(np.float32))

    extra = None if ex[0] is None else torch.stack(ex)
    return Segment(torch.stack(o), torch.stack(a), arr(r), arr(te), arr(tr_), arr(nx),
                   extra), obs
