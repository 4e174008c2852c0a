"""CEM — the cross-entropy method for policy search (Szita & Lőrincz 2006; rllab, Duan et al. 2016).

A diagonal Gaussian over the parameters θ of a deterministic policy. Each iteration draws
``popsize`` candidates, plays ``episodes_per_member`` episodes with each (all candidates in one
batched rollout), keeps the ``elite_frac`` best by mean return (``fitness='discounted'``: by
Σ γ^t r_t from t = 0, as rllab's first public commit ranks them) and refits the Gaussian to them:

    θ_i ~ N(μ, diag(s_t²)),   s_t² = σ² + σ_extra² · max(1 − t / t_decay, 0)
    μ ← mean(θ_elite),        σ ← std(θ_elite)

The policy the agent acts with is the mean μ. The optimizer is
:class:`policylab.blackbox.CEM`; defaults are rllab's (100 samples, top 5 %, init std 1,
extra std 1 decaying over 100 iterations).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from torch import nn

from policylab.blackbox.cem import CEM
from policylab.blackbox.params import ParamView
from policylab.blackbox.population import check_no_normalization, run_search
from policylab.blackbox.recurrent_population import build_search_policy
from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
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
    popsize: int = 100
    """Candidates per iteration (rllab: 100)."""
    elite_frac: float = 0.05
    """Fraction of the candidates kept as the elite (rllab: top 5 %)."""
    init_std: float = 1.0
    """Initial σ of every parameter."""
    extra_std: float = 1.0
    """σ_extra: std of the extra sampling noise, decaying linearly to 0."""
    extra_decay_time: float = 100.0
    """t_decay: iterations over which the extra variance decays to 0."""
    episodes_per_member: int = 1
    """Episodes each candidate plays; its fitness is their mean return."""
    samples_per_iteration: int | None = None
    """rllab's ``batch_size``: an iteration asks populations of ``popsize`` until their episodes
    total this many steps and updates on all members up to the one that reaches it (None: one
    population per iteration, rllab's default)."""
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
        positive(self, "popsize", "init_std", "episodes_per_member")
        non_negative(self, "extra_std", "extra_decay_time")
        in_range(self, "elite_frac", 0.0, 1.0, lo_open=True)
        for name in ("max_episode_steps", "samples_per_iteration"):
            if getattr(self, name) is not None:
                positive(self, name)
        one_of(self, "fitness", ("undiscounted", "discounted"))
        in_range(self, "gamma", 0.0, 1.0)
        if self.fitness == "discounted" and self.num_workers != 0:
            raise ConfigError("cem option fitness='discounted' is not available with Ray "
                              "population workers; set num_workers=0 or fitness='undiscounted'.")
        check_no_normalization(self)
        check_recurrent_config(self)


def build_policy(cfg: Config, observation_space, action_space) -> nn.Module:
    return build_search_policy(cfg, observation_space, action_space)


def train(cfg: Config, run: Run) -> nn.Module:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    es = CEM(ParamView(policy).get(), init_std=cfg.init_std, popsize=cfg.popsize,
             elite_frac=cfg.elite_frac, extra_std=cfg.extra_std,
             extra_decay_time=cfg.extra_decay_time, rng=run.np_rng)
    run.track(policy=policy, es=es)

    def metrics() -> dict[str, float]:
        return {"elite_return_mean": float(np.mean(es.elite_fitness)),
                "std_mean": float(es.std.mean()),
                "sampling_std_mean": float(es.sampling_std.mean())}

    return run_search(run, policy, es, cfg.episodes_per_member, cfg.max_episode_steps, metrics,
                      samples_per_iteration=cfg.samples_per_iteration)


register("cem", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Szita & Lőrincz 2006; Duan et al. 2016",
         summary="cross-entropy method: diagonal Gaussian over parameters, elite refit")
