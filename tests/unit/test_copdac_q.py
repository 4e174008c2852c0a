"""COPDAC: the compatible critic's action gradient is the true one on a quadratic bandit, so
the actor follows the deterministic policy gradient."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policylab.algos.copdac_q import LinearDPG, action_gradient, compatible_q, copdac_step


def _bandit_net(d: int) -> LinearDPG:
    # one tiling of one tile over a 1-D observation: φ(s) = e_0 for every s, μ_θ = Θ[0]
    return LinearDPG(np.zeros(1), np.ones(1), d, num_tilings=1, tiles_per_dim=1)


@pytest.mark.parametrize("gq", [False, True])
def test_compatible_critic_gradient_is_the_deterministic_gradient(gq):
    """r(a) = −(a − a*)ᵀ C (a − a*), a = μ + σ ξ, one-step episodes. With the actor held fixed
    the critic's ∇_a Q^w(μ) converges to ∇_a r(μ) = −2C(μ − a*); one actor step then moves θ
    along ∇_θ μ ∇_a r = the deterministic policy gradient."""
    rng = np.random.default_rng(0)
    d, B, sigma = 3, 200, 0.3
    M = rng.normal(size=(d, d))
    C = M @ M.T / d + np.eye(d)
    a_star = rng.normal(size=d)
    net = _bandit_net(d)
    net.theta.numpy()[0] = mu = rng.normal(size=d) * 0.5
    obs = np.full((B, 1), 0.5)
    tiles = net.tiles(obs)
    assert np.all(tiles == tiles[0, 0])
    true_grad = -2.0 * C @ (mu - a_star)
    for i in range(3000):
        a = mu + sigma * rng.standard_normal((B, d))
        r = -np.einsum("bi,ij,bj->b", a - a_star, C, a - a_star)
        lr = 0.5 / B / (1 + i / 300)  # ψ has scale σ: its step is divided by σ²
        copdac_step(net, tiles, a, r, np.ones(B), tiles, 0.9, 0.0, lr / sigma ** 2, lr,
                    lr / sigma ** 2, gq)
    w = action_gradient(net.w.numpy(), tiles[:1])[0]
    np.testing.assert_allclose(w, true_grad, rtol=0.05, atol=0.05 * np.abs(true_grad).max())
    # V^v(s) learns E r = −(μ − a*)ᵀC(μ − a*) − σ² tr C
    v = compatible_q(net.w.numpy(), net.v.numpy(), tiles[:1], mu[None], mu[None])[0]
    assert v == pytest.approx(-(mu - a_star) @ C @ (mu - a_star) - sigma ** 2 * np.trace(C),
                              rel=0.05)
    # the actor step: Δθ = α_θ Σ_batch ∇_θμ ∇_θμᵀ w, along the true deterministic gradient
    before = net.theta.numpy()[0].copy()
    copdac_step(net, tiles[:1], mu[None], np.zeros(1), np.ones(1), tiles[:1], 0.9, 1e-3, 0.0,
                0.0, 0.0, gq)
    step = net.theta.numpy()[0] - before
    cos = step @ true_grad / (np.linalg.norm(step) * np.linalg.norm(true_grad))
    assert cos > 0.995


def test_td_error_by_hand():
    """δ = r + γ V(s') − Q^w(s, a) with Q^w(s, a) = (a − μ)ᵀ w + v on one feature."""
    net = _bandit_net(1)
    net.theta.numpy()[0] = [0.2]
    net.w.numpy()[0] = [2.0]
    net.v.numpy()[0] = 1.0
    t = net.tiles(np.full((1, 1), 0.5))
    delta = copdac_step(net, t, np.array([[0.7]]), np.array([0.5]), np.array([0.0]), t, 0.9,
                        0.0, 0.0, 0.0, 0.0, False)
    # Q = (0.7 − 0.2)·2 + 1 = 2;  δ = 0.5 + 0.9·1 − 2 = −0.6
    assert delta[0] == pytest.approx(-0.6)


def test_shares_linear_q_tile_coder_and_loads_agents_saved_before_it_moved():
    """φ is linear_q's ψ (one shared TileCoder); a state dict with the (0, F) "coder.w" that
    agents saved before kept still loads."""
    from policylab.algos.linear_q import TileCodedQ

    low, high = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
    net = LinearDPG(low, high, 1, num_tilings=4, tiles_per_dim=5)
    q = TileCodedQ(low, high, 3, num_tilings=4, tiles_per_dim=5)
    obs = np.random.default_rng(0).uniform(low, high, size=(16, 2))
    np.testing.assert_array_equal(net.tiles(obs), q.tiles(obs))
    assert q.w.shape == (3, net.coder.num_features) == (3, 4 * 6 ** 2)
    old = {**net.state_dict(), "coder.w": torch.zeros(0, net.coder.num_features)}
    old["theta"] = torch.ones_like(old["theta"])
    net.load_state_dict(old)
    assert float(net.theta.sum()) == net.theta.numel()
    with pytest.raises(RuntimeError, match="Unexpected key"):
        net.load_state_dict({**old, "other": torch.zeros(1)})
