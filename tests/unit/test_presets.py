"""Presets: shipped as package data, every number sourced, applied under config and overrides."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import policylab as pl
from policylab import presets, registry
from policylab.cli import main
from policylab.errors import ConfigError


def test_names_are_the_shipped_files():
    assert {"duan2016-batch", "duan2016-recurrent", "duan2016-ddpg"} <= set(presets.names())


@pytest.mark.parametrize("name", presets.names())
def test_every_number_has_a_source(name):
    rows = presets.describe(name)
    assert rows, name
    missing = [k for k, v in rows.items() if v.endswith("no source given")]
    assert not missing, f"{name}: no source for {missing}"


@pytest.mark.parametrize("name", presets.names())
def test_each_preset_builds_a_valid_config_for_the_algorithms_it_names(name):
    p = presets.preset(name)
    for algo in p["applies_to"]:
        spec = registry.get(algo)
        if name == "duan2016-recurrent" and "policy" not in {
                f.name for f in dataclasses.fields(spec.config_cls)}:
            with pytest.raises(ConfigError, match=f"which {algo} has no option for"):
                presets.for_algorithm(name, algo, spec.config_cls)
            continue  # no recurrent policy in this algorithm (yet)
        opts = presets.for_algorithm(name, algo, spec.config_cls)
        cfg = pl.config.build_config(spec.config_cls, opts, algo=algo)
        for key, value in opts.items():
            got = getattr(cfg, key)
            assert (list(got) if isinstance(got, tuple) else got) == value, (algo, key)


def test_paper_numbers():
    b = presets.get("duan2016-batch", "trpo")
    assert b["hidden"] == [100, 50, 25] and b["activation"] == "tanh"
    assert b["gamma"] == 0.99 and b["gae_lambda"] == 1.0 and b["baseline"] == "linear"
    assert (b["max_kl"], b["cg_iters"], b["cg_damping"]) == (0.01, 10, 1e-5)
    assert (b["backtrack_ratio"], b["max_backtracks"]) == (0.8, 15)
    c = presets.get("duan2016-batch", "cem")
    assert (c["popsize"], c["elite_frac"], c["init_std"], c["extra_std"],
            c["extra_decay_time"]) == (100, 0.05, 1.0, 1.0, 100)
    assert presets.get("duan2016-batch", "cmaes")["sigma0"] == 1.0
    assert presets.get("duan2016-batch", "reps")["epsilon"] == 0.5
    d = presets.get("duan2016-ddpg")
    assert d["hidden"] == [400, 300] and d["activation"] == "relu"
    assert (d["reward_scale"], d["batch_size"], d["tau"]) == (0.1, 32, 0.001)
    assert (d["actor_learning_rate"], d["critic_learning_rate"]) == (1e-4, 1e-3)
    assert (d["noise_type"], d["ou_theta"], d["exploration_noise"]) == ("ou", 0.15, 0.3)
    r = presets.get("duan2016-recurrent", "trpo")
    assert r["policy"] == "gru" and r["rnn_hidden"] == 32 and r["max_kl"] == 0.01  # extends


def test_unknown_preset_is_one_sentence_with_close_names():
    with pytest.raises(ConfigError, match=r"unknown preset 'duan2016-batc'; did you mean "
                                          r"duan2016-batch"):
        presets.get("duan2016-batc")


def test_optional_keys_are_skipped_and_others_are_errors():
    cem = presets.for_algorithm("duan2016-batch", "cem", registry.get("cem").config_cls)
    assert "gae_lambda" not in cem and cem["hidden"] == [100, 50, 25] and cem["popsize"] == 100
    with pytest.raises(ConfigError, match=r"preset 'duan2016-ddpg' sets '.*', which trpo has "
                                          r"no option for; train ddpg with it\."):
        presets.for_algorithm("duan2016-ddpg", "trpo", registry.get("trpo").config_cls)


def test_train_applies_preset_under_config_and_overrides():
    agent = pl.train("cem", "CartPole-v1", total_timesteps=300, seed=0, preset="duan2016-batch",
                     config={"popsize": 6}, elite_frac=0.5, hidden=(4,), max_episode_steps=20)
    cfg = agent.config
    assert cfg.popsize == 6 and cfg.elite_frac == 0.5 and cfg.hidden == (4,)  # overrides win
    assert cfg.extra_decay_time == 100 and cfg.init_std == 1.0  # from the preset


def test_preset_key_in_a_config_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("preset: duan2016-batch\npopsize: 6\nhidden: [3]\nmax_episode_steps: 10\n")
    agent = pl.train("cem", "CartPole-v1", total_timesteps=100, config=path)
    assert agent.config.popsize == 6 and agent.config.hidden == (3,)
    assert agent.config.extra_decay_time == 100 and agent.config.elite_frac == 0.05


def test_ddpg_preset_fields_train():
    agent = pl.train("ddpg", "Pendulum-v1", total_timesteps=200, seed=0, preset="duan2016-ddpg",
                     hidden=(16, 16), learning_starts=100, log_interval=100, buffer_size=1000)
    assert agent.config.reward_scale == 0.1 and agent.config.ou_dt == 1.0
    assert np.isfinite(agent.history[-1]["q_loss"])


def test_ddpg_reward_scale_scales_the_stored_rewards():
    from policylab.algos import ddpg

    seen = {}
    real = ddpg.ReplayBuffer.add

    def spy(self, obs, act, rew, *a, **k):
        seen.setdefault("rew", []).append(np.array(rew))
        return real(self, obs, act, rew, *a, **k)

    runs = []
    for scale in (1.0, 0.1):
        seen.clear()
        ddpg.ReplayBuffer.add = spy
        try:
            agent = pl.train("ddpg", "Pendulum-v1", total_timesteps=50, seed=3, hidden=(8,),
                             learning_starts=100, log_interval=50, reward_scale=scale)
        finally:
            ddpg.ReplayBuffer.add = real
        runs.append((np.concatenate(seen["rew"]), agent.history[-1]))
    np.testing.assert_allclose(runs[1][0], 0.1 * runs[0][0], rtol=1e-6)


def test_cli_preset_flag(tmp_path, capsys):
    rc = main(["train", "cem", "CartPole-v1", "--preset", "duan2016-batch", "--popsize", "4",
               "--hidden", "4", "--total-timesteps", "100", "--max-episode-steps", "10",
               "--run-dir", str(tmp_path / "r"), "--eval-episodes", "0", "--no-progress"])
    assert rc == 0
    rc = main(["train", "cem", "CartPole-v1", "--preset", "duan2016-btach",
               "--run-dir", str(tmp_path / "s"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: unknown preset 'duan2016-btach'")
    assert "\n" not in err.strip()


def test_cli_presets_command(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in presets.names())
    assert main(["presets", "duan2016-ddpg"]) == 0
    out = capsys.readouterr().out
    assert "tau = 0.001 — rllab algos/ddpg.py soft_target_tau=0.001" in out
    assert main(["presets", "nope"]) == 2
    assert capsys.readouterr().err.startswith("error: unknown preset 'nope'")

