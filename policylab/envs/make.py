"""``make_vec`` / ``make_env``: from an id, a factory or a VecEnv to a policylab VecEnv."""

from __future__ import annotations

import difflib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from policylab.envs import atari
from policylab.envs.classic import NativeVectorEnv, native_class, register_native_envs
from policylab.envs.options import split_options
from policylab.envs.spaces import check_supported
from policylab.envs.vector import NativeBackend, SyncBackend, VecEnv
from policylab.errors import EnvError

EnvLike = str | Callable[[], gym.Env] | VecEnv


def make_vec(
    env: EnvLike,
    num_envs: int = 1,
    seed: int | None = None,
    rescale_actions: bool = True,
    render_mode: str | None = None,
) -> VecEnv:
    """Build a :class:`VecEnv` of ``num_envs`` copies; copy ``i`` is seeded ``seed + i``.

    ``env`` is a Gymnasium id (ids with a native N-copy version -- CartPole-v1 / -v0, Pendulum-v1,
    MountainCar-v0, MountainCarContinuous-v0, Acrobot-v1, plain or ``policylab/``-prefixed, and
    the ``rllab/`` tasks -- use it; Atari ids such as ``ALE/Pong-v5`` ale-py's AtariVectorEnv
    with the standard preprocessing, :mod:`policylab.envs.atari`; any other id a synchronous
    vector env), a
    zero-argument callable returning a ``gymnasium.Env`` (synchronous, ``env_id`` None), or an
    existing VecEnv (returned as is). With ``rescale_actions`` Box actions live in [-1, 1].
    ``render_mode`` (ids only; e.g. ``"rgb_array"``) is passed to the env(s) made.
    """
    if isinstance(env, VecEnv):
        return env
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise EnvError(f"num_envs must be a positive integer, got {num_envs!r}; pass e.g. 8")
    register_native_envs()
    if isinstance(env, str):
        if atari.is_atari_id(env):  # ale-py's C++ AtariVectorEnv, its own preprocessing
            return atari.make_atari_vec(env, num_envs, seed)
        base, options = split_options(env)  # "ID?key=value": a variant of the task
        native = _native_vector(base)
        if native is not None:
            cls, spec = native
            backend: Any = NativeBackend(
                cls(num_envs=num_envs, max_episode_steps=spec.max_episode_steps,
                    render_mode=render_mode, **{**spec.kwargs, **options})
            )
        else:
            backend = SyncBackend([_make_registered(base, render_mode, options)
                                   for _ in range(num_envs)])
        return VecEnv(backend, env_id=env, seed=seed, rescale_actions=rescale_actions)
    if isinstance(env, gym.Env):
        if num_envs != 1:
            raise EnvError(
                f"got one gymnasium.Env instance but num_envs={num_envs}; pass a zero-argument "
                "callable that builds a fresh env (e.g. lambda: MyEnv()) so each copy is its own"
            )
        return VecEnv(SyncBackend([_checked(env)]), None, seed, rescale_actions)
    if callable(env):
        envs = [_checked(env()) for _ in range(num_envs)]
        return VecEnv(SyncBackend(envs), env_id=None, seed=seed, rescale_actions=rescale_actions)
    raise EnvError(
        f"cannot make an environment from {type(env).__name__}; pass a Gymnasium id string, a "
        "zero-argument callable returning a gymnasium.Env, or a VecEnv"
    )


def make_env(env: str | Callable[[], gym.Env] | gym.Env) -> gym.Env:
    """One plain ``gymnasium.Env`` (no vectorization, rescaling or one-hot encoding).

    Accepts a Gymnasium id (``policylab/`` ids give Gymnasium's own single env; Atari ids the
    preprocessed game, :func:`policylab.envs.atari.make_atari_env`), a zero-argument
    factory, or an env instance (returned as is); the spaces must be supported.
    """
    register_native_envs()
    if isinstance(env, str):
        if atari.is_atari_id(env):  # AtariPreprocessing + FrameStackObservation
            return atari.make_atari_env(env)
        base, options = split_options(env)
        return _make_registered(base, options=options)
    if isinstance(env, gym.Env):
        return _checked(env)
    if callable(env):
        return _checked(env())
    raise EnvError(
        f"cannot make an environment from {type(env).__name__}; pass a Gymnasium id string, a "
        "zero-argument callable returning a gymnasium.Env, or a gymnasium.Env"
    )


def _native_vector(env_id: str) -> tuple[type[NativeVectorEnv], Any] | None:
    """(class, spec) when ``env_id`` has a native N-copy implementation: the classic tasks
    (plain or ``policylab/`` ids) and any id whose ``vector_entry_point`` is a
    :class:`NativeVectorEnv` subclass (the ``rllab/`` tasks)."""
    cls = native_class(env_id)
    if cls is not None:
        return cls, gym.spec(f"policylab/{env_id.removeprefix('policylab/')}")
    if env_id not in gym.registry:
        return None
    spec = gym.spec(env_id)
    entry = spec.vector_entry_point
    if entry is None:
        return None
    try:
        creator = load_env_creator(entry) if isinstance(entry, str) else entry
    except ImportError as e:
        raise EnvError(f"{env_id!r} needs a package that is not installed ({e}); install it, "
                       "e.g. pip install 'policylab[mujoco]' for the MuJoCo tasks") from None
    if isinstance(creator, type) and issubclass(creator, NativeVectorEnv):
        return creator, spec
    return None


def _make_registered(env_id: str, render_mode: str | None = None,
                     options: dict[str, Any] | None = None) -> gym.Env:
    if env_id not in gym.registry:
        raise EnvError(_unknown_id_message(env_id))
    try:
        kwargs = dict(options or {})
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        made = gym.make(env_id, **kwargs)
    except gym.error.Error as e:  # e.g. a missing optional dependency such as mujoco
        raise EnvError(
            f"Gymnasium could not create {env_id!r} ({type(e).__name__}: {e}); install what "
            "the message asks for or choose another environment"
        ) from e
    check_supported(made.observation_space, made.action_space, env_id)
    return made


def _unknown_id_message(env_id: str) -> str:
    candidates = sorted(set(gym.registry.keys()))
    close = difflib.get_close_matches(env_id, candidates, n=3, cutoff=0.6)
    hint = f" (closest registered ids: {', '.join(repr(c) for c in close)})" if close else ""
    return (
        f"unknown environment id {env_id!r}{hint}; fix the spelling, register a custom env "
        "with gymnasium.register(id=..., entry_point=...), or pass a zero-argument callable "
        "that returns a gymnasium.Env"
    )


def _checked(made: Any) -> gym.Env:
    if not isinstance(made, gym.Env):
        raise EnvError(
            f"the environment factory returned {type(made).__name__!r} instead of a "
            "gymnasium.Env; "
            "make it return an env instance, e.g. lambda: gymnasium.make('CartPole-v1')"
        )
    check_supported(made.observation_space, made.action_space, None)
    return made
