"""PCL / Trust-PCL: the path consistency at the soft optimum, the window convention, the
gradients, the λ search and the prioritised replay."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from policylab.algos.pcl import (
    find_lambda,
    kl_to_uniform,
    path_consistency,
    pcl_losses,
    window_masks,
)
from policylab.data.segment_replay import SegmentReplay
from policylab.tabular import TabularMDP, soft_value_iteration

S, A, END = 6, 2, 5  # states 0..4 live, 5 absorbing


def chain(seed: int = 0, gamma: float = 0.9) -> TabularMDP:
    """Deterministic chain: action 0 moves right (4 → end), action 1 moves left (0 stays)."""
    rng = np.random.default_rng(seed)
    P = np.zeros((A, S, S))
    for s in range(END):
        P[0, s, s + 1] = 1.0
        P[1, s, max(s - 1, 0)] = 1.0
    P[:, END, END] = 1.0
    R = rng.normal(size=(S, A))
    R[END] = 0.0
    return TabularMDP(P, R, gamma)


def paths(mdp: TabularMDP, n: int, length: int, seed: int):
    """Uniform-policy paths as (T, n) arrays of s, a, s', terminated (absorbing steps padded
    by restarting: a new episode starts after each end)."""
    rng = np.random.default_rng(seed)
    P = mdp.P
    s = rng.integers(0, END, size=n)
    out = {k: np.zeros((length, n), dtype=np.int64) for k in ("s", "a", "s2")}
    term = np.zeros((length, n))
    for t in range(length):
        a = rng.integers(0, A, size=n)
        s2 = P[a, s].argmax(-1)
        out["s"][t], out["a"][t], out["s2"][t] = s, a, s2
        term[t] = s2 == END
        s = np.where(s2 == END, rng.integers(0, END, size=n), s2)
    return out, term


def consistency_at(mdp, V, logpi, logprior, tau, lam, d, seed=0):
    p, term = paths(mdp, 16, 30, seed)
    T = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    rew = T(mdp.R[p["s"], p["a"]])
    v_next = T(np.where(p["s2"] == END, 0.0, V[p["s2"]]))
    return path_consistency(rew, T(logpi[p["s"], p["a"]]), T(logprior[p["s"], p["a"]]),
                            T(V[p["s"]]), v_next, T(term), torch.zeros_like(T(term)),
                            mdp.gamma, tau, lam, d)


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_consistency_is_zero_on_every_path_at_the_soft_optimum(d):
    mdp, tau = chain(), 0.5
    soft = soft_value_iteration(mdp, tau=tau, tol=1e-13)
    logpi = np.log(soft.policy)
    C = consistency_at(mdp, soft.V, logpi, np.zeros_like(logpi), tau, 0.0, d)
    assert C.abs().max() < 1e-9
    wrong = soft.V + np.r_[0.3, 0, 0, 0, 0, 0]  # V ≠ V*: the consistency breaks
    assert consistency_at(mdp, wrong, logpi, np.zeros_like(logpi), tau, 0.0, d).abs().max() > 0.1


@pytest.mark.parametrize("d", [1, 4])
def test_trust_pcl_consistency_is_zero_at_its_optimum(d):
    """max E Σγ^t (r − τ log π − λ log π/π̃) is soft VI at temperature τ + λ on r + λ log π̃."""
    mdp, tau, lam = chain(1), 0.2, 0.7
    prior = np.random.default_rng(2).dirichlet(np.ones(A), size=S)
    R = mdp.R + lam * np.log(prior)
    R[END] = 0.0
    soft = soft_value_iteration(TabularMDP(mdp.P, R, mdp.gamma), tau=tau + lam, tol=1e-13)
    C = consistency_at(mdp, soft.V, np.log(soft.policy), np.log(prior), tau, lam, d)
    assert C.abs().max() < 1e-9
    # the PCL optimum (λ = 0) does not satisfy the Trust-PCL consistency
    pcl = soft_value_iteration(mdp, tau=tau, tol=1e-13)
    C = consistency_at(mdp, pcl.V, np.log(pcl.policy), np.log(prior), tau, lam, d)
    assert C.abs().max() > 1e-3


def test_windows_shrink_at_episode_and_segment_ends():
    """r = (1, 1, 1), γ = 1, d = 2, V ≡ 0, τ = 0: C = (2, 2, 1) — the last window has one step
    left in the segment. A termination after step 0, with V = 5 after the segment's end,
    gives (1, 7, 6)."""
    r = torch.ones(3, 1, dtype=torch.float64)
    z = torch.zeros(3, 1, dtype=torch.float64)
    C = path_consistency(r, z, z, z, z, z, z, 1.0, 0.0, 0.0, 2)
    torch.testing.assert_close(C[:, 0], torch.tensor([2.0, 2.0, 1.0], dtype=torch.float64))
    term = torch.tensor([[1.0], [0.0], [0.0]], dtype=torch.float64)
    C = path_consistency(r, z, z, z, z + 5.0, term, z, 1.0, 0.0, 0.0, 2)
    # step 0 ends the episode (V after it is 0); windows at 1 and 2 bootstrap V = 5 at the end
    torch.testing.assert_close(C[:, 0], torch.tensor([1.0, 7.0, 6.0], dtype=torch.float64))
    M = window_masks(term, 2)
    assert M[:, 0, 0].tolist() == [1.0, 0.0]


def test_gradients_are_those_of_half_c_squared():
    g = torch.Generator().manual_seed(0)
    T, N, d, tau, lam, gamma = 7, 3, 3, 0.3, 0.2, 0.9
    rew = torch.randn(T, N, generator=g, dtype=torch.float64)
    logp = torch.randn(T, N, generator=g, dtype=torch.float64).requires_grad_(True)
    prior = torch.randn(T, N, generator=g, dtype=torch.float64)
    v = torch.randn(T, N, generator=g, dtype=torch.float64).requires_grad_(True)
    v_next = torch.randn(T, N, generator=g, dtype=torch.float64).requires_grad_(True)
    term = (torch.rand(T, N, generator=g) < 0.2).double()
    z = torch.zeros_like(term)
    C = path_consistency(rew, logp, prior, v, v_next, term, z, gamma, tau, lam, d)
    half = 0.5 * C.pow(2).mean()
    gl, gv, gn = torch.autograd.grad(half, (logp, v, v_next))
    # reconstruct the bootstrap term as pcl_loss does
    M = window_masks(term, d)
    k = M.sum(0).long()
    last = torch.arange(T)[:, None] + k - 1
    boot = gamma ** k.double() * ((1 - term) * v_next).gather(0, last)
    pi_loss, v_loss = pcl_losses(C, logp, v, boot, M, gamma, None)
    pl, = torch.autograd.grad(pi_loss, logp, retain_graph=True)
    vl = torch.autograd.grad(v_loss, (v, v_next))
    torch.testing.assert_close(gl, (tau + lam) * pl)  # policy gradient divided by τ + λ
    torch.testing.assert_close(vl[0], gv)
    torch.testing.assert_close(vl[1], gn)
    assert float(v_loss.detach()) == pytest.approx(float(half.detach()))


def test_lambda_search_meets_the_kl_budget():
    R = np.random.default_rng(0).normal(100, 30, size=20)
    L = np.full(20, 100.0)
    lams = []
    for eps in (1e-4, 1e-3, 1e-2):
        lam = find_lambda(R, L, eps)
        assert kl_to_uniform(R, lam) == pytest.approx(eps * 100, rel=1e-4)
        lams.append(lam)
    assert lams[0] > lams[1] > lams[2]  # a larger budget allows a smaller λ
    assert find_lambda(np.full(20, 7.0), L, 1e-3) < 1e-6  # identical returns: KL ≡ 0
    assert find_lambda(R[:1], L[:1], 1e-3) == 500.0
    assert kl_to_uniform(R, 0.0) == pytest.approx(math.log(20))


def test_prioritised_replay_probabilities():
    buf = SegmentReplay(10, 2, {"rew": ((), np.float32)})
    seg = type("S", (), {"rew": torch.zeros(2, 5)})()
    buf.add(seg, np.full(5, 0.0))
    buf.add(seg, np.full(5, 693.147))
    p = buf.probabilities(0.001)
    assert p.sum() == pytest.approx(1.0)
    assert p[0] / p[5] == pytest.approx(0.5, rel=1e-4)  # weight halves every ln 2 / α steps
    rng = np.random.default_rng(0)
    assert buf.sample(4, rng, 0.001)["rew"].shape == (2, 4)


def test_lambda_state_sums_episodes_across_segments():
    from policylab.algos.pcl import LambdaState

    st = LambdaState(0.0, num_envs=2)
    rew = np.array([[1.0, 2.0], [1.0, 2.0]])
    st.observe(rew, np.array([[0, 0], [0, 1]]))        # copy 1 ends after 2 steps: 4
    st.observe(rew, np.array([[1, 0], [0, 0]]))        # copy 0 ends after 3 steps: 3
    assert st.returns == [4.0, 3.0] and st.lengths == [2.0, 3.0]
    assert st.running == [1.0, 4.0] and st.running_len == [1, 2]
    again = LambdaState(0.0, num_envs=2)
    again.load_state_dict(st.state_dict())
    assert again.state_dict() == st.state_dict()
