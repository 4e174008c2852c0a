"""Replay buffer: wraparound, uniform sampling, n-step targets by hand, terminated vs truncated,
checkpoint round trip; exploration schedules and noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from policylab.data.replay import ReplayBuffer
from policylab.explore import OUNoise, epsilon_greedy, linear_epsilon


def _fill(buf: ReplayBuffer, steps: int, n: int, term=None, trunc=None) -> None:
    for t in range(steps):
        obs = np.full((n, 1), t, dtype=np.float32) + np.arange(n)[:, None] * 1000
        rew = np.full(n, float(t)) + np.arange(n) * 1000
        te = np.zeros(n) if term is None else term(t)
        tr = np.zeros(n) if trunc is None else trunc(t)
        buf.add(obs, np.full(n, t), rew, obs + 0.5, te, tr)


def test_wraparound_keeps_newest_and_counts_size():
    buf = ReplayBuffer(5, 1, (1,))
    _fill(buf, 3, 1)
    assert len(buf) == 3 and not buf.full
    buf = ReplayBuffer(5, 1, (1,))
    _fill(buf, 7, 1)  # 7 writes into 5 rows: rows hold t = 5, 6, 2, 3, 4
    assert len(buf) == 5 and buf.full and buf.pos == 2
    assert buf.obs[:, 0, 0].tolist() == [5, 6, 2, 3, 4]
    assert buf.next_obs[:, 0, 0].tolist() == [5.5, 6.5, 2.5, 3.5, 4.5]


def test_capacity_rounds_up_to_num_envs_and_rows_are_time_major():
    buf = ReplayBuffer(10, 4, (1,))
    assert buf.capacity == 12 and buf.rows == 3
    _fill(buf, 2, 4)
    b = buf.gather(np.array([0, 3, 4, 7]))
    assert b.obs[:, 0].tolist() == [0, 3000, 1, 3001]  # flat index = t·N + i


def test_sampling_is_uniform_over_stored_transitions():
    buf = ReplayBuffer(8, 2, (1,))
    _fill(buf, 3, 2)  # 6 stored transitions
    rng = np.random.default_rng(0)
    b = buf.sample(60_000, rng)
    vals, counts = np.unique(b.obs[:, 0].numpy(), return_counts=True)
    assert sorted(vals.tolist()) == [0, 1, 2, 1000, 1001, 1002]
    assert stats.chisquare(counts).pvalue > 1e-3
    g = buf.sample((4, 16), rng)  # many minibatches in one call
    assert g.obs.shape == (4, 16, 1) and g.rew.shape == (4, 16)


def test_terminated_and_truncated_are_kept_apart():
    buf = ReplayBuffer(10, 1, (1,))
    _fill(buf, 4, 1, term=lambda t: np.array([t == 1]), trunc=lambda t: np.array([t == 2]))
    b = buf.gather(np.arange(4))
    assert b.terminated.tolist() == [0, 1, 0, 0]  # truncation still bootstraps
    assert b.next_obs[:, 0].tolist() == [0.5, 1.5, 2.5, 3.5]  # the true final observation
    assert np.allclose(b.discount.numpy(), 0.99)


def test_n_step_returns_against_hand_computation():
    g = 0.9
    buf = ReplayBuffer(20, 1, (1,), n_step=3, gamma=g)
    # rewards r_t = t; t = 4 terminates, t = 7 is truncated; 10 steps stored (t = 0..9)
    _fill(buf, 10, 1, term=lambda t: np.array([t == 4]), trunc=lambda t: np.array([t == 7]))
    b = buf.gather(np.arange(10))
    # hand: (R, last step of window, terminated at that step, γ^k)
    hand = {
        0: (0 + g * 1 + g**2 * 2, 2, 0, g**3),
        2: (2 + g * 3 + g**2 * 4, 4, 1, g**3),
        3: (3 + g * 4, 4, 1, g**2),        # stops at the termination
        4: (4, 4, 1, g),
        5: (5 + g * 6 + g**2 * 7, 7, 0, g**3),
        6: (6 + g * 7, 7, 0, g**2),        # stops at the truncation, bootstraps from s_8
        8: (8 + g * 9, 9, 0, g**2),        # stops at the newest stored step
        9: (9, 9, 0, g),
    }
    for t, (R, last, term, disc) in hand.items():
        assert b.rew[t].item() == pytest.approx(R, rel=1e-6), t
        assert b.next_obs[t, 0].item() == last + 0.5, t
        assert b.terminated[t].item() == term, t
        assert b.discount[t].item() == pytest.approx(disc, rel=1e-6), t


def test_n_step_window_never_crosses_the_write_pointer():
    buf = ReplayBuffer(4, 1, (1,), n_step=3, gamma=0.5)
    _fill(buf, 6, 1)  # rows hold t = 4, 5, 2, 3; the newest is t = 5 at row 1
    b = buf.gather(np.array([1, 0, 3]))
    assert b.rew.tolist() == pytest.approx([5, 4 + 0.5 * 5, 3 + 0.5 * 4 + 0.25 * 5])


def test_n_step_with_several_envs_follows_each_copy():
    buf = ReplayBuffer(12, 2, (1,), n_step=2, gamma=0.5)
    _fill(buf, 3, 2, term=lambda t: np.array([False, t == 0]))
    b = buf.gather(np.array([0, 1]))  # t = 0 for copy 0 and copy 1
    assert b.rew.tolist() == pytest.approx([0 + 0.5 * 1, 1000])
    assert b.terminated.tolist() == [0, 1]


def test_state_dict_saves_only_filled_rows_and_round_trips():
    buf = ReplayBuffer(100, 2, (3,), act_shape=(2,), act_dtype=np.float32)
    for t in range(7):
        buf.add(np.full((2, 3), t), np.full((2, 2), -t), np.full(2, t), np.full((2, 3), t + 1),
                np.array([t == 3, False]), np.array([False, t == 5]))
    st = buf.state_dict()
    assert st["data"]["obs"].shape == (7, 2, 3)
    other = ReplayBuffer(100, 2, (3,), act_shape=(2,), act_dtype=np.float32)
    other.load_state_dict(st)
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    a, b = buf.sample(32, rng_a), other.sample(32, rng_b)
    for x, y in zip(a, b):
        assert np.array_equal(x.numpy(), y.numpy())
    with pytest.raises(ValueError, match="resume with the saved config"):
        ReplayBuffer(50, 2, (3,)).load_state_dict(st)


def test_epsilon_schedule_and_greedy_mix():
    assert linear_epsilon(0, 100, 1.0, 0.1, 0.5) == 1.0
    assert linear_epsilon(25, 100, 1.0, 0.1, 0.5) == pytest.approx(0.55)
    assert linear_epsilon(80, 100, 1.0, 0.1, 0.5) == pytest.approx(0.1)
    rng = np.random.default_rng(0)
    a = epsilon_greedy(lambda: np.zeros(10_000, dtype=np.int64), 0.3, 4, 10_000, rng)
    # explored fraction ε, a quarter of which lands on the greedy action again
    assert (a != 0).mean() == pytest.approx(0.3 * 0.75, abs=0.02)
    calls = []
    epsilon_greedy(lambda: calls.append(1), 1.0, 4, 8, rng)
    assert not calls  # all copies explore: no Q-network forward


def test_ou_noise_is_mean_reverting_and_resets():
    ou = OUNoise(2, 1, sigma=0.3, theta=0.15, dt=1e-2)
    rng = np.random.default_rng(0)
    xs = np.array([ou.sample(rng) for _ in range(20_000)])[:, 0, 0]
    # stationary variance σ² dt / (1 − (1 − θ dt)²) ≈ σ² / (2θ)
    assert xs[5000:].var() == pytest.approx(0.09 / 0.3, rel=0.35)
    ou.reset(np.array([True, False]))
    assert ou.x[0, 0] == 0.0 and ou.x[1, 0] != 0.0
