"""CMA-ES — covariance matrix adaptation evolution strategy for policy search (Hansen &
Ostermeier 2001; Hansen 2016), through Hansen's ``cma`` package.

A full Gaussian θ ~ N(m, σ²C) over the parameters of a deterministic policy. Each iteration
draws λ candidates (all evaluated in one batched rollout), and ``cma`` moves m to the weighted
recombination of the best μ = λ/2, adapts C by the rank-one (path p_c) and rank-μ updates and σ
by cumulative step-size adaptation (CSA, path p_σ):

    m ← Σ_i w_i θ_{i:λ}
    C ← (1 − c_1 − c_μ) C + c_1 p_c p_cᵀ + c_μ Σ_i w_i y_{i:λ} y_{i:λ}ᵀ,   y = (θ − m_old)/σ
    σ ← σ · exp((c_σ/d_σ)(‖p_σ‖ / E‖N(0, I)‖ − 1))

(``cma`` itself switches σ to two-point adaptation, TPA, from 300 parameters: two of each
iteration's candidates are m ± the last mean shift and σ follows their ranks. TPA's pair is
injected into the next ``ask``, so it allows one ask per tell; rllab's batch criterion asks
several, and rllab's bundled cma 1.1.06 ran CSA at every size: ``sigma_adaptation``.)

Candidates are ranked by their mean return, or (``fitness='discounted'``) by Σ γ^t r_t from
t = 0 as in rllab's first public commit. The policy the agent acts with is m. The optimizer is
:class:`policylab.blackbox.CMAES`, which wraps ``cma.CMAEvolutionStrategy`` (not a rewrite)
and checkpoints it without pickle.
rllab's default σ_0 = 1 (Duan et al. 2016); λ defaults to ``cma``'s 4 + ⌊3 ln dim⌋.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from torch import nn

from policylab.blackbox.cmaes import CMAES
from policylab.blackbox.params import ParamView
from policylab.blackbox.population import check_no_normalization, run_search
from policylab.blackbox.recurrent_population import build_search_policy
from policylab.config import BaseConfig, in_range, one_of, positive
from policylab.errors import ConfigError
from policylab.nn.recurrent import check_recurrent_config
from policylab.registry import register
from policylab.run import Run


@dataclass
class Config(BaseConfig):
    # Ray workers evaluate the members number for number as the local env does
    speed_options: ClassVar[frozenset[str]] = frozenset({"num_workers"})
    total_timesteps: int = 1_000_000
    """Environment steps to train for (Σ episode lengths over all candidates)."""
    sigma0: float = 1.0
    """Initial step size σ_0 (rllab: 1)."""
    popsize: int | None = None
    """λ, candidates per iteration (None: cma's default 4 + ⌊3 ln dim⌋)."""
    diagonal: bool = False
    """Adapt only a diagonal covariance (sep-CMA-ES: linear cost for large policies)."""
    episodes_per_member: int = 1
    """Episodes each candidate plays; its fitness is their mean return."""
    samples_per_iteration: int | None = None
    """rllab's ``batch_size``: an iteration asks populations of ``popsize`` until their episodes
    total this many steps and updates on all members up to the one that reaches it (None: one
    population per iteration, rllab's default)."""
    sigma_adaptation: str = "auto"
    """How ``cma`` adapts σ: 'csa' (cumulative step-size adaptation, path p_σ; rllab's bundled
    cma 1.1.06), 'tpa' (two-point adaptation) or 'auto' (cma's own choice, TPA from 300
    parameters and CSA below — CSA at any size with ``samples_per_iteration``, whose several
    asks per tell TPA cannot take)."""
    fitness: str = "undiscounted"
    """What ranks the candidates: 'undiscounted' (Σ r_t of each episode) or 'discounted'
    (Σ γ^t r_t from t = 0, as rllab's first public commit 450f0f7 ranks them)."""
    gamma: float = 0.99
    """Discount γ of fitness='discounted' (unused otherwise)."""
    max_episode_steps: int | None = None
    """Cut episodes after this many steps (None: the env's own time limit)."""
    hidden: tuple[int, ...] = (8,)
    """Hidden layer sizes of the deterministic policy (() is linear; after the recurrent layer
    when policy is 'gru' or 'lstm')."""
    activation: str = "tanh"
    """Hidden activation."""
    policy: str = "mlp"
    """'mlp', or a recurrent policy 'gru' / 'lstm' fed [o_t, a_{t−1}] (the PO tasks)."""
    rnn_hidden: int = 32
    """Units of the recurrent layer (policy='gru'/'lstm'; rllab: 32)."""
    num_workers: int = 0
    """Ray workers sharing the members' evaluations (0: evaluate in this process)."""

    own_workers: ClassVar[bool] = True  # the population loop runs its own Ray workers

    def validate(self) -> None:
        super().validate()
        positive(self, "sigma0", "episodes_per_member")
        for name in ("popsize", "max_episode_steps", "samples_per_iteration"):
            if getattr(self, name) is not None:
                positive(self, name)
        one_of(self, "fitness", ("undiscounted", "discounted"))
        one_of(self, "sigma_adaptation", SIGMA_ADAPTATIONS)
        if self.sigma_adaptation == "tpa" and self.samples_per_iteration is not None:
            raise ConfigError("cmaes option sigma_adaptation='tpa' cannot run with "
                              "samples_per_iteration: TPA's mean-shift pair allows one ask per "
                              "tell; use sigma_adaptation='csa' (or 'auto'), or "
                              "samples_per_iteration=None.")
        in_range(self, "gamma", 0.0, 1.0)
        if self.fitness == "discounted" and self.num_workers != 0:
            raise ConfigError("cmaes option fitness='discounted' is not available with Ray "
                              "population workers; set num_workers=0 or fitness='undiscounted'.")
        check_no_normalization(self)
        check_recurrent_config(self)


SIGMA_ADAPTATIONS = ("auto", "csa", "tpa")


def strategy_options(sigma_adaptation: str = "auto",
                     samples_per_iteration: int | None = None) -> dict[str, Any]:
    """The ``cma`` options of ``sigma_adaptation`` (module docstring): {} where cma's own choice
    stands, else its ``AdaptSigma`` class."""
    choice = sigma_adaptation
    if choice == "auto":
        if samples_per_iteration is None:
            return {}
        choice = "csa"  # several asks per tell: TPA's injected pair would be missing
    from cma.sigma_adaptation import CMAAdaptSigmaCSA, CMAAdaptSigmaTPA

    return {"AdaptSigma": CMAAdaptSigmaCSA if choice == "csa" else CMAAdaptSigmaTPA}


def build_policy(cfg: Config, observation_space, action_space) -> nn.Module:
    return build_search_policy(cfg, observation_space, action_space)


def train(cfg: Config, run: Run) -> nn.Module:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    es = CMAES(ParamView(policy).get(), sigma0=cfg.sigma0, popsize=cfg.popsize,
               diagonal=cfg.diagonal, rng=run.np_rng,
               options=strategy_options(cfg.sigma_adaptation, cfg.samples_per_iteration))
    run.track(policy=policy, es=es)

    def metrics() -> dict[str, float]:
        return {"sigma": es.sigma, "std_mean": float(es.sigma * np.sqrt(np.diag(es.C)).mean()),
                "popsize": es.popsize}

    return run_search(run, policy, es, cfg.episodes_per_member, cfg.max_episode_steps, metrics,
                      samples_per_iteration=cfg.samples_per_iteration)


register("cmaes", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Hansen & Ostermeier 2001; Duan et al. 2016",
         summary="CMA-ES through the cma package: full-covariance Gaussian over parameters")
