"""The batch methods' acting pass at the paper's 100 copies (``ActorCritic.act_logp``'s torch
pass without module calls) gives the readable pass's bits: the same actions and log-densities,
the same collected batch and the same parameters after two iterations of training."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.bench.protocol import load_protocol
from policylab.bench.runner import _make_env
from policylab.data.rollout import RolloutBuffer, collect
from policylab.envs import make_vec
from policylab.nn.actor_critic import ActorCritic

TASK = "rllab/CartPoleBalancing-v0"


def reference_act_logp(self: ActorCritic, obs: torch.Tensor):
    """The readable pass: modules, the distribution object, its sample and log_prob."""
    with torch.no_grad():
        d = self.dist(obs)
        action = d.sample()
        return action, d.log_prob(action), None


def _policy(activation: str, act_dim: int = 2) -> ActorCritic:
    torch.manual_seed(3)
    obs = gym.spaces.Box(-np.inf, np.inf, (4,))
    act = gym.spaces.Box(-1.0, 1.0, (act_dim,))
    p = ActorCritic(obs, act, hidden=(100, 50, 25), activation=activation, critic=False,
                    log_std_init=-0.3)
    with torch.no_grad():  # a mean that is not ~0, so the draws' bits matter
        p.pi.mean.weight.mul_(100.0)
    return p


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_act_logp_fast_pass_is_bit_identical(activation: str) -> None:
    p = _policy(activation)
    x = torch.randn(100, 4) * 3
    torch.manual_seed(0)
    ref = [reference_act_logp(p, x) for _ in range(3)]
    torch.manual_seed(0)
    fast = [p.act_logp(x) for _ in range(3)]
    for (a0, l0, _), (a1, l1, v1) in zip(ref, fast):
        assert v1 is None
        assert a0.dtype == a1.dtype and l0.dtype == l1.dtype
        assert torch.equal(a0, a1) and torch.equal(l0, l1)
    assert not torch.equal(ref[0][0], ref[1][0])  # fresh draws each call
    # the RNG is left where the readable pass leaves it
    torch.manual_seed(0)
    reference_act_logp(p, x)
    r0 = torch.rand(3)
    torch.manual_seed(0)
    p.act_logp(x)
    assert torch.equal(r0, torch.rand(3))


def test_collected_batch_is_bit_identical(monkeypatch) -> None:
    def run(act_fn_of) -> RolloutBuffer:
        p = _policy("tanh", act_dim=1)
        venv = make_vec(TASK, num_envs=100, seed=0, rescale_actions=True)
        buf = RolloutBuffer.for_spaces(30, 100, venv.single_observation_space,
                                       venv.single_action_space)
        torch.manual_seed(1)
        obs = venv.reset(seed=0)
        collect(venv, buf, obs, act_fn_of(p))
        venv.close()
        return buf

    fast = run(lambda p: p.act_logp)
    ref = run(lambda p: (lambda o: reference_act_logp(p, o)))
    for name in ("obs", "final_obs", "act", "logp", "rew", "terminated", "truncated"):
        assert torch.equal(getattr(fast, name), getattr(ref, name)), name
    assert fast.terminated.any()  # episodes ended (and reset) inside the batch


@pytest.mark.parametrize("algo", ["trpo", "reinforce"])
def test_two_paper_iterations_give_the_same_parameters(monkeypatch, algo: str) -> None:
    cfg = load_protocol("paper").run_config(TASK, "basic", algo, iterations=2)
    opts = {**cfg["options"], "num_envs": 100, "num_steps": 20, "total_timesteps": 4000}
    env = _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"])
    fast = pl.train(algo, env, seed=0, config=opts, num_threads=1)
    monkeypatch.setattr(ActorCritic, "act_logp", reference_act_logp)
    ref = pl.train(algo, env, seed=0, config=opts, num_threads=1)
    assert len(fast.iteration_stats) == 2
    assert [r[:3] for r in fast.iteration_stats] == [r[:3] for r in ref.iteration_stats]
    a, b = fast.policy.state_dict(), ref.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
