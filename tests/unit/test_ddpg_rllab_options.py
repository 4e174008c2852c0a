"""DDPG's rllab options: the networks' initialisation (init='rllab') and filling the replay with
the noisy policy (warmup='policy'), against what rllab 450f0f7's DDPG does."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

import policylab as pl
from policylab.algos import ddpg
from policylab.bench.store import config_hash
from policylab.data.replay import ReplayBuffer
from policylab.errors import ConfigError
from policylab.nn.qnets import RLLAB_OUT_BOUND, DeterministicActor, EnsembleQ, rllab_init_


def _linears(actor: DeterministicActor) -> list[nn.Linear]:
    return [m for m in actor.net if isinstance(m, nn.Linear)]


def test_rllab_init_draws_lasagne_he_uniform_hidden_and_small_outputs():
    torch.manual_seed(0)
    actor, critic = DeterministicActor(11, 3, (400, 300)), EnsembleQ(11, 3, (400, 300), 1)
    rllab_init_(_linears(actor))
    rllab_init_(list(critic.layers))
    # fan-ins: actor 11 then 400, output 300; critic 11 + 3 (s, a at its input) then 400
    for layers, fan_ins in ((_linears(actor), (11, 400)), (list(critic.layers), (14, 400))):
        for layer, fan_in in zip(layers, fan_ins):
            bound = math.sqrt(3.0 / fan_in)  # Lasagne HeUniform(gain=1): std √(1/fan_in)
            w = layer.weight.detach()
            assert w.abs().max() <= bound
            assert w.abs().max() > 0.98 * bound  # uniform over the whole range
            assert float(w.std()) == pytest.approx(math.sqrt(1.0 / fan_in), rel=0.05)
            assert torch.count_nonzero(layer.bias) == 0
        out = layers[-1]
        for p in (out.weight, out.bias):
            assert p.abs().max() <= RLLAB_OUT_BOUND
            assert torch.count_nonzero(p) == p.numel()


def test_init_option_changes_the_starting_networks_only_when_asked():
    base = dict(total_timesteps=200, learning_starts=300, batch_size=16, hidden=(32, 32),
                log_interval=100)
    torch_a = pl.train("ddpg", "Pendulum-v1", seed=1, config=base, num_threads=1)
    torch_b = pl.train("ddpg", "Pendulum-v1", seed=1, config={**base, "init": "torch"},
                       num_threads=1)
    rl = pl.train("ddpg", "Pendulum-v1", seed=1, config={**base, "init": "rllab"},
                  num_threads=1)
    wa, wb, wr = (_linears(a.policy)[-1].weight for a in (torch_a, torch_b, rl))
    assert torch.equal(wa, wb)  # the default is 'torch'
    assert wr.abs().max() <= RLLAB_OUT_BOUND < wa.abs().max()


def test_policy_warmup_fills_the_replay_with_the_noisy_policy(monkeypatch):
    # without noise the warm-up's actions are μ(s) exactly; 'uniform' ones are not
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    add = ReplayBuffer.add

    def recording_add(self, obs, act, *rest, **kw):
        seen.append((np.array(obs, dtype=np.float32), np.array(act, dtype=np.float32)))
        return add(self, obs, act, *rest, **kw)

    monkeypatch.setattr(ReplayBuffer, "add", recording_add)
    base = dict(total_timesteps=50, learning_starts=60, batch_size=8, hidden=(8,),
                log_interval=50, exploration_noise=0.0, noise_type="gaussian")
    for warmup in ("policy", "uniform"):
        seen.clear()
        agent = pl.train("ddpg", "Pendulum-v1", seed=2, config={**base, "warmup": warmup},
                         num_threads=1)
        obs = torch.as_tensor(np.concatenate([o for o, _ in seen]))
        act = np.concatenate([a for _, a in seen])
        assert len(act) == 50
        mu = agent.policy(obs).detach().numpy()  # no update ran: the starting actor
        if warmup == "policy":
            np.testing.assert_allclose(act, mu, rtol=0, atol=1e-6)
        else:
            assert np.abs(act - mu).max() > 0.1


def test_the_options_are_validated_and_their_defaults_keep_stored_runs():
    with pytest.raises(ConfigError, match="init"):
        ddpg.Config(init="glorot").validate()
    with pytest.raises(ConfigError, match="warmup"):
        ddpg.Config(warmup="random").validate()
    c = {"algo": "ddpg", "env": "rllab/CartPoleBalancing-v0", "seed": 0,
         "options": {"batch_size": 32}}
    spelled = {**c, "options": {"batch_size": 32, "init": "torch", "warmup": "uniform"}}
    assert config_hash(c) == config_hash(spelled)
    assert config_hash(c) != config_hash({**c, "options": {"batch_size": 32, "init": "rllab"}})
