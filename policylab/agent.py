"""A trained agent: predict, evaluate, save, load.

An :class:`Agent` is the policy network plus what it needs to act in the real environment: the
observation-normalization statistics it was trained with and the action bounds it rescales to.
Saving writes a checkpoint directory (see :mod:`policylab.checkpoint`); loading rebuilds the
network from ``config.json`` through the algorithm's registered ``build_policy`` and reads the
weights from safetensors — nothing is ever unpickled.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policylab import __version__, registry
from policylab import checkpoint as ckpt
from policylab.config import BaseConfig, build_config, to_jsonable
from policylab.envs import atari, make_vec
from policylab.envs.spaces import space_from_json, space_to_json
from policylab.errors import CheckpointError, ConfigError, EnvError
from policylab.nn.recurrent import is_recurrent


class Agent:
    """A policy ready to act: ``predict``, ``evaluate``, ``save``; ``policylab.load`` reads it."""

    def __init__(self, algo: str, config: BaseConfig, policy: torch.nn.Module,
                 observation_space: Any, action_space: Any, raw_action_space: Any, *,
                 env_id: str | None = None, env_factory: Callable[[], Any] | None = None,
                 normalization: dict[str, np.ndarray] | None = None, seed: int = 0) -> None:
        self.algo, self.config, self.policy = algo, config, policy.eval()
        self.observation_space, self.action_space = observation_space, action_space
        self.raw_action_space = raw_action_space
        self.env_id, self.env_factory, self.seed = env_id, env_factory, seed
        self.normalization = normalization
        self.history: list[dict[str, Any]] = []
        """Per-iteration training metrics (the rows of ``progress.csv``) when just trained."""
        self._box = hasattr(action_space, "low") and hasattr(action_space, "shape") and (
            getattr(action_space, "dtype", None) is not None
            and np.issubdtype(action_space.dtype, np.floating))

    # ------------------------------------------------------------------ acting
    def _normalize(self, obs: np.ndarray) -> np.ndarray:
        n = self.normalization
        if not n:
            return obs
        out = (obs - n["obs_mean"]) / np.sqrt(n["obs_var"] + float(n["epsilon"]))
        clip = float(n["clip"])
        return np.clip(out, -clip, clip)

    def act_normalized(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Actions in the policy's own space (Box actions in [−1, 1]) for a batch of raw obs."""
        x = torch.as_tensor(self._normalize(np.asarray(obs, dtype=np.float64)),
                            dtype=torch.float32)
        with torch.no_grad():
            a = self.policy.act(x, deterministic)
        return a.cpu().numpy()

    def act_recurrent(self, obs: np.ndarray, carry: torch.Tensor, start: torch.Tensor,
                      deterministic: bool = True) -> tuple[np.ndarray, torch.Tensor]:
        """:meth:`act_normalized` for a recurrent policy: raw obs ``(B, *obs_shape)``, the carry
        ``(B, C)`` entering this step and the episode-start flags ``(B,)`` → (actions in the
        policy's own space, the next carry)."""
        x = torch.as_tensor(self._normalize(np.asarray(obs, dtype=np.float64)),
                            dtype=torch.float32)
        a, _, carry = self.policy.act_step(x, carry, start, deterministic)
        return a.cpu().numpy(), carry

    def _carry_in(self, state: Any, episode_start: Any, batch: int, single: bool
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """The (carry, start) tensors for :meth:`predict` from the user's ``state`` and
        ``episode_start`` (None: a fresh state / no episode start)."""
        size = int(self.policy.carry_size)
        if state is None:
            carry = self.policy.initial_carry(batch)
        else:
            arr = np.asarray(state, dtype=np.float32)
            want = (size,) if single else (batch, size)
            if arr.shape != want:
                raise EnvError(
                    f"predict got a state of shape {arr.shape} but this recurrent agent needs "
                    f"{want} for this observation; pass the state the previous predict call "
                    "returned, or state=None to start a fresh episode."
                )
            carry = torch.from_numpy(arr.reshape(batch, size).copy())
        if episode_start is None:
            start = torch.zeros(batch)
        else:
            flags = np.asarray(episode_start, dtype=np.float32).reshape(-1)
            if flags.shape != (batch,):
                raise EnvError(
                    f"predict got episode_start of shape {np.shape(episode_start)} for {batch} "
                    f"observation(s); pass one flag per observation (True where it is the "
                    "first of an episode)."
                )
            start = torch.from_numpy(flags.copy())
        return carry, start

    def predict(self, obs: Any, deterministic: bool = True, *, state: Any = None,
                episode_start: Any = None) -> Any:
        """The action for one observation (or a batch), in the environment's own action space.

        Box actions are mapped from the policy's [−1, 1] to the environment's bounds and clipped,
        exactly as training did.

        A recurrent agent (``policy='gru'``/``'lstm'``) acts on a history and returns
        ``(action, state)``, as Stable-Baselines3's RecurrentPPO does::

            action, state = agent.predict(obs, state=state, episode_start=starts)

        ``state`` is the array the previous call returned (``(C,)`` for one observation,
        ``(B, C)`` for a batch; None starts fresh) and ``episode_start`` is True where ``obs``
        is the first observation of an episode (the state is then reset before acting). A
        feed-forward agent returns the action alone, or ``(action, None)`` when given a
        ``state`` or ``episode_start``.
        """
        obs = np.asarray(obs, dtype=np.float64)
        shape = tuple(self.observation_space.shape)
        single = obs.shape == shape
        if not single and obs.shape[1:] != shape:
            raise EnvError(
                f"predict got an observation of shape {obs.shape} but this agent expects "
                f"{shape} (or a batch of them); pass observations from the environment it was "
                "trained on."
            )
        batch = obs[None] if single else obs
        recurrent = is_recurrent(self.policy)
        if recurrent:
            carry, start = self._carry_in(state, episode_start, len(batch), single)
            a, carry = self.act_recurrent(batch, carry, start, deterministic)
        else:
            a = self.act_normalized(batch, deterministic)
        if self._box:
            lo, hi = self.raw_action_space.low, self.raw_action_space.high
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
                a = lo + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (hi - lo)
            a = a.astype(self.raw_action_space.dtype)
        if recurrent:
            new_state = carry.numpy()
            return (a[0], new_state[0]) if single else (a, new_state)
        if state is not None or episode_start is not None:
            return (a[0] if single else a), None
        return a[0] if single else a

    def evaluate(self, n_episodes: int = 10, seed: int | None = None, env: Any = None,
                 deterministic: bool = True, num_envs: int | None = None) -> np.ndarray:
        """Returns of ``n_episodes`` complete episodes (undiscounted), run in parallel copies.

        Each copy runs a fixed quota of episodes, so short episodes are not over-represented.
        ``env`` defaults to the one the agent was trained on.
        """
        if n_episodes < 1:
            raise ConfigError(f"n_episodes={n_episodes} is invalid; evaluate at least 1 episode.")
        target = env if env is not None else (self.env_id or self.env_factory)
        if target is None:
            raise EnvError(
                "this agent was trained on a custom environment factory that cannot be saved; "
                "pass it again with agent.evaluate(env=make_my_env)."
            )
        n = int(num_envs or min(n_episodes, 16))
        venv = make_vec(target, num_envs=n, seed=self.seed + 10_000 if seed is None else seed,
                        rescale_actions=True)
        atari.configure(venv, self.config)  # Atari: FIRE after a lost life as in training
        quota = np.full(n, n_episodes // n)
        quota[: n_episodes % n] += 1
        done_count = np.zeros(n, dtype=int)
        returns: list[float] = []
        obs = venv.reset()
        # a recurrent policy's state, reset wherever a copy starts a new episode
        carry = self.policy.initial_carry(n) if is_recurrent(self.policy) else None
        start = torch.ones(n)
        # sampled actions (deterministic=False, the random agent) come from torch's generator:
        # seed a private copy of it so the same seed gives the same returns, and leave the
        # caller's stream as it was
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.seed + 10_000 if seed is None else seed)
                while (done_count < quota).any():
                    if carry is None:
                        tr = venv.step(self.act_normalized(obs, deterministic))
                    else:
                        a, carry = self.act_recurrent(obs, carry, start, deterministic)
                        tr = venv.step(a)
                        start = torch.from_numpy((tr.terminated | tr.truncated).astype(np.float32))
                    obs = tr.obs
                    for i in np.flatnonzero(tr.episode_length > 0):
                        if done_count[i] < quota[i]:
                            returns.append(float(tr.episode_return[i]))
                            done_count[i] += 1
        finally:
            venv.close()
        return np.asarray(returns, dtype=np.float64)

    # ------------------------------------------------------------------ persistence
    def files(self) -> dict[str, bytes]:
        meta = {
            "format": ckpt.FORMAT, "policylab_version": __version__, "algo": self.algo,
            "config": to_jsonable(self.config), "seed": int(self.seed), "env_id": self.env_id,
            "observation_space": space_to_json(self.observation_space),
            "action_space": space_to_json(self.action_space),
            "raw_action_space": space_to_json(self.raw_action_space),
        }
        files = {"config.json": ckpt.encode_json(meta),
                 "policy.safetensors": ckpt.encode_tensors(self.policy.state_dict())}
        if self.normalization:
            files["normalization.npz"] = ckpt.encode_arrays(self.normalization)
        return files

    def save(self, path: str | Path) -> Path:
        """Write the agent to directory ``path`` atomically (config.json + safetensors)."""
        return ckpt.write_dir(path, self.files())

    def __repr__(self) -> str:
        return f"Agent(algo={self.algo!r}, env={self.env_id!r})"


def load(path: str | Path, env: Any = None) -> Agent:
    """Load an agent saved by :meth:`Agent.save` or a run directory of ``policylab train``.

    ``env`` (an id or factory) is needed only to evaluate an agent trained on a custom factory.
    """
    r = ckpt.CheckpointReader(path)
    meta = r.json("config.json")
    try:
        spec = registry.get(meta["algo"])
        cfg = build_config(spec.config_cls, meta["config"], algo=spec.name)
        obs_space = space_from_json(meta["observation_space"])
        act_space = space_from_json(meta["action_space"])
        raw_space = space_from_json(meta["raw_action_space"])
    except (KeyError, TypeError, ConfigError) as e:
        raise CheckpointError(
            f"checkpoint {str(r.path)!r} has an unreadable config.json ({e}); save it again."
        ) from None
    policy = spec.build_policy(cfg, obs_space, act_space)
    try:
        policy.load_state_dict(r.tensors("policy.safetensors"))
    except RuntimeError:
        raise CheckpointError(
            f"checkpoint {str(r.path)!r} holds weights that do not fit its config.json; "
            "save the agent again."
        ) from None
    norm = r.arrays("normalization.npz") if r.has("normalization.npz") else None
    return Agent(spec.name, cfg, policy, obs_space, act_space, raw_space,
                 env_id=meta.get("env_id"), env_factory=env if callable(env) else None,
                 normalization=norm, seed=int(meta.get("seed", 0)))
