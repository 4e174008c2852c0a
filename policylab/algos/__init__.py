"""One file per algorithm; importing this package registers them all."""

from policylab.algos import (  # noqa: F401
    a2c,
    cem,
    cmaes,
    pgpe,
    ppo,
    random,
    reinforce,
    reps,
    rwr,
    tnpg,
    trpo,
)
