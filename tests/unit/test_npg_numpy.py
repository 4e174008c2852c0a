"""TRPO's and TNPG's NumPy passes (``passes='numpy'``, policylab/fast/npg.py) against the
autograd definitions, on the paper's 100-50-25 tanh policy in float32: the surrogate's
gradient, the damped Fisher-vector product (double backprop), the surrogate / KL / entropy of a
moved policy, one whole step, two whole training iterations; and that a run on them is
reproducible and resumes to the same parameters."""

from __future__ import annotations

import csv

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
from policylab.algos import tnpg, trpo
from policylab.bench.protocol import load_protocol
from policylab.bench.runner import _make_env
from policylab.config import build_config
from policylab.errors import ConfigError
from policylab.fast.npg import NumpyPasses, choose_passes
from policylab.nn import ActorCritic
from policylab.optim.trust_region import (
    fisher_vector_product,
    flat_grad,
    flat_params,
    set_flat_params,
)

TASK = "rllab/CartPoleBalancing-v0"


def _batch(kind: str, n: int = 2000, seed: int = 0):
    """The paper's policy (float32) and a batch: obs, act drawn from π_old, standardized adv."""
    torch.manual_seed(seed)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (4,))
    act_space = gym.spaces.Discrete(3) if kind == "categorical" else gym.spaces.Box(-1, 1, (2,))
    policy = ActorCritic(obs_space, act_space, hidden=(100, 50, 25), critic=False,
                         log_std_init=-0.5)
    with torch.no_grad():  # an output layer away from its 0.01-gain start: sizeable gradients
        head = policy.pi.logits if kind == "categorical" else policy.pi.mean
        head.weight.mul_(50.0)
    obs = torch.randn(n, 4) * 2
    with torch.no_grad():
        act = policy.dist(obs).sample()
    adv = torch.randn(n)
    return policy, obs, act, (adv - adv.mean()) / adv.std()


def _close(got: torch.Tensor, want: torch.Tensor, tol: float = 1e-5) -> None:
    """Equal to float32 rounding: the largest deviation within ``tol`` of the vector's scale."""
    scale = float(want.abs().max())
    assert scale > 0
    err = float((got - want).abs().max())
    assert err <= tol * scale, f"max deviation {err:.3g} against scale {scale:.3g}"


@pytest.mark.parametrize("kind", ["gaussian", "categorical"])
def test_gradient_equals_autograd(kind: str) -> None:
    policy, obs, act, adv = _batch(kind)
    params = policy.actor_parameters()
    with torch.no_grad():
        old = trpo.frozen(policy.dist(obs))
    L = trpo.surrogate(policy.dist(obs).log_prob(act), old.log_prob(act), adv)
    want = flat_grad(L, params)
    fast = NumpyPasses.build(policy, obs, act, adv)
    assert fast is not None
    assert fast.surrogate_old == pytest.approx(float(L.detach()), abs=1e-6)
    _close(fast.gradient(), want)


@pytest.mark.parametrize("kind", ["gaussian", "categorical"])
@pytest.mark.parametrize("subsample", [False, True])
def test_fisher_vector_product_equals_double_backprop(kind: str, subsample: bool) -> None:
    policy, obs, act, adv = _batch(kind)
    params = policy.actor_parameters()
    obs_f = obs[torch.randperm(obs.shape[0])[:200]] if subsample else obs
    with torch.no_grad():
        old_f = trpo.frozen(policy.dist(obs_f))
    ref = fisher_vector_product(lambda: trpo.mean_kl(old_f, policy.dist(obs_f)), params, 1e-2)
    fast = NumpyPasses.build(policy, obs, act, adv)
    fast.set_fisher_rows(obs_f)
    g_before = fast.gradient().clone()  # the gradient first: F's tape must survive it
    torch.manual_seed(1)
    for _ in range(3):  # the tape is reused by every product
        v = torch.randn(fast.size)
        _close(fast.fvp(v, 1e-2), ref(v))
    assert torch.equal(fast.gradient(), g_before)


