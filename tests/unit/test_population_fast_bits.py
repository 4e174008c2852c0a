"""The batched population rollout at the paper's setting (100 members of the 100-50-25 tanh
policy on Cart-Pole, discounted fitness, 500-step cut) gives the bits of the loop it replaced —
the returns, discounted returns and lengths of every member — and CEM's ask draws the same
candidates, so two CEM iterations end with the same parameters."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import Tensor, nn

import policylab as pl
from policylab.bench.protocol import load_protocol
from policylab.bench.runner import _make_env
from policylab.blackbox import population
from policylab.blackbox.cem import CEM, sample_std
from policylab.blackbox.params import ParamView
from policylab.blackbox.population import (
    SUBSET_MIN_COPIES,
    DeterministicPolicy,
    PopulationResult,
    evaluate_population,
    make_population_env,
)
from policylab.envs import VecEnv
from policylab.errors import EnvError

TASK = "rllab/CartPoleBalancing-v0"
ENV = TASK + "?reset_mode=consistent"


# the loop as it was before its per-step updates moved to views (frozen here as the reference)
def reference_evaluate_population(venv: VecEnv, policy: nn.Module, thetas: np.ndarray | Tensor,
                        episodes_per_member: int = 1, seed: int | None = None,
                        max_episode_steps: int | None = None,
                        gamma: float | None = None) -> PopulationResult:
    """Run one episode in every copy of ``venv`` (``P·k`` copies) with member ``i // k``'s θ.

    Args:
        venv: a vector env with ``num_envs == P · episodes_per_member``.
        policy: the architecture (its own weights are not used).
        thetas: ``(P, dim)`` parameters, one member per row.
        episodes_per_member: k, episodes (copies) per member.
        seed: passed to ``venv.reset`` (None continues the env's random streams).
        max_episode_steps: also end episodes after this many steps (None: only the env's own
            termination and time limit).
        gamma: also sum each episode's discounted return Σ_t γ^t r_t (``discounted_returns``).
    """
    thetas = np.asarray(thetas) if not isinstance(thetas, Tensor) else thetas
    P, k = len(thetas), int(episodes_per_member)
    N = venv.num_envs
    if N != P * k:
        raise EnvError(f"the population env has {N} copies but {P} members × {k} episodes "
                       f"need {P * k}; make it with num_envs={P * k}")
    from policylab.blackbox.recurrent_population import make_population

    pop = make_population(policy, thetas)  # PopulationPolicy, or its recurrent counterpart
    obs = venv.reset(seed=seed)
    active = np.ones(N, dtype=bool)  # (N,) still in its first episode
    ep_ret = np.zeros(N)  # (N,) float64
    ep_len = np.zeros(N, dtype=np.int64)  # (N,)
    ep_disc = np.zeros(N) if gamma is not None else None  # (N,) Σ γ^t r_t
    env: VecEnv = venv
    rows = np.arange(N)  # the copies `env` steps
    pos: np.ndarray | None = None  # where the held members' copies sit in `rows` (None: all)
    act = np.empty(0)
    while active.any():
        held = active[rows] if pos is None else active[rows[pos]]
        live = held.reshape(-1, k).any(axis=1)  # (R,) held members with a copy still playing
        if 2 * int(live.sum()) <= len(live) and len(held) >= SUBSET_MIN_COPIES:
            # most members have finished: act for the others only, and go on stepping only
            # their copies (same episodes, generators shared) where the env can split
            keep = np.flatnonzero(live)
            copies = (keep[:, None] * k + np.arange(k)).ravel()  # positions among the held
            pop.keep(keep)
            sub = env.subset(copies) if pos is None else None
            if sub is not None:
                env, obs, rows = sub, obs[copies], rows[copies]
            else:
                pos = copies if pos is None else pos[copies]
        if pos is None:
            act = pop.act(obs)
        else:  # finished copies repeat their last (valid) action; their steps do not count
            act = act.copy()
            act[pos] = pop.act(obs[pos])
        tr = env.step(act)
        live_c = active[rows]
        ep_ret[rows] += np.where(live_c, tr.rew, 0.0)
        if ep_disc is not None:  # γ^t with t the step's index in its episode
            ep_disc[rows] += np.where(live_c, tr.rew * np.power(gamma, ep_len[rows]), 0.0)
        ep_len[rows] += live_c
        done = tr.terminated | tr.truncated
        if max_episode_steps is not None:
            done = done | (ep_len[rows] >= max_episode_steps)
        active[rows] &= ~done
        obs = tr.obs
    ep_ret, ep_len = ep_ret.reshape(P, k), ep_len.reshape(P, k)
    return PopulationResult(ep_ret.mean(axis=1), ep_ret, ep_len, int(ep_len.sum()),
                            None if ep_disc is None else ep_disc.reshape(P, k))




def reference_ask(self: CEM) -> np.ndarray:
    s = sample_std(self.std, self.extra_std, self.iteration, self.extra_decay_time)
    return self.mean + self.rng.standard_normal((self.popsize, self.dim)) * s


def _thetas(policy, P: int, scale: float, seed: int) -> np.ndarray:
    view = ParamView(policy)
    return view.get() + scale * np.random.default_rng(seed).standard_normal((P, view.dim))


@pytest.mark.parametrize("P,k,scale", [(100, 1, 0.3), (100, 1, 1.0), (12, 3, 0.5)])
def test_population_rollout_is_bit_identical(P: int, k: int, scale: float) -> None:
    venv = make_population_env(ENV, P * k, 0)
    torch.manual_seed(0)
    policy = DeterministicPolicy(venv.single_observation_space, venv.single_action_space,
                                 (100, 50, 25), "tanh")
    thetas = _thetas(policy, P, scale, 1)
    venv.close = lambda: None  # reused by both loops
    new = evaluate_population(venv, policy, thetas, k, 7, 500, 0.99)
    ref = reference_evaluate_population(venv, policy, thetas, k, 7, 500, 0.99)
    for name in ("returns", "episode_returns", "episode_lengths", "discounted_returns"):
        np.testing.assert_array_equal(getattr(new, name), getattr(ref, name), err_msg=name)
    assert new.steps == ref.steps
    assert len(np.unique(new.episode_lengths)) > 3  # unequal episodes: the splits ran


def test_cem_ask_draws_the_same_candidates() -> None:
    a = CEM(np.linspace(-1, 1, 50), popsize=20, rng=np.random.default_rng(4))
    b = CEM(np.linspace(-1, 1, 50), popsize=20, rng=np.random.default_rng(4))
    for _ in range(3):
        ta, tb = a.ask(), reference_ask(b)
        np.testing.assert_array_equal(ta, tb)
        f = -np.abs(ta).sum(axis=1)
        a.tell(ta, f)
        b.tell(tb, f)


def test_two_paper_cem_iterations_give_the_same_parameters(monkeypatch) -> None:
    # 2,500 samples an iteration (several populations each: early episodes are short)
    cfg = load_protocol("paper").run_config(TASK, "basic", "cem", iterations=2, batch_size=2500)
    opts = {**cfg["options"], "total_timesteps": 6000}
    env = _make_env(cfg["env"], cfg["horizon"], cfg["env_time_limit"])
    fast = pl.train("cem", env, seed=0, config=opts, num_threads=1)
    monkeypatch.setattr(population, "evaluate_population", reference_evaluate_population)
    monkeypatch.setattr(CEM, "ask", reference_ask)
    ref = pl.train("cem", env, seed=0, config=opts, num_threads=1)
    assert len(fast.iteration_stats) >= 2
    assert [r[:3] for r in fast.iteration_stats] == [r[:3] for r in ref.iteration_stats]
    a, b = fast.policy.state_dict(), ref.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
