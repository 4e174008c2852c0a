"""Space helpers: the supported spaces, their sizes, and a JSON form for checkpoints.

policylab supports Box and Discrete observations (Discrete ones are one-hot encoded to a float32
Box by :class:`~policylab.envs.vector.VecEnv`) and Box and Discrete actions.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policylab.errors import EnvError

SUPPORTED = (
    "policylab supports Box and Discrete observation spaces (Discrete is one-hot encoded) "
    "and Box and Discrete action spaces"
)


def check_supported(obs_space: gym.Space, action_space: gym.Space, env_id: str | None) -> None:
    """Raise :class:`EnvError` unless both spaces are Box or Discrete."""
    name = f"environment {env_id!r}" if env_id else "the environment"
    if not isinstance(obs_space, (spaces.Box, spaces.Discrete)):
        raise EnvError(
            f"{name} has an unsupported observation space {obs_space}; {SUPPORTED}, so flatten "
            "it first (e.g. gymnasium.wrappers.FlattenObservation)"
        )
    if not isinstance(action_space, (spaces.Box, spaces.Discrete)):
        raise EnvError(
            f"{name} has an unsupported action space {action_space}; {SUPPORTED}, so wrap it "
            "to expose one of those"
        )


def obs_dim(space: gym.Space) -> int:
    """Flat input size: ``prod(shape)`` for a Box, ``n`` for a Discrete (one-hot)."""
    if isinstance(space, spaces.Box):
        return int(np.prod(space.shape))
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    raise EnvError(f"unsupported observation space {space}; {SUPPORTED}")


def action_kind(space: gym.Space) -> Literal["discrete", "box"]:
    """``"discrete"`` or ``"box"``; anything else raises :class:`EnvError`."""
    if isinstance(space, spaces.Discrete):
        return "discrete"
    if isinstance(space, spaces.Box):
        return "box"
    raise EnvError(f"unsupported action space {space}; {SUPPORTED}")


def action_shape(space: gym.Space) -> tuple[int, ...]:
    """Per-copy action shape: ``()`` for Discrete, ``space.shape`` for Box."""
    return () if action_kind(space) == "discrete" else tuple(space.shape)


def _encode(x: np.ndarray) -> Any:
    # strict JSON has no inf/nan, so non-finite bounds become strings
    def enc(v: float) -> float | str:
        return float(v) if np.isfinite(v) else str(float(v))

    flat = [enc(v) for v in np.asarray(x, dtype=np.float64).ravel()]
    return flat[0] if len(set(map(str, flat))) == 1 else flat


def _decode(v: Any, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    vals = v if isinstance(v, list) else [v]
    arr = np.array([float(x) for x in vals], dtype=np.float64)
    if arr.size == 1:
        arr = np.full(shape, arr[0])
    return arr.reshape(shape).astype(dtype)


def space_to_json(space: gym.Space) -> dict[str, Any]:
    """A strict-JSON dict describing a Box or Discrete space (round-trips with space_from_json)."""
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "shape": list(space.shape),
            "dtype": np.dtype(space.dtype).name,
            "low": _encode(space.low),
            "high": _encode(space.high),
        }
    raise EnvError(f"cannot save the space {space}; {SUPPORTED}")


def space_from_json(d: dict[str, Any]) -> spaces.Box | spaces.Discrete:
    """Rebuild a space from :func:`space_to_json` output."""
    kind = d.get("type") if isinstance(d, dict) else None
    if kind == "Discrete":
        return spaces.Discrete(int(d["n"]), start=int(d.get("start", 0)))
    if kind == "Box":
        shape = tuple(int(s) for s in d["shape"])
        dtype = np.dtype(d["dtype"])
        low = _decode(d["low"], shape, dtype)
        high = _decode(d["high"], shape, dtype)
        return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    raise EnvError(
        f"cannot rebuild a space from {d!r}; expected a dict with type 'Box' or 'Discrete' as "
        "written by space_to_json"
    )
