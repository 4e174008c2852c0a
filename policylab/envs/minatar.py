"""MinAtar (Young & Tian 2019, arXiv:1903.03176): five Atari-like games on a 10 × 10 grid.

``import policylab`` registers ``MinAtar/{Asterix,Breakout,Freeway,Seaquest,SpaceInvaders}``
``-v0`` (all 6 actions) and ``-v1`` (each game's minimal action set) with Gymnasium, the ids
``minatar.gym.register_envs()`` would register — lazily: the entry point is a string, so the
``minatar`` package loads on the first ``gymnasium.make``, never at import.

Against ``minatar.gym.BaseEnv``, observations are channels-first ``(C, 10, 10)`` uint8 in
{0, 1} (``minatar.Environment.state()`` is ``(10, 10, C)`` bool), the layout the CNNs of
:mod:`policylab.nn.cnn` read. Game dynamics, rewards, the sticky-action probability (0.1) and
difficulty ramping are MinAtar's own defaults; no time limit is added (Freeway ends by itself
after 2,500 frames, the others on death).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policylab.errors import EnvError

GAMES = {"Asterix": "asterix", "Breakout": "breakout", "Freeway": "freeway",
         "Seaquest": "seaquest", "SpaceInvaders": "space_invaders"}
"""Gymnasium name → MinAtar's game name."""

__all__ = ["GAMES", "MinAtarEnv", "register_minatar_envs"]


class MinAtarEnv(gym.Env):
    """One MinAtar game as a ``gymnasium.Env``: obs ``(C, 10, 10)`` uint8, Discrete actions."""

    # MinAtar has no clock of its own; 15 steps per second is an Atari agent's rate (60 frames,
    # skip 4), what a recording plays at
    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, game: str, use_minimal_action_set: bool = True,
                 sticky_action_prob: float = 0.1, difficulty_ramping: bool = True,
                 render_mode: str | None = None) -> None:
        try:
            from minatar import Environment
        except ImportError:
            raise EnvError(
                "MinAtar is not installed; install it with pip install 'policylab[atari]' "
                "(or pip install minatar)") from None
        if render_mode not in (None, "rgb_array"):
            raise EnvError(f"MinAtar renders only render_mode='rgb_array', not {render_mode!r}")
        self.render_mode = render_mode
        self.game = Environment(env_name=game, sticky_action_prob=sticky_action_prob,
                                difficulty_ramping=difficulty_ramping)
        self.action_set = (list(self.game.minimal_action_set()) if use_minimal_action_set
                           else list(range(self.game.num_actions())))
        h, w, c = self.game.state_shape()
        self.action_space = spaces.Discrete(len(self.action_set))
        self.observation_space = spaces.Box(0, 1, (c, h, w), np.uint8)

    def _obs(self) -> np.ndarray:
        return np.ascontiguousarray(self.game.state().transpose(2, 0, 1), dtype=np.uint8)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.game.seed(int(seed))  # seeds the game's generator and its sticky draws
        self.game.reset()
        return self._obs(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        reward, terminal = self.game.act(self.action_set[int(action)])
        return self._obs(), float(reward), bool(terminal), False, {}

    # ------------------------------------------------------------------ exact state
    # the game's and the sticky-action wrapper's attributes, all plain numbers, lists, arrays
    # and NumPy RandomStates: ``channels`` and ``action_map`` are constants of the game
    _CONSTANT = frozenset({"channels", "action_map", "env", "env_name", "n_channels",
                           "visualized", "closed"})

    def get_state_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The game's exact state (for a resumed run): arrays and JSON-able rest, generator
        states included; :meth:`set_state_arrays` restores it."""
        arrays: dict[str, np.ndarray] = {}
        meta: dict[str, Any] = {}
        for part, obj in (("game", self.game.env), ("env", self.game)):
            fields = {}
            for k, v in vars(obj).items():
                if k in self._CONSTANT:
                    continue
                if isinstance(v, np.ndarray):
                    arrays[f"{part}.{k}"] = v.copy()
                elif isinstance(v, np.random.RandomState):
                    name, keys, pos, has_gauss, cached = v.get_state()
                    arrays[f"{part}.{k}.keys"] = keys.copy()
                    fields[k] = {"random_state": [name, int(pos), int(has_gauss), float(cached)]}
                else:
                    fields[k] = _plain(v)
            meta[part] = fields
        # Environment.seed() hands its generator to the game: one stream for sticky actions
        # and spawns, which a restore must share again
        meta["shared_random"] = self.game.env.random is self.game.random
        return arrays, meta

    def set_state_arrays(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore what :meth:`get_state_arrays` returned."""
        for part, obj in (("game", self.game.env), ("env", self.game)):
            for k, v in meta[part].items():
                if isinstance(v, dict) and "random_state" in v:
                    name, pos, has_gauss, cached = v["random_state"]
                    getattr(obj, k).set_state((name, np.asarray(arrays[f"{part}.{k}.keys"],
                                                                 np.uint32),
                                               pos, has_gauss, cached))
                else:
                    setattr(obj, k, _from_plain(v))
            prefix = f"{part}."
            for key, a in arrays.items():
                name = key[len(prefix):]
                if key.startswith(prefix) and not name.endswith(".keys"):
                    setattr(obj, name, np.array(a))
        if meta.get("shared_random"):
            self.game.env.random = self.game.random

    def render(self) -> np.ndarray | None:
        """An ``(10·s, 10·s, 3)`` uint8 picture, one colour per channel (s = 16)."""
        if self.render_mode != "rgb_array":
            return None
        state = self.game.state()  # (10, 10, C) bool
        c = state.shape[-1]
        hues = np.linspace(0.0, 1.0, c, endpoint=False)
        palette = np.stack([0.5 + 0.5 * np.cos(2 * np.pi * (hues + k / 3)) for k in range(3)],
                           axis=-1)
        img = np.zeros((*state.shape[:2], 3))
        for k in range(c):  # later channels draw over earlier ones
            img[state[..., k]] = palette[k]
        return np.kron((img * 255).astype(np.uint8), np.ones((16, 16, 1), np.uint8))


def _plain(v: Any) -> Any:
    """A game attribute as JSON: numbers, bools, None and (nested) lists of them."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if v is None or isinstance(v, str):
        return v
    if isinstance(v, (list, tuple)):
        return {"list": [_plain(x) for x in v]} if isinstance(v, tuple) else [_plain(x) for x in v]
    raise EnvError(f"MinAtar state attribute of type {type(v).__name__} cannot be saved; "
                   "checkpoint without the env state (a resumed run then starts fresh episodes)")


def _from_plain(v: Any) -> Any:
    """Inverse of :func:`_plain` (tuples were saved as ``{"list": [...]}``)."""
    if isinstance(v, dict) and "list" in v:
        return tuple(_from_plain(x) for x in v["list"])
    if isinstance(v, list):
        return [_from_plain(x) for x in v]
    return v


def register_minatar_envs() -> None:
    """Register the ten MinAtar ids (idempotent; imports nothing from minatar)."""
    for name, game in GAMES.items():
        for version, minimal in (("v0", False), ("v1", True)):
            env_id = f"MinAtar/{name}-{version}"
            if env_id in gym.registry:
                continue
            gym.register(env_id, entry_point="policylab.envs.minatar:MinAtarEnv",
                         kwargs={"game": game, "use_minimal_action_set": minimal})
