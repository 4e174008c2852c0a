"""The committed quick store's runs are what today's code computes for them.

``policylab bench --protocol quick`` on ``benchmarks/results/duan2016/quick.db`` finds 0 runs to
run, because every stored config hashes as the protocol's does — a promise that the stored
numbers are the ones those configs give. A change of code that moves a run's floats keeps the
hash, so only rerunning tells: a few runs of the basic sweep (seed 0, one per code path: the
cart-pole, acrobot, Box2D Mountain Car and MuJoCo envs; the batch, natural-gradient, L-BFGS and
population updates) are trained again here and must equal the store iteration for iteration.
A deliberate change of numbers reruns the store (``policylab bench ... --rerun``, or a fresh
store merged with ``tools/store_merge.py``) in the same commit.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from policylab.bench import runner
from policylab.bench.protocol import load_protocol
from policylab.bench.store import Store, config_hash

QUICK = Path(__file__).resolve().parents[2] / "benchmarks/results/duan2016/quick.db"
CP = "rllab/CartPoleBalancing-v0"
CASES = [(CP, "random"), ("rllab/AcrobotSwingUp-v0", "random"),
         ("rllab/MountainCar-v0", "random"), ("rllab/DoubleInvertedPendulum-v0", "random"),
         (CP, "reinforce"), (CP, "tnpg"), (CP, "trpo"), (CP, "rwr"), (CP, "cem")]


@pytest.mark.parametrize("task,algo", CASES)
def test_a_committed_quick_run_is_what_the_code_computes(tmp_path, task, algo):
    with Store.open(QUICK) as st:
        (rec,) = [r for r in st.runs("basic-quick")
                  if r.task == task and r.algo == algo and r.seed == 0]
        stored = [(i.timesteps, i.return_sum, i.episodes) for i in st.iterations(rec.id)]
    (plan,), _ = runner.plan_runs([task], [algo], [0], load_protocol("quick"))
    assert config_hash(plan.config) == config_hash(rec.config)  # what makes bench skip it
    out = runner.execute_run(plan.config, 0, tmp_path / "run")
    assert out["ok"], out.get("error")
    got = [(t, s, n) for _, t, s, n, _ in out["iterations"]]
    assert got == stored, f"{algo} on {task}: the committed run is not what this code computes"
    assert out["final_eval"] == rec.final_eval
