"""The Duan et al. (2016) benchmark tasks, registered with Gymnasium as ``rllab/<Task>-v0``.

``basic`` holds the native NumPy-vectorized Box2D-style tasks and their partially observable
variants; ``locomotion`` the MuJoCo tasks (imported only when one is made, so the ``mujoco``
extra stays optional); ``hierarchical`` the gather and maze tasks.
"""

from __future__ import annotations

NAMESPACE = "rllab"


def register_rllab_envs() -> None:
    """Register every ``rllab/…`` id; safe to call more than once."""
    from policylab.envs.render import pick_gl_backend
    from policylab.envs.rllab import basic, hierarchical, locomotion

    # before anything imports mujoco (it fixes its OpenGL backend then): EGL / OSMesa headless
    pick_gl_backend()
    basic.register()
    locomotion.register()
    hierarchical.register()
