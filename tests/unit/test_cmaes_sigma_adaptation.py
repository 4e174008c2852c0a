"""CMA-ES's sigma_adaptation: rllab's batch criterion (several asks per tell) runs at 300+
parameters, where cma's own choice, TPA, stops at the second iteration; below 300 'auto' is
'csa'; the protocols' choices."""

from __future__ import annotations

import pytest

import policylab as pl
from policylab.algos.cmaes import strategy_options
from policylab.bench.protocol import load_protocol
from policylab.blackbox.cmaes import CMAES
from policylab.errors import ConfigError

# CartPole-v1 with one hidden layer of 64: 4·64 + 64 + 64 + 1 = 385 parameters (cma: TPA ≥ 300)
BIG = {"total_timesteps": 3000, "hidden": [64], "samples_per_iteration": 1000}


def test_the_batch_criterion_runs_past_cmas_tpa_dimension() -> None:
    agent = pl.train("cmaes", "CartPole-v1", seed=0, config=BIG)
    assert len(agent.iteration_stats) >= 2  # cma's TPA raised at the second iteration's asks


def test_cmas_own_choice_cannot_take_several_asks() -> None:
    """Why 'auto' picks CSA with samples_per_iteration: TPA's injected pair is asked once."""
    import numpy as np

    es = CMAES(np.zeros(385), 1.0, rng=np.random.default_rng(0))
    for _ in range(2):
        es.tell(es.ask(), np.arange(es.popsize, dtype=float))
    es.ask()
    with pytest.raises(RuntimeError, match="Mean shift samples"):
        es.ask()
    csa = CMAES(np.zeros(385), 1.0, rng=np.random.default_rng(0),
                options=strategy_options("auto", 1000))
    for _ in range(2):
        csa.tell(csa.ask(), np.arange(csa.popsize, dtype=float))
    assert csa.ask().shape == csa.ask().shape == (csa.popsize, 385)


def test_strategy_options() -> None:
    from cma.sigma_adaptation import CMAAdaptSigmaCSA, CMAAdaptSigmaTPA

    assert strategy_options("auto", None) == {}  # cma's own choice, as before the option
    assert strategy_options("auto", 50_000) == {"AdaptSigma": CMAAdaptSigmaCSA}
    assert strategy_options("csa") == {"AdaptSigma": CMAAdaptSigmaCSA}
    assert strategy_options("tpa") == {"AdaptSigma": CMAAdaptSigmaTPA}
    with pytest.raises(ConfigError, match="sigma_adaptation='tpa' cannot run"):
        pl.train("cmaes", "CartPole-v1", config={**BIG, "sigma_adaptation": "tpa"})


def test_the_protocols_choices() -> None:
    paper = load_protocol("paper").run_config("rllab/CartPoleBalancing-v0", "basic", "cmaes")
    quick = load_protocol("quick").run_config("rllab/CartPoleBalancing-v0", "basic", "cmaes")
    assert paper["options"]["sigma_adaptation"] == "csa"  # rllab's bundled cma 1.1.06
    assert quick["options"]["sigma_adaptation"] == "auto"  # what the committed store ran


def test_below_tpas_dimension_auto_and_csa_are_the_same_run() -> None:
    """58 parameters: cma's own choice is CSA, so 'auto' and 'csa' give the same parameters."""
    import torch

    runs = [pl.train("cmaes", "CartPole-v1", seed=0, total_timesteps=3000, num_threads=1,
                     config={"sigma_adaptation": s}) for s in ("auto", "csa")]
    a, b = (r.policy.state_dict() for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    first, second = ([r[:3] for r in run.iteration_stats] for run in runs)
    assert first == second and len(first) > 2  # the same iterations (the wall times differ)