@pytest.mark.parametrize("kind", ["gaussian", "categorical"])
def test_evaluate_equals_the_torch_quantities(kind: str) -> None:
    policy, obs, act, adv = _batch(kind)
    params = policy.actor_parameters()
    with torch.no_grad():
        old = trpo.frozen(policy.dist(obs))
        logp_old = old.log_prob(act)
    fast = NumpyPasses.build(policy, obs, act, adv)
    theta0 = flat_params(params)
    torch.manual_seed(2)
    set_flat_params(params, theta0 + 0.02 * torch.randn_like(theta0))  # log σ moves too
    with torch.no_grad():
        new = policy.dist(obs)
        want = (float(trpo.surrogate(new.log_prob(act), logp_old, adv)),
                float(trpo.mean_kl(old, new)), float(new.entropy().mean()))
    got = fast.evaluate()
    assert want[1] > 1e-3  # the policy did move
    assert got.surrogate == pytest.approx(want[0], rel=1e-5, abs=1e-6)
    assert got.kl == pytest.approx(want[1], rel=1e-5)
    assert got.entropy == pytest.approx(want[2], rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("algo", [tnpg, trpo])
@pytest.mark.parametrize("kind", ["gaussian", "categorical"])
def test_one_step_lands_on_the_torch_steps_parameters(algo, kind: str) -> None:
    policy, obs, act, adv = _batch(kind)
    params = policy.actor_parameters()
    theta0 = flat_params(params)
    runs = {}
    for passes in ("torch", "numpy"):
        set_flat_params(params, theta0)
        cfg = build_config(algo.Config, {"max_kl": 0.01, "cg_damping": 1e-5, "passes": passes,
                                         "fvp_subsample": 0.5})
        torch.manual_seed(5)  # the same draw of F's rows
        stats = algo.policy_step(cfg, policy, obs, act, adv)
        runs[passes] = (flat_params(params), stats)
    (t_theta, t_stats), (n_theta, n_stats) = runs["torch"], runs["numpy"]
    assert not torch.equal(t_theta, theta0)
    _close(n_theta - theta0, t_theta - theta0, 1e-4)  # CG amplifies rounding a little
    assert n_stats.keys() == t_stats.keys()
    for k, v in t_stats.items():
        assert n_stats[k] == pytest.approx(v, rel=1e-3, abs=1e-6), k
    if algo is trpo:
        assert n_stats["accepted"] == 1.0 and n_stats["backtracks"] == t_stats["backtracks"]


def _paper_opts(algo: str, iterations: int, passes: str) -> tuple[dict, object]:
    cfg = load_protocol("paper").run_config(TASK, "basic", algo, iterations=iterations,
                                            batch_size=2000)
    opts = {**cfg["options"], "passes": passes}
    return opts, _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"])


@pytest.mark.parametrize("algo", ["tnpg", "trpo"])
def test_two_paper_iterations_follow_the_torch_passes(algo: str) -> None:
    """The paper's setting with F on the whole batch and damping 0.1: with the paper's 10% rows
    (200 here, against 6,852 parameters) and damping 1e-5, float32 CG is chaotic under rounding
    for any two paths (torch's autograd and closed-form products included: docs/algos/tnpg.md),
    so only a well-conditioned solve can show the passes' agreement."""
    runs = {}
    for passes in ("torch", "numpy"):
        opts, env = _paper_opts(algo, 2, passes)
        assert opts["fvp_subsample"] == 0.1 and opts["hidden"] == [100, 50, 25]
        opts.update(fvp_subsample=1.0, cg_damping=0.1)
        runs[passes] = pl.train(algo, env, seed=0, config=opts, num_threads=1)
    t, n = runs["torch"], runs["numpy"]
    assert len(n.iteration_stats) == 2
    a, b = t.policy.state_dict(), n.policy.state_dict()
    assert a.keys() == b.keys()
    theta_t = torch.cat([a[k].reshape(-1) for k in a])
    theta_n = torch.cat([b[k].reshape(-1) for k in b])
    assert not torch.equal(theta_t, theta_n)  # another path, another rounding
    _close(theta_n, theta_t, 1e-4)


def test_numpy_run_is_reproducible_and_resumes(tmp_path) -> None:
    class Kill(Exception):
        pass

    def kill_at_3(run) -> None:
        if run.iteration == 3:
            raise Kill

    opts, env = _paper_opts("tnpg", 5, "numpy")
    full = pl.train("tnpg", env, seed=0, config=opts, num_threads=1)
    again = pl.train("tnpg", env, seed=0, config=opts, num_threads=1)
    with pytest.raises(Kill):
        pl.train("tnpg", env, seed=0, config=opts, num_threads=1, run_dir=tmp_path / "r",
                 checkpoint_every=1, callback=kill_at_3)
    assert len(list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))) == 3
    resumed = pl.train("tnpg", env, resume=tmp_path / "r", num_threads=1,
                       total_timesteps=int(opts["total_timesteps"]))
    ref = full.policy.state_dict()
    for other in (again, resumed):
        assert [r[:3] for r in other.iteration_stats] == [r[:3] for r in full.iteration_stats]
        got = other.policy.state_dict()
        assert all(torch.equal(ref[k], got[k]) for k in ref)


def test_where_the_numpy_passes_apply() -> None:
    policy, obs, act, adv = _batch("gaussian", n=50)
    numpy_cfg = build_config(tnpg.Config, {"passes": "numpy"})
    assert choose_passes(build_config(tnpg.Config, {}), policy, obs, act, adv) is None
    assert choose_passes(numpy_cfg, policy, obs, act, adv) is not None
    # float64 weights, a recurrent policy's sequence batch: the torch passes
    assert choose_passes(numpy_cfg, policy.to(torch.float64), obs.double(), act.double(),
                         adv.double()) is None
    assert choose_passes(numpy_cfg, policy, object(), act, adv) is None
    with pytest.raises(ConfigError, match="passes='numpy'.*fvp='auto'"):
        build_config(trpo.Config, {"passes": "numpy", "fvp": "autograd"})
    with pytest.raises(ConfigError, match="passes"):
        build_config(tnpg.Config, {"passes": "jax"})
    assert "passes" in trpo.Config.speed_options and "passes" in tnpg.Config.speed_options


def test_protocols_choose_the_passes_as_recorded() -> None:
    paper, quick = load_protocol("paper"), load_protocol("quick")
    assert paper.run_config(TASK, "basic", "tnpg")["options"]["passes"] == "numpy"
    # TRPO's paper column started on the torch passes; the quick store ran them too
    assert paper.run_config(TASK, "basic", "trpo")["options"].get("passes", "torch") == "torch"
    assert quick.run_config(TASK, "basic", "tnpg")["options"]["passes"] == "torch"


def test_a_recurrent_paper_policy_keeps_the_torch_passes() -> None:
    """The partially observable rows' GRU policy: passes='numpy' runs the torch passes, bit for
    bit."""
    task = "rllab/CartPoleBalancing-LS-v0"
    cfg = load_protocol("paper").run_config(task, "partially-observable", "tnpg", iterations=2,
                                            batch_size=200)
    env = _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"])
    assert cfg["options"]["passes"] == "numpy" and cfg["options"]["policy"] != "mlp"
    states = []
    for passes in ("numpy", "torch"):
        agent = pl.train("tnpg", env, seed=0, config={**cfg["options"], "passes": passes},
                         num_threads=1)
        states.append(agent.policy.state_dict())
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
