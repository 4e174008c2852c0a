"""Task options written into an env id: one variant, one id, the same env everywhere."""

from __future__ import annotations

import numpy as np
import pytest

from policylab.envs import make_vec
from policylab.envs.options import split_options, with_options
from policylab.errors import EnvError


def test_options_round_trip_sorted_and_bare_words():
    s = with_options("rllab/AcrobotSwingUp-v0", {"reset_mode": "consistent", "max_torque": 3.0})
    assert s == "rllab/AcrobotSwingUp-v0?max_torque=3.0&reset_mode=consistent"
    assert split_options(s) == ("rllab/AcrobotSwingUp-v0",
                                {"max_torque": 3.0, "reset_mode": "consistent"})
    assert with_options("CartPole-v1", {}) == "CartPole-v1"
    assert with_options(s, {"max_torque": 50}) .endswith("max_torque=50&reset_mode=consistent")
    assert split_options('X-v0?a="3.0"') == ("X-v0", {"a": "3.0"})  # a string that looks numeric
    with pytest.raises(EnvError, match="cannot read the task option"):
        split_options("X-v0?novalue")


def test_a_variant_id_builds_the_variant_on_the_native_vector_path():
    v = make_vec("rllab/AcrobotSwingUp-v0?max_torque=3.0", num_envs=3, seed=0)
    assert float(v.raw_action_space.high[0]) == 3.0
    assert v.env_id == "rllab/AcrobotSwingUp-v0?max_torque=3.0"
    released = make_vec("rllab/AcrobotSwingUp-v0", num_envs=3, seed=0)
    assert float(released.raw_action_space.high[0]) == 50.0
    # the cart-pole's reset changes the first observations of the same seed
    a = make_vec("rllab/CartPoleBalancing-v0?reset_mode=consistent", num_envs=2, seed=1)
    b = make_vec("rllab/CartPoleBalancing-v0", num_envs=2, seed=1)
    oa, ob = a.reset(), b.reset()
    act = np.zeros((2, 1), dtype=np.float32)
    assert not np.array_equal(a.step(act).obs, b.step(act).obs) or not np.array_equal(oa, ob)
    with pytest.raises(EnvError, match="max_torque must be a positive"):
        make_vec("rllab/AcrobotSwingUp-v0?max_torque=0", num_envs=1)


def test_the_paper_protocol_runs_the_paper_variants_and_quick_keeps_the_released_tasks():
    from policylab.bench.protocol import load_protocol

    paper, quick = load_protocol("paper"), load_protocol("quick")
    cfg = paper.run_config("rllab/CartPoleBalancing-v0", "basic", "trpo")
    assert cfg["env"] == "rllab/CartPoleBalancing-v0?reset_mode=consistent"
    # the acrobots are the released +-50 N m model, the learners' (not the Random row's +-3)
    assert paper.run_config("rllab/AcrobotSwingUp-LS-v0", "partially-observable",
                            "trpo")["env"] == "rllab/AcrobotSwingUp-LS-v0"
    # a variant named on the command line is the run's task
    assert paper.run_config("rllab/AcrobotSwingUp-v0?max_torque=3.0", "basic",
                            "trpo")["env"] == "rllab/AcrobotSwingUp-v0?max_torque=3.0"
    # and wins over the protocol's own variant
    assert paper.run_config("rllab/CartPoleBalancing-v0?reset_mode=rllab", "basic",
                            "trpo")["env"] == "rllab/CartPoleBalancing-v0?reset_mode=rllab"
    assert quick.run_config("rllab/CartPoleBalancing-v0", "basic", "trpo")["env"] == \
        "rllab/CartPoleBalancing-v0"
    opts = cfg["options"]
    assert opts["fvp_subsample"] == 0.1 and opts["bootstrap_truncated"] is False
    ddpg = paper.run_config("rllab/CartPoleBalancing-v0", "basic", "ddpg")["options"]
    assert ddpg["actor_learning_rate"] == 1e-3
    assert ddpg["update"] == "numpy"  # the speed path, chosen before the column ran
    assert quick.run_config("rllab/CartPoleBalancing-v0", "basic",
                            "ddpg")["options"]["update"] == "numpy"  # as its store was remade


def test_the_paper_protocol_gives_cem_and_cmaes_rllabs_samples_per_iteration(tmp_path):
    from policylab.bench.protocol import load_protocol
    from policylab.errors import ConfigError

    paper, quick = load_protocol("paper"), load_protocol("quick")
    for algo in ("cem", "cmaes"):
        opts = paper.run_config("rllab/CartPoleSwingUp-v0", "basic", algo)["options"]
        assert opts["samples_per_iteration"] == 50_000 == opts["total_timesteps"] // 500
        assert quick.run_config("rllab/CartPoleSwingUp-v0", "basic",
                                algo)["options"].get("samples_per_iteration") is None
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: paper\nalgorithms:\n  cem:\n    kind: blackbox\n"
                   "    iteration: {value: episodes, source: a test}\n")
    with pytest.raises(ConfigError, match="'population'.*'samples'"):
        load_protocol(str(bad)).run_config("rllab/CartPoleSwingUp-v0", "basic", "cem")
