"""Tile coding and the semi-gradient update by hand; Off-PAC's importance weights and
ρ-weighted λ-advantage against a hand loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policylab.algos.linear_q import TileCodedQ, semi_gradient_update, td_error
from policylab.algos.offpac import importance_weight, lambda_advantage


def test_tile_coding_one_active_tile_per_tiling():
    q = TileCodedQ(np.array([0.0, 0.0]), np.array([1.0, 2.0]), 3, num_tilings=2,
                   tiles_per_dim=4)
    # tile width (0.25, 0.5); tiling 1 is shifted by half a tile
    tiles = q.tiles(np.array([[0.3, 0.9], [0.0, 0.0], [1.0, 2.0]]))
    k1 = 5  # tiles_per_dim + 1 per dimension
    assert tiles[0].tolist() == [1 + 1 * k1, 25 + (1 + 2 * k1)]  # 0.3/0.25 = 1.2 → 1 | 1.7 → 1
    assert tiles[1].tolist() == [0, 25]
    assert tiles[2].tolist() == [4 + 4 * k1, 25 + 4 + 4 * k1]
    assert q.w.shape == (3, 2 * 25)


def test_semi_gradient_update_moves_the_active_weights():
    w = np.zeros((2, 10))
    tiles, act = np.array([[1, 6], [1, 7]]), np.array([0, 0])
    delta = td_error(np.array([-1.0, -1.0]), np.array([0.0, 1.0]), np.zeros(2),
                     np.array([2.0, 2.0]), gamma=0.5)
    assert delta.tolist() == [0.0, -1.0]  # r + γ (1 − terminated) Q' − Q
    semi_gradient_update(w, tiles, act, delta, alpha=0.1)
    assert w[0, 1] == pytest.approx(-0.1) and w[0, 7] == pytest.approx(-0.1) and w[0, 6] == 0


def test_importance_weight_and_truncation():
    logp, logb = torch.log(torch.tensor([0.9, 0.2])), torch.log(torch.tensor([0.3, 0.4]))
    assert importance_weight(logp, logb, None).tolist() == pytest.approx([3.0, 0.5])
    assert importance_weight(logp, logb, 2.0).tolist() == pytest.approx([2.0, 0.5])


def test_lambda_advantage_against_hand_loop():
    g, lam = 0.9, 0.5
    rho = torch.tensor([[2.0], [0.5], [1.0]])
    delta = torch.tensor([[1.0], [-2.0], [3.0]])
    done = torch.tensor([[0.0], [1.0], [0.0]])
    a = lambda_advantage(rho, delta, done, g, lam)
    a2 = 1.0 * 3.0
    a1 = 0.5 * (-2.0)  # the episode ended at t = 1: no trace through it
    a0 = 2.0 * (1.0 + g * lam * a1)
    assert a[:, 0].tolist() == pytest.approx([a0, a1, a2])
    assert lambda_advantage(rho, delta, done, g, 0.0)[:, 0].tolist() == pytest.approx(
        (rho * delta)[:, 0].tolist())
