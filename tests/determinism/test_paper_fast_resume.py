"""A paper-protocol run on the speed paths (closed-form gradients, RWR's and REPS's L-BFGS passes
in row blocks, the batched population with its discounted fitness and rllab's
samples-per-iteration criterion, Random's block draws), killed after 3 iterations and resumed
from its checkpoint, ends with the same parameters as an uninterrupted run (a small batch
keeps it fast)."""

from __future__ import annotations

import csv

import pytest
import torch

import policylab as pl
from policylab.bench.protocol import load_protocol
from policylab.bench.runner import _make_env

TASK = "rllab/CartPoleBalancing-v0"


class Kill(Exception):
    pass


def _kill_at_3(run) -> None:
    if run.iteration == 3:
        raise Kill


@pytest.mark.parametrize("algo", ["reinforce", "rwr", "reps", "cem", "cmaes", "random"])
def test_killed_paper_run_resumes_to_the_same_parameters(tmp_path, algo: str,
                                                         monkeypatch) -> None:
    cfg = load_protocol("paper").run_config(TASK, "basic", algo, iterations=6, batch_size=300)
    opts = dict(cfg["options"])
    if algo in ("rwr", "reps"):
        from policylab.fast import lbfgs_passes

        assert opts["fit_passes"] == "blocked"
        monkeypatch.setattr(lbfgs_passes, "BLOCK_ROWS", 128)  # 300 rows: 3 blocks, one short
    if algo in ("cem", "cmaes"):
        assert opts["fitness"] == "discounted"
        assert opts["samples_per_iteration"] == 300  # rllab's batch_size criterion
        if algo == "cem":
            opts["popsize"] = 10  # a smaller population than the paper's 100 for a fast test
        else:
            opts["hidden"] = [4]  # full covariance on the paper's 6,852 parameters is minutes
    else:
        assert opts.get("gradient", "auto") == "auto"
    env = _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"])
    full = pl.train(algo, env, seed=0, config=opts, num_threads=1)
    with pytest.raises(Kill):
        pl.train(algo, env, seed=0, config=opts, num_threads=1, run_dir=tmp_path / "r",
                 checkpoint_every=1, callback=_kill_at_3)
    assert len(list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))) == 3
    resumed = pl.train(algo, env, resume=tmp_path / "r", num_threads=1,
                       total_timesteps=int(opts["total_timesteps"]))
    assert [r[:3] for r in resumed.iteration_stats] == [r[:3] for r in full.iteration_stats]
    a, b = full.policy.state_dict(), resumed.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    if algo in ("reinforce", "rwr", "reps"):
        from policylab.nn import score

        assert score.supports(full.policy)  # the closed form ran
