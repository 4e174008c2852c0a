"""Ray workers for the population methods and for recurrent rollouts: a population evaluated on
2 workers equals the local batched evaluation number for number (MLP and GRU members); a CEM run
with a worker killed mid-run is the local run; a recurrent rollout on 2 workers equals each
worker's copies run locally; a recurrent batch method trains on workers and survives a killed
one; bad input. One local Ray (2 CPUs) for the module."""

from __future__ import annotations

import os
import signal
import sys

import numpy as np
import pytest
import torch

import policylab as pl
from policylab.blackbox.params import ParamView
from policylab.blackbox.population import DeterministicPolicy, evaluate_population
from policylab.blackbox.ray_population import RayPopulation
from policylab.blackbox.recurrent_population import RecurrentDeterministicPolicy
from policylab.data.ray_sampler import RaySampler
from policylab.data.sequence import RecurrentState, SequenceBuffer, collect_sequences
from policylab.envs import make_vec
from policylab.errors import ConfigError
from policylab.nn.recurrent import RecurrentActorCritic

ray = pytest.importorskip("ray")


pytestmark = pytest.mark.usefixtures("local_ray")  # tests/conftest.py: one local Ray per module


# ----------------------------------------------------------------------------- populations
@pytest.mark.parametrize("kind", ["mlp", "gru"])
def test_two_workers_evaluate_a_population_as_the_local_env_does(kind):
    env, P, k, seed = "CartPole-v1", 7, 2, 11
    local = make_vec(env, 1, seed=0)
    obs_space, act_space = local.single_observation_space, local.single_action_space
    torch.manual_seed(0)
    policy = (DeterministicPolicy(obs_space, act_space, (8,)) if kind == "mlp" else
              RecurrentDeterministicPolicy(obs_space, act_space, "gru", rnn_hidden=6))
    rng = np.random.default_rng(0)
    pool = RayPopulation(env, policy, P, k, 2, seed=0)
    try:
        assert [s.stop - s.start for s in pool.slices] == [4, 3]  # unequal shares
        for gen in range(2):  # the second generation reuses the workers' envs and policy
            thetas = rng.normal(0, 0.5, (P, ParamView(policy).dim))
            got = pool.evaluate(thetas, seed + gen)
            venv = make_vec(env, P * k, seed=0, rescale_actions=True)
            ref = evaluate_population(venv, policy, thetas, k, seed + gen)
            np.testing.assert_array_equal(got.episode_returns, ref.episode_returns)
            np.testing.assert_array_equal(got.episode_lengths, ref.episode_lengths)
            np.testing.assert_array_equal(got.returns, ref.returns)
            assert got.steps == ref.steps and got.episode_lengths.min() >= 8
            assert len(np.unique(got.returns)) > 2  # the members differ: a real check
    finally:
        pool.close()


