"""One file per algorithm; importing this package registers them all."""

from policylab.algos import (
    a2c,  # noqa: F401
    cem,  # noqa: F401
    cmaes,  # noqa: F401
    ddpg,  # noqa: F401
    dqn,  # noqa: F401
    linear_q,  # noqa: F401
    offpac,  # noqa: F401
    pgpe,  # noqa: F401
    ppo,  # noqa: F401
    random,  # noqa: F401
    reinforce,  # noqa: F401
    reps,  # noqa: F401
    rwr,  # noqa: F401
    sac,  # noqa: F401
    td3,  # noqa: F401
    tnpg,  # noqa: F401
    trpo,  # noqa: F401
)
