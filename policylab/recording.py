"""Watch a trained agent: one episode's frames, written as a GIF (``policylab eval RUN --gif``).

Generic over any environment that draws ``rgb_array`` frames: the episode runs through the same
:func:`~policylab.envs.make_vec` pipeline as :meth:`Agent.evaluate` (one copy, made with
``render_mode="rgb_array"``), and each frame is what the vector backend's ``render()`` (where
it has one) or its env's ``render()`` returns for that copy.
The vector env resets a finished copy within its final step, so the last frame is the state
before that step.

Atari ids are the exception: ale-py's ``AtariVectorEnv`` draws no frame, so the episode runs
through one Gymnasium game with the training preprocessing
(:func:`~policylab.envs.atari.make_recording_env`: the agent sees the same ``(4, 84, 84)``
stacks as in training) and the GIF shows the game's own screen, one frame per agent step
(``frame_skip`` emulator frames, 15 per second of game time at the default skip of 4).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from policylab.envs import atari, make_vec
from policylab.envs.render import write_gif
from policylab.errors import EnvError
from policylab.nn.recurrent import is_recurrent

DEFAULT_FPS = 30.0


class Recording(NamedTuple):
    """One recorded episode. Shapes: each frame (H, W, 3) uint8."""

    frames: list[np.ndarray]
    episode_return: float  # NaN when the episode was cut at max_steps
    steps: int
    fps: float  # the env's render_fps (DEFAULT_FPS where it states none)


def _frame(backend: Any, env_name: str) -> np.ndarray:
    """Copy 0's frame from a policylab vector backend: its own ``render()`` where it has one
    (a backend over an engine of its own, e.g. Atari's), else its env's (native or Gymnasium's
    ``SyncVectorEnv``: one frame per copy)."""
    source = backend if callable(getattr(backend, "render", None)) else getattr(backend, "env",
                                                                               None)
    try:
        frames = None if source is None or not hasattr(source, "render") else source.render()
    except NotImplementedError:  # gymnasium.vector.VectorEnv's default
        frames = None
    if isinstance(frames, (tuple, list)) and frames:
        frames = frames[0]
    arr = None if frames is None else np.asarray(frames)
    if arr is not None and arr.ndim == 4:  # (N, H, W, 3) in one array
        arr = arr[0]
    if arr is None or arr.ndim != 3 or arr.shape[2] != 3:
        raise EnvError(
            f"{env_name} gave no rgb_array frame to record; record an env that renders "
            "render_mode='rgb_array' (every policylab task and Gymnasium's own do)"
        )
    return np.ascontiguousarray(arr, dtype=np.uint8)


def record_episode(agent: Any, env: Any = None, seed: int | None = None,
                   deterministic: bool = True, max_steps: int = 1000) -> Recording:
    """Run one episode of ``agent`` (an :class:`~policylab.agent.Agent`) and keep its frames.

    ``env`` defaults to the agent's own; ``max_steps`` caps the episode (and the file size).
    Stochastic actions are drawn from a private torch generator seeded like ``evaluate``.
    """
    if max_steps < 1:
        raise EnvError(f"max_steps={max_steps} records nothing; pass at least 1")
    target = env if env is not None else (agent.env_id or agent.env_factory)
    if target is None:
        raise EnvError("this agent was trained on a custom environment factory that cannot be "
                       "saved; pass it again with env=make_my_env")
    if not isinstance(target, str):
        raise EnvError("recording needs a registered env id (it makes the env with "
                       "render_mode='rgb_array'); pass env='<id>'")
    seed = agent.seed + 10_000 if seed is None else seed
    if atari.is_atari_id(target):  # AtariVectorEnv draws nothing: one rendering game instead
        game = atari.make_recording_env(target, agent.config)
        venv = make_vec(game, num_envs=1, seed=seed, rescale_actions=True)
        fps = atari.FRAME_RATE / atari.DEFAULTS["frame_skip"]
    else:
        venv = make_vec(target, num_envs=1, seed=seed, rescale_actions=True,
                        render_mode="rgb_array")
        fps = float(getattr(getattr(venv.unwrapped.backend, "env", None), "metadata",
                            {}).get("render_fps") or DEFAULT_FPS)
    backend = venv.unwrapped.backend
    recurrent = is_recurrent(agent.policy)
    ret, steps = float("nan"), 0
    try:
        obs = venv.reset()
        frames = [_frame(backend, target)]
        carry = agent.policy.initial_carry(1) if recurrent else None
        start = torch.ones(1)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            while steps < max_steps:
                if carry is None:
                    tr = venv.step(agent.act_normalized(obs, deterministic))
                else:
                    a, carry = agent.act_recurrent(obs, carry, start, deterministic)
                    tr = venv.step(a)
                    start = torch.zeros(1)
                steps += 1
                obs = tr.obs
                if tr.episode_length[0] > 0:  # ended: the env already shows the next episode
                    ret = float(tr.episode_return[0])
                    break
                frames.append(_frame(backend, target))
    finally:
        venv.close()
    return Recording(frames, ret, steps, fps)


def write_episode_gif(agent: Any, path: str | Path, env: Any = None, seed: int | None = None,
                      deterministic: bool = True, max_steps: int = 1000) -> Recording:
    """:func:`record_episode`, then write its frames to ``path`` as a GIF at the env's rate."""
    rec = record_episode(agent, env, seed, deterministic, max_steps)
    write_gif(path, rec.frames, rec.fps)
    return rec