def test_a_killed_population_worker_is_restarted_and_the_run_is_the_local_run(tmp_path):
    killed: list[int] = []

    def kill_worker_0(run) -> None:
        if run.iteration == 2:
            pid = run.worker_pool.pids[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    kw = dict(total_timesteps=5_000, seed=3, popsize=10, elite_frac=0.2, hidden=())
    with pytest.warns(UserWarning, match="Ray population worker 0"):
        remote = pl.train("cem", "CartPole-v1", num_workers=2, run_dir=tmp_path,
                          callback=kill_worker_0, **kw)
    local = pl.train("cem", "CartPole-v1", **kw)
    cols = ("timesteps", "fitness_mean", "fitness_max", "elite_return_mean")
    assert len(remote.history) == len(local.history) > 3
    for a, b in zip(remote.history, local.history):
        assert [a[c] for c in cols] == [b[c] for c in cols]
    assert remote.history[1]["worker_restarts"] == 0
    assert remote.history[-1]["worker_restarts"] >= 1
    assert f"Ray population worker 0 (pid {killed[0]})" in (tmp_path / "events.log").read_text()
    pr, pl_ = (torch.nn.utils.parameters_to_vector(a.policy.parameters())
               for a in (remote, local))
    assert torch.equal(pr, pl_)


def test_population_bad_input_is_one_sentence(monkeypatch):
    with pytest.raises(ConfigError, match="num_workers=-1 is invalid"):
        pl.train("pgpe", "CartPole-v1", total_timesteps=100, num_workers=-1)
    with pytest.raises(ConfigError, match="num_workers=3 exceeds popsize=2"):
        pl.train("cmaes", "CartPole-v1", total_timesteps=100, num_workers=3, popsize=2)
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if not installed
    with pytest.raises(ConfigError, match=r"pip install policylab\[ray\]"):
        pl.train("cem", "CartPole-v1", total_timesteps=100, num_workers=2, popsize=4)


# ----------------------------------------------------------------------------- recurrent rollouts
def _recurrent_rollouts(venv, policy, T, n, shift):
    """Two recurrent rollouts of ``venv`` (the policy's output bias shifted in between)."""
    buf = SequenceBuffer.for_policy(T, n, venv.single_observation_space,
                                    venv.single_action_space, policy)
    state = RecurrentState(policy, n)
    out, eps = [], []

    def record(tr) -> None:
        ended = tr.episode_length > 0
        eps.extend(zip(np.flatnonzero(ended).tolist(), tr.episode_return[ended].tolist()))

    obs = venv.reset()
    for _ in range(2):
        obs = collect_sequences(venv, buf, obs, policy, state, value=True, on_transition=record)
        out.append({k: getattr(buf, k).clone() for k in
                    ("obs", "act", "logp", "rew", "terminated", "truncated", "value",
                     "next_value", "start", "carry", "critic_carry")})
        with torch.no_grad():
            policy.pi.logits.bias.add_(shift)
    return out, eps, state, obs


def test_recurrent_rollouts_on_two_workers_equal_their_local_ones():
    env, n, T, seed = "CartPole-v1", 5, 30, 7
    local = make_vec(env, n, seed=seed)
    spaces = (local.single_observation_space, local.single_action_space)
    torch.manual_seed(0)
    policy = RecurrentActorCritic(*spaces, kind="lstm", rnn_hidden=8)
    theta0 = torch.nn.utils.parameters_to_vector(policy.parameters()).detach().clone()
    sampler = RaySampler(env, local, 2, seed=seed)
    try:
        got, got_eps, state, obs = _recurrent_rollouts(sampler, policy, T, n, 0.4)
    finally:
        sampler.close()
    assert obs.shape == (n, 4) and state.carry.shape == (n, policy.carry_size)
    assert any(float(b["start"][1:].sum()) > 0 for b in got)  # episodes ended mid-rollout
    assert len(got_eps) > 3
    for j, s in enumerate(sampler.slices):  # oracle: each worker's copies run locally
        torch.nn.utils.vector_to_parameters(theta0, policy.parameters())
        torch.manual_seed(seed + 1_000_003 * (j + 1))
        venv = make_vec(env, s.stop - s.start, seed=seed + s.start)
        ref, ref_eps, ref_state, ref_obs = _recurrent_rollouts(venv, policy, T, s.stop - s.start,
                                                               0.4)
        # the trajectories are identical; the network's float outputs agree to rounding (a
        # worker process's BLAS may round a product by an ulp differently, seen on logp)
        for g, r in zip(got, ref):
            for key in r:
                exact = key in ("obs", "act", "rew", "terminated", "truncated", "start")
                tol = {"rtol": 0, "atol": 0} if exact else {"rtol": 1e-6, "atol": 1e-6}
                torch.testing.assert_close(g[key][:, s], r[key], **tol, msg=key)
        torch.testing.assert_close(state.carry[s], ref_state.carry, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(state.critic[s], ref_state.critic, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(state.start[s], ref_state.start, rtol=0, atol=0)
        np.testing.assert_array_equal(obs[s], ref_obs)
        mine = sorted((i - s.start, r) for i, r in got_eps if s.start <= i < s.stop)
        assert mine == sorted(ref_eps)


def test_recurrent_ppo_trains_on_two_workers_and_survives_a_lost_one(tmp_path):
    killed: list[int] = []

    def kill_worker_1(run) -> None:
        if run.iteration == 1:
            killed.append(run.env._venv.pids[1])
            os.kill(killed[-1], signal.SIGKILL)

    with pytest.warns(UserWarning, match="Ray rollout worker 1"):
        agent = pl.train("ppo", "CartPole-v1", total_timesteps=3 * 256, seed=2, policy="gru",
                         rnn_hidden=8, num_envs=4, num_steps=64, num_minibatches=2,
                         update_epochs=2, num_workers=2, run_dir=tmp_path,
                         callback=kill_worker_1)
    rows = agent.history
    assert [r["timesteps"] for r in rows] == [256, 512, 768]
    assert all(np.isfinite(r["episode_return_mean"]) for r in rows)
    assert rows[0]["worker_restarts"] == 0 and rows[-1]["worker_restarts"] >= 1
    assert f"Ray rollout worker 1 (pid {killed[0]})" in (tmp_path / "events.log").read_text()
    assert agent.evaluate(n_episodes=2, seed=0).shape == (2,)
