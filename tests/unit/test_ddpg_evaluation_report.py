"""DDPG's report='evaluation' (rllab's DDPG evaluate()): each iteration, once learning has
started, reports whole episodes of μ(s) without noise on a separate env copy, kept in order
while the lengths before each sum to less than eval_samples; training is unchanged."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos import ddpg
from policylab.envs import make_vec
from policylab.errors import ConfigError
from policylab.nn.qnets import DeterministicActor

PENDULUM = dict(learning_starts=200, batch_size=16, hidden=(16,), log_interval=100,
                noise_type="ou", eval_samples=500)


def _params(agent):
    return {k: v.clone() for k, v in agent.policy.state_dict().items()}


def _same(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("lengths,total,kept", [
    ([3, 5, 2, 7], 8, 2),    # 0, 3 < 8 kept; 3 + 5 = 8 is not < 8
    ([3, 5, 2, 7], 9, 3),    # 8 < 9: the third too, 10 >= 9
    ([3, 5, 2, 7], 1, 1),    # one episode always, where there is one
    ([3, 5, 2, 7], 17, 4),   # 10 < 17 keeps the last; they sum to exactly 17
    ([3, 5, 2, 7], 100, 4),  # not enough: all
    ([], 5, 0),
])
def test_until_total_on_hand_computed_lengths(lengths, total, kept):
    assert ddpg.until_total(lengths, total) == kept


def _oracle_pendulum(actor: DeterministicActor, first_seed: int, eval_samples: int):
    """Brute force: Gymnasium's own Pendulum, one episode after another, episode j seeded
    first_seed + j, until the lengths reach eval_samples."""
    env = gym.make("Pendulum-v1")
    rets, lens = [], []
    while sum(lens) < eval_samples:
        obs, _ = env.reset(seed=first_seed + len(rets))
        ret, n, end = 0.0, 0, False
        while not end:
            a = actor(torch.as_tensor(obs[None], dtype=torch.float32)).detach().numpy()[0]
            obs, r, term, trunc, _ = env.step(2.0 * a)  # [-1, 1] -> Pendulum's [-2, 2]
            ret, n, end = ret + float(r), n + 1, term or trunc
        rets.append(ret)
        lens.append(n)
    return rets, lens


def test_recorded_returns_equal_a_brute_force_rollout_of_the_actor():
    snaps = {}

    def snapshot(run):
        actor = run.make_agent().policy
        snaps[run.iteration] = {k: v.clone() for k, v in actor.state_dict().items()}

    agent = pl.train("ddpg", "Pendulum-v1", total_timesteps=500, seed=2, report="evaluation",
                     eval_envs=1, callback=snapshot, **PENDULUM)
    stats = agent.iteration_stats
    assert len(stats) == 5
    for it in (1, 2, 3, 4, 5):
        actor = DeterministicActor(3, 1, (16,))
        actor.load_state_dict(snaps[it])
        steps, ret_sum, episodes, _ = stats[it - 1]
        if steps < PENDULUM["learning_starts"]:
            assert (ret_sum, episodes) == (0.0, 0)
            continue
        rets, lens = _oracle_pendulum(actor, ddpg.evaluation_seed(2, it),
                                      PENDULUM["eval_samples"])
        assert lens == [200, 200, 200]  # 0, 200, 400 < 500: three whole episodes
        assert episodes == 3
        assert ret_sum == float(np.asarray(rets).sum())
        row = agent.history[it - 1]
        assert row["episode_return_mean"] == float(np.mean(rets))
    # the evaluations differ from one iteration to the next (new seeds, a new actor)
    assert len({s[1] for s in stats[1:]}) == 4


def test_lockstep_rounds_keep_the_episodes_of_a_sequential_rollout():
    """Episodes of varying lengths (an untrained actor on Cart-Pole balancing): the lockstep
    rounds of evaluate_actor keep the same episodes, in the same order, as one copy playing
    them one by one."""
    env_id = "rllab/CartPoleBalancing-v0"
    torch.manual_seed(0)
    venv = make_vec(env_id, num_envs=4)
    actor = DeterministicActor(venv.single_observation_space.shape[0], 1, (16,))
    for total in (1, 25, 137, 400):
        rets, lens = ddpg.evaluate_actor(actor, venv, 77, total)
        want_r, want_l = [], []
        while sum(want_l) < total:  # brute force: one copy, one episode at a time
            one = make_vec(env_id, num_envs=1)
            obs = one.reset(seed=77 + len(want_l))
            while True:
                tr = one.step(actor(torch.as_tensor(obs)).detach().numpy())
                obs = tr.obs
                if tr.episode_length[0] > 0:
                    want_r.append(float(tr.episode_return[0]))
                    want_l.append(int(tr.episode_length[0]))
                    break
        assert lens.tolist() == want_l
        assert len(set(want_l)) > 1 or total == 1  # lengths vary: the until-total rule bites
        assert sum(want_l[:-1]) < total <= sum(want_l)
        np.testing.assert_allclose(rets, want_r, rtol=1e-6)


def test_no_episodes_before_learning_starts_and_training_is_bit_identical():
    kw = dict(total_timesteps=600, seed=1, **{**PENDULUM, "learning_starts": 300})
    trained = pl.train("ddpg", "Pendulum-v1", report="training", **kw)
    evaluated = pl.train("ddpg", "Pendulum-v1", report="evaluation", **kw)
    assert _same(_params(trained), _params(evaluated))
    ev = evaluated.iteration_stats
    assert [(s[1], s[2]) for s in ev[:2]] == [(0.0, 0), (0.0, 0)]  # steps 100, 200 < 300
    assert all(s[2] == 3 for s in ev[2:])  # from 300 steps on: 3 evaluation episodes
    # the training episodes (ended at 200, 400, 600 steps) are the report='training' ones
    tr = trained.iteration_stats
    assert [s[2] for s in tr] == [0, 1, 0, 1, 0, 1]
    for t_stats, row in zip(tr, evaluated.history):
        if t_stats[2]:
            assert row["train_return_mean"] == t_stats[1] / t_stats[2]
        else:
            assert np.isnan(row["train_return_mean"])
    assert ev[1][1] == 0.0 and tr[1][2] == 1  # iteration 2: training ended one, reported none


def test_eval_envs_sets_speed_only():
    kw = dict(total_timesteps=300, seed=0, report="evaluation", **PENDULUM)
    one = pl.train("ddpg", "Pendulum-v1", eval_envs=1, **kw).iteration_stats
    four = pl.train("ddpg", "Pendulum-v1", eval_envs=4, **kw).iteration_stats
    assert [s[2] for s in one] == [s[2] for s in four] == [0, 3, 3]
    np.testing.assert_allclose([s[1] for s in one], [s[1] for s in four], rtol=1e-5)


class _Kill(Exception):
    pass


def test_resumed_evaluation_run_equals_uninterrupted(tmp_path):
    kw = dict(report="evaluation", eval_envs=3, **PENDULUM)
    full = pl.train("ddpg", "Pendulum-v1", total_timesteps=700, seed=0, **kw)

    def kill_at_5(run):
        if run.iteration == 5:
            raise _Kill  # after logging iteration 5, before checkpointing it

    with pytest.raises(_Kill):
        pl.train("ddpg", "Pendulum-v1", total_timesteps=700, seed=0, run_dir=tmp_path / "r",
                 checkpoint_every=2, callback=kill_at_5, **kw)
    resumed = pl.train("ddpg", "Pendulum-v1", resume=tmp_path / "r", total_timesteps=700)
    assert [s[:3] for s in resumed.iteration_stats] == [s[:3] for s in full.iteration_stats]
    assert sum(s[2] for s in full.iteration_stats[4:]) == 9  # iterations 5-7 were evaluated
    assert _same(_params(full), _params(resumed))


@pytest.mark.parametrize("options,words", [
    (dict(report="evaluate"), "report must be one of 'training', 'evaluation'"),
    (dict(eval_samples=0), "eval_samples must be a finite number > 0"),
    (dict(eval_envs=-2), "eval_envs must be a finite number > 0"),
])
def test_bad_options_raise_one_sentence(options, words):
    with pytest.raises(ConfigError) as e:
        pl.train("ddpg", "Pendulum-v1", total_timesteps=100, **options)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_an_env_instance_cannot_be_evaluated_apart():
    with pytest.raises(ConfigError, match="report='evaluation' needs an environment id"):
        pl.train("ddpg", gym.make("Pendulum-v1"), total_timesteps=100, report="evaluation")
