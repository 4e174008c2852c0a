"""baseline='linear' (rllab's ridge-fitted time-feature baseline) and 'value' in every batch method.

Oracle: the advantages of the second iteration equal the returns to go minus the ridge fit that
a NumPy ``lstsq`` computes on the first iteration's batch (features, step clock and returns all
recomputed here by hand loops from the recorded transitions).
"""

from __future__ import annotations

import csv
import importlib
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

import policylab as pl
import policylab.data.rollout as rollout_mod

GAMMA = 0.97
REG = 1e-5
T, N = 40, 3


def _features(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[o, o², t/100, (t/100)², (t/100)³, 1], o clipped to ±10 — written out again."""
    o = np.clip(obs.astype(np.float64), -10, 10)
    s = t[:, None].astype(np.float64) / 100.0
    return np.hstack([o, o * o, s, s * s, s * s * s, np.ones_like(s)])


def _ridge_lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """argmin ‖Xw − y‖² + λ‖w‖² as one least-squares problem on [X; √λ I]."""
    k = X.shape[1]
    A = np.vstack([X, np.sqrt(REG) * np.eye(k)])
    return np.linalg.lstsq(A, np.concatenate([y, np.zeros(k)]), rcond=None)[0]


def _returns(rew, term, trunc, boot):
    """Ĝ by a backward loop: r + γĜ_{t+1}, cut at terminations (0) and at truncations and the
    batch end (γ b(s_{t+1})).  Shapes (T, N)."""
    G = np.zeros_like(rew, dtype=np.float64)
    for i in range(rew.shape[1]):
        nxt = 0.0
        for t in reversed(range(rew.shape[0])):
            if term[t, i]:
                nxt = 0.0
            elif trunc[t, i] or t == rew.shape[0] - 1:
                nxt = boot[t, i]
            G[t, i] = rew[t, i] + GAMMA * nxt
            nxt = G[t, i]
    return G


def _clock(term, trunc, start):
    """Step index of s_t within its episode, continuing from ``start`` (N,)."""
    t = np.zeros(term.shape, dtype=np.int64)
    cur = start.copy()
    for k in range(term.shape[0]):
        t[k] = cur
        cur = np.where(term[k] | trunc[k], 0, cur + 1)
    return t, cur


ALGOS = {
    "trpo": dict(gae_lambda=1.0, norm_adv=True),
    "tnpg": dict(gae_lambda=1.0),
    "ppo": dict(gae_lambda=1.0, num_minibatches=4, update_epochs=1),
    "a2c": dict(gae_lambda=1.0),
    "reinforce": dict(),
    "rwr": dict(fit_iters=2),
}


def _short_cartpole():
    return gym.make("CartPole-v1", max_episode_steps=30)  # truncations inside the batch


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_linear_baseline_advantages_match_lstsq_oracle(algo, monkeypatch):
    mod = importlib.import_module(f"policylab.algos.{algo}")
    batches, advs = [], []
    real_collect = rollout_mod.collect

    def spy_collect(venv, buf, *a, **k):
        out = real_collect(venv, buf, *a, **k)
        batches.append({f: getattr(buf, f).double().numpy().copy()
                        for f in ("obs", "rew", "terminated", "truncated", "final_obs")})
        return out

    monkeypatch.setattr(rollout_mod, "collect", spy_collect)
    if hasattr(mod, "collect"):
        monkeypatch.setattr(mod, "collect", spy_collect)
    if algo == "rwr":
        real_w = mod.rwr_weights

        def spy_w(adv, *a, **k):
            advs.append(adv.double().numpy().reshape(T, N).copy())
            return real_w(adv, *a, **k)

        monkeypatch.setattr(mod, "rwr_weights", spy_w)
    else:
        real_update = mod.update

        def spy_update(*args, **k):
            buf = next(a for a in args if isinstance(a, pl.data.RolloutBuffer))
            advs.append(buf.adv.double().numpy().copy())
            return real_update(*args, **k)

        monkeypatch.setattr(mod, "update", spy_update)

    pl.train(algo, _short_cartpole, total_timesteps=3 * T * N, seed=1, num_envs=N,
             num_steps=T, gamma=GAMMA, baseline="linear", linear_reg=REG, hidden=(8,),
             **ALGOS[algo])
    assert len(batches) == 3 and len(advs) == 3
    w = np.zeros(2 * 4 + 4)  # the fit before the first batch predicts 0
    start = np.zeros(N, dtype=np.int64)
    saw_trunc = saw_term = False
    for b, adv in zip(batches, advs):
        t, start = _clock(b["terminated"] > 0, b["truncated"] > 0, start)
        X = _features(b["obs"].reshape(T * N, 4), t.reshape(-1))
        Xn = _features(b["final_obs"].reshape(T * N, 4), t.reshape(-1) + 1)
        base, boot = (X @ w).reshape(T, N), (Xn @ w).reshape(T, N)
        G = _returns(b["rew"], b["terminated"] > 0, b["truncated"] > 0, boot)
        np.testing.assert_allclose(adv, G - base, rtol=1e-4, atol=1e-3)
        w = _ridge_lstsq(X, G.reshape(-1))  # for the next batch
        saw_trunc |= bool(b["truncated"].any())
        saw_term |= bool(b["terminated"].any())
    assert saw_trunc and saw_term
    assert np.abs(w).max() > 0.1  # the fit is not trivially zero


@pytest.mark.parametrize("algo", ["trpo", "tnpg", "ppo", "a2c", "rwr"])
def test_linear_baseline_learns_cartpole(algo):
    kw = dict(num_envs=8, num_steps=128, baseline="linear", hidden=(32,))
    total = {"a2c": 40_000, "rwr": 12_000}.get(algo, 20_000)
    if algo == "rwr":
        kw.update(fit_iters=20)
    if algo == "ppo":
        kw.update(learning_rate=1e-3)
    if algo == "a2c":
        kw.update(num_steps=32, learning_rate=3e-3)
    agent = pl.train(algo, "CartPole-v1", total_timesteps=total, seed=0, **kw)
    assert agent.policy.has_critic is False
    rows = agent.history[-max(len(agent.history) // 4, 3):]  # the last quarter of iterations
    last = [r["episode_return_mean"] for r in rows]
    assert np.nanmean(last) > 80, last  # a random policy averages ~22


def test_rwr_value_baseline_learns_cartpole():
    agent = pl.train("rwr", "CartPole-v1", total_timesteps=12_000, seed=0, num_envs=8,
                     num_steps=128, baseline="value", hidden=(32,), fit_iters=20)
    assert agent.policy.has_critic and np.all(np.isfinite([r["v_loss"] for r in agent.history]))
    last = [r["episode_return_mean"] for r in agent.history[-4:]]
    assert np.nanmean(last) > 80, last


@pytest.mark.parametrize("algo", ["trpo", "ppo"])
def test_linear_baseline_resume_is_exact(tmp_path, algo):
    kw = dict(num_envs=2, num_steps=64, baseline="linear", hidden=(8,))
    total = 5 * 128
    full = pl.train(algo, "CartPole-v1", total_timesteps=total, seed=0, **kw)

    class Kill(Exception):
        pass

    def kill_at_4(run):
        if run.iteration == 4:
            raise Kill

    with pytest.raises(Kill):
        pl.train(algo, "CartPole-v1", total_timesteps=total, seed=0, run_dir=tmp_path / "r",
                 checkpoint_every=2, callback=kill_at_4, **kw)
    assert len(list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))) == 4
    resumed = pl.train(algo, "CartPole-v1", resume=tmp_path / "r", total_timesteps=total)
    a, b = full.policy.state_dict(), resumed.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_path_cut_at_the_horizon_can_end_like_rllab_s(monkeypatch):
    """bootstrap_truncated=False (the paper protocol): after a time-limit cut the baseline's
    next value is 0, so GAE and the fit's return targets equal those of a terminal step."""
    from policylab.data import RolloutBuffer
    from policylab.data.baselines import RolloutLinearBaseline
    from policylab.data.returns import gae

    T, N = 6, 2
    rng = np.random.default_rng(0)
    buf = RolloutBuffer(T, N, (3,), (1,))
    buf.obs.copy_(torch.from_numpy(rng.normal(size=(T, N, 3)).astype(np.float32)))
    buf.final_obs.copy_(torch.from_numpy(rng.normal(size=(T, N, 3)).astype(np.float32)))
    buf.rew.copy_(torch.from_numpy(rng.normal(size=(T, N)).astype(np.float32)))
    buf.truncated[2, 0] = 1.0  # copy 0 is cut at step 2
    out = {}
    fit_obs, fit_g = rng.normal(size=(T * N, 3)), rng.normal(size=T * N)
    for boot in (True, False):
        lin = RolloutLinearBaseline((3,), N, bootstrap_truncated=boot)
        lin.baseline.fit(fit_obs, np.arange(T * N) % 4, fit_g)  # the same nonzero fit
        for t in range(T):  # the clock as collect would advance it
            lin.on_transition(SimpleNamespace(terminated=np.zeros(N, bool),
                                              truncated=buf.truncated[t].numpy().astype(bool)))
        lin.fill(buf)
        out[boot] = buf.next_value.clone()
    assert out[True][2, 0] != 0.0 and out[False][2, 0] == 0.0
    mask = torch.ones(T, N, dtype=torch.bool)
    mask[2, 0] = False
    torch.testing.assert_close(out[True][mask], out[False][mask])
    # with the cut's next value at 0, GAE is that of a terminal step there
    term = torch.zeros(T, N)
    term[2, 0] = 1.0
    a_cut, _ = gae(buf.rew, buf.value, out[False], torch.zeros(T, N), buf.truncated, 0.99, 1.0)
    a_term, _ = gae(buf.rew, buf.value, out[False], term, torch.zeros(T, N), 0.99, 1.0)
    torch.testing.assert_close(a_cut, a_term)
