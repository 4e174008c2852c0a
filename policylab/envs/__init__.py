"""Environments: ``make_vec`` / ``make_env``, the ``VecEnv`` contract, native vectorized tasks.

Importing this package registers the native tasks with Gymnasium as ``policylab/Pendulum-v1``,
``policylab/MountainCar-v0``, ``policylab/MountainCarContinuous-v0`` and ``policylab/Acrobot-v1``,
and MinAtar's games as ``MinAtar/<Game>-v0`` / ``-v1``. Atari ids (``ALE/Pong-v5``) go to
ale-py's vector env through ``make_vec`` (:mod:`policylab.envs.atari`).
"""

from policylab.envs.classic import register_native_envs
from policylab.envs.make import make_env, make_vec
from policylab.envs.minatar import register_minatar_envs
from policylab.envs.rllab import register_rllab_envs
from policylab.envs.spaces import action_kind, action_shape, obs_dim, space_from_json, space_to_json
from policylab.envs.vector import Transition, VecEnv
from policylab.envs.wrappers import NormalizeVec

register_native_envs()
register_rllab_envs()
register_minatar_envs()  # MinAtar/<Game>-v0/-v1; minatar itself loads on first make

__all__ = [
    "NormalizeVec",
    "Transition",
    "VecEnv",
    "action_kind",
    "action_shape",
    "make_env",
    "make_vec",
    "obs_dim",
    "space_from_json",
    "space_to_json",
]
