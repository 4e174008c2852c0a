"""One file per algorithm; importing this package registers them all."""

from policylab.algos import a2c, ppo, reinforce, tnpg, trpo  # noqa: F401
