"""VecEnv wrappers: running observation / reward normalization.

``NormalizeVec`` keeps running moments with Chan et al.'s parallel update (exact population mean
and variance of everything seen), normalizes observations to ``(obs - mean) / sqrt(var + eps)``
and scales rewards by the running standard deviation of the discounted return
``R_t = γ R_{t-1} + r_t`` (reset to 0 where an episode ends), both clipped to ``[-clip, clip]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from policylab.envs.vector import Transition, VecEnv
from policylab.errors import ConfigError, EnvError


class RunningMoments:
    """Running mean and population variance over a stream of batches of shape ``(B, *shape)``."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean = np.zeros(shape)
        self.var = np.ones(shape)
        self.count = 0.0

    def update(self, x: np.ndarray) -> None:
        """Fold in a batch ``x (B, *shape)`` (Chan, Golub & LeVeque 1979)."""
        x = np.asarray(x, dtype=np.float64)
        n = x.shape[0]
        if n == 0:
            return
        b_mean, b_var = x.mean(axis=0), x.var(axis=0)
        if self.count == 0:
            self.mean, self.var, self.count = b_mean, b_var, float(n)
            return
        tot = self.count + n
        delta = b_mean - self.mean
        # M2 = M2_a + M2_b + δ² n_a n_b / (n_a + n_b)
        m2 = self.var * self.count + b_var * n + delta**2 * (self.count * n / tot)
        self.mean = self.mean + delta * (n / tot)
        self.var = m2 / tot
        self.count = tot


class NormalizeVec(VecEnv):
    """A VecEnv whose observations and rewards are normalized by running statistics.

    ``training=False`` freezes the statistics (evaluation). ``Transition.episode_return`` stays
    the raw return; ``final_obs`` is normalized with the same statistics as ``obs``.
    Statistics are updated with every observation returned by ``reset``/``step`` (``obs``,
    i.e. reset observations where an episode ended) and every discounted return ``R_t``.
    """

    def __init__(
        self,
        venv: VecEnv,
        obs: bool = True,
        reward: bool = True,
        gamma: float = 0.99,
        clip: float = 10.0,
        epsilon: float = 1e-8,
    ) -> None:
        # Deliberately no VecEnv.__init__: everything is delegated to venv.
        if not 0.0 <= gamma <= 1.0:
            raise ConfigError(f"NormalizeVec gamma must be in [0, 1], got {gamma}; pass e.g. 0.99")
        if not clip > 0:
            raise ConfigError(f"NormalizeVec clip must be positive, got {clip}; pass e.g. 10.0")
        if not epsilon > 0:
            raise ConfigError(f"NormalizeVec epsilon must be positive, got {epsilon}; use 1e-8")
        self.venv = venv
        self.num_envs = venv.num_envs
        self.env_id = venv.env_id
        self.raw_action_space = venv.raw_action_space
        self.single_action_space = venv.single_action_space
        self.rescale_actions = venv.rescale_actions
        inner = venv.single_observation_space
        self.norm_obs, self.norm_reward = bool(obs), bool(reward)
        self.gamma, self.clip, self.epsilon = float(gamma), float(clip), float(epsilon)
        self.single_observation_space = (
            spaces.Box(-self.clip, self.clip, inner.shape, np.float32) if self.norm_obs else inner
        )
        self.training = True
        self.obs_rms = RunningMoments(inner.shape)
        self.ret_rms = RunningMoments(())
        self._ret = np.zeros(self.num_envs)  # (N,) discounted return R_t per copy

    @property
    def unwrapped(self) -> VecEnv:
        return self.venv.unwrapped

    @property
    def backend(self) -> Any:
        return self.venv.backend

    # --- normalization -----------------------------------------------------------------------
    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """``clip((obs - mean) / sqrt(var + eps))`` as float32, with the current statistics."""
        if not self.norm_obs:
            return obs
        z = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def normalize_reward(self, rew: np.ndarray) -> np.ndarray:
        """``clip(rew / sqrt(Var[R] + eps))`` as float32, with the current statistics."""
        if not self.norm_reward:
            return rew
        z = rew / np.sqrt(self.ret_rms.var + self.epsilon)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    # --- VecEnv API --------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> np.ndarray:
        obs = self.venv.reset(seed)
        self._ret[:] = 0.0
        if self.training and self.norm_obs:
            self.obs_rms.update(obs)
        return self.normalize_obs(obs)

    def step(self, actions: np.ndarray) -> Transition:
        t = self.venv.step(actions)
        if self.training and self.norm_obs:
            self.obs_rms.update(t.obs)
        obs = self.normalize_obs(t.obs)
        final_obs = obs if t.final_obs is t.obs else self.normalize_obs(t.final_obs)
        rew = t.rew
        if self.norm_reward:
            self._ret = self._ret * self.gamma + t.rew
            if self.training:
                self.ret_rms.update(self._ret)
            rew = self.normalize_reward(t.rew)
            self._ret[t.terminated | t.truncated] = 0.0
        return t._replace(obs=obs, rew=rew, final_obs=final_obs)

    def state_dict(self) -> dict[str, np.ndarray]:
        """The statistics (and per-copy discounted returns) as float64 arrays."""
        return {
            "obs_mean": np.array(self.obs_rms.mean),
            "obs_var": np.array(self.obs_rms.var),
            "obs_count": np.array(self.obs_rms.count),
            "ret_mean": np.array(self.ret_rms.mean),
            "ret_var": np.array(self.ret_rms.var),
            "ret_count": np.array(self.ret_rms.count),
            "ret": self._ret.copy(),
        }

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        """Restore :meth:`state_dict` output."""
        expected = self.state_dict()
        for k, v in expected.items():
            if k not in d or np.shape(d[k]) != v.shape:
                raise EnvError(
                    f"NormalizeVec state entry {k!r} is missing or has shape "
                    f"{np.shape(d.get(k))} instead of {v.shape}; load a state saved from a "
                    "NormalizeVec over the same environment and num_envs"
                )
        self.obs_rms.mean = np.array(d["obs_mean"], dtype=np.float64)
        self.obs_rms.var = np.array(d["obs_var"], dtype=np.float64)
        self.obs_rms.count = float(d["obs_count"])
        self.ret_rms.mean = np.array(d["ret_mean"], dtype=np.float64)
        self.ret_rms.var = np.array(d["ret_var"], dtype=np.float64)
        self.ret_rms.count = float(d["ret_count"])
        self._ret = np.array(d["ret"], dtype=np.float64)

    def get_state(self) -> dict[str, Any] | None:
        """The inner env state plus ``"normalize/<key>"`` statistics arrays (None if no state)."""
        state = self.venv.get_state()
        if state is None:
            return None
        state.update({f"normalize/{k}": v for k, v in self.state_dict().items()})
        return state

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        """Restore :meth:`get_state` output; returns the normalized observation to act on."""
        norm = {k[10:]: v for k, v in state.items() if k.startswith("normalize/")}
        if norm:
            self.load_state_dict(norm)
        inner = {k: v for k, v in state.items() if not k.startswith("normalize/")}
        return self.normalize_obs(self.venv.set_state(inner))

    def close(self) -> None:
        self.venv.close()

    def __repr__(self) -> str:
        return f"NormalizeVec({self.venv!r}, obs={self.norm_obs}, reward={self.norm_reward})"
