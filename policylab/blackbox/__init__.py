"""policylab.blackbox: parameter-space search, ask/tell.

- :mod:`~policylab.blackbox.params` — a flat vector view θ of any module;
- :mod:`~policylab.blackbox.population` — the deterministic policy searched over and the
  evaluation of whole populations in one batched rollout;
- :class:`CEM`, :class:`CMAES` (Hansen's ``cma``), :class:`PGPE`, :class:`NPGPE` — optimizers
  with ``ask() -> (popsize, dim)`` and ``tell(candidates, fitness)`` (fitness maximised) and
  ``state_dict()`` / ``load_state_dict()`` for checkpoints.
"""

from policylab.blackbox.cem import CEM
from policylab.blackbox.cmaes import CMAES
from policylab.blackbox.params import ParamView, get_flat, num_params, set_flat
from policylab.blackbox.pgpe import NPGPE, PGPE, centered_ranks
from policylab.blackbox.population import (
    DeterministicPolicy,
    PopulationPolicy,
    PopulationResult,
    evaluate_members,
    evaluate_population,
    fitness_stats,
    make_population_env,
)

__all__ = [
    "CEM",
    "CMAES",
    "NPGPE",
    "PGPE",
    "DeterministicPolicy",
    "ParamView",
    "PopulationPolicy",
    "PopulationResult",
    "centered_ranks",
    "evaluate_members",
    "evaluate_population",
    "fitness_stats",
    "get_flat",
    "make_population_env",
    "num_params",
    "set_flat",
]
