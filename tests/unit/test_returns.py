"""policylab.data.returns: GAE against a brute-force sum, reward-to-go by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policylab.data import discounted_returns, gae, normalize


def _random_rollout(seed: int, T: int, N: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    terminated = rng.random((T, N)) < 0.15
    truncated = (rng.random((T, N)) < 0.15) & ~terminated
    truncated[rng.integers(T), rng.integers(N)] = True  # at least one truncation
    return {
        "rew": rng.normal(size=(T, N)),
        "value": rng.normal(size=(T, N)),
        "next_value": rng.normal(size=(T, N)),
        "terminated": terminated,
        "truncated": truncated,
    }


def _gae_brute(r: dict[str, np.ndarray], gamma: float, lam: float) -> np.ndarray:
    """A_t = Σ_k (γλ)^k δ_{t+k}, summed up to the end of the episode or of the rollout."""
    T, N = r["rew"].shape
    adv = np.zeros((T, N))
    for i in range(N):
        for t in range(T):
            total = 0.0
            for k in range(T - t):
                s = t + k
                bootstrap = 0.0 if r["terminated"][s, i] else r["next_value"][s, i]
                delta = r["rew"][s, i] + gamma * bootstrap - r["value"][s, i]
                total += (gamma * lam) ** k * delta
                if r["terminated"][s, i] or r["truncated"][s, i]:
                    break
            adv[t, i] = total
    return adv


@pytest.mark.parametrize("lam", [0.0, 0.95, 1.0])
@pytest.mark.parametrize("seed", range(4))
def test_gae_matches_brute_force(seed: int, lam: float) -> None:
    rng = np.random.default_rng(100 + seed)
    T, N = int(rng.integers(1, 12)), int(rng.integers(1, 5))
    r = _random_rollout(seed, T, N)
    gamma = 0.9
    expected = _gae_brute(r, gamma, lam)

    # numpy in → numpy out
    adv, v_target = gae(**r, gamma=gamma, gae_lambda=lam)
    assert isinstance(adv, np.ndarray) and adv.shape == (T, N)
    np.testing.assert_allclose(adv, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(v_target, expected + r["value"], rtol=1e-12, atol=1e-12)

    # torch in (float flags) → torch out
    t = {k: torch.as_tensor(v, dtype=torch.float64) for k, v in r.items()}
    adv_t, v_target_t = gae(**t, gamma=gamma, gae_lambda=lam)
    assert isinstance(adv_t, torch.Tensor)
    np.testing.assert_allclose(adv_t.numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(v_target_t.numpy(), expected + r["value"], rtol=1e-12, atol=1e-12)


def test_gae_float32_and_bool_tensors() -> None:
    r = _random_rollout(7, 6, 3)
    t = {k: torch.as_tensor(v) for k, v in r.items()}
    t = {k: v.float() if v.dtype == torch.float64 else v for k, v in t.items()}
    assert t["terminated"].dtype == torch.bool
    adv, _ = gae(**t, gamma=0.99, gae_lambda=0.95)
    assert adv.dtype == torch.float32
    np.testing.assert_allclose(adv.numpy(), _gae_brute(r, 0.99, 0.95), rtol=1e-4, atol=1e-5)


def test_gae_lambda_zero_is_td_error() -> None:
    r = _random_rollout(3, 5, 2)
    adv, _ = gae(**r, gamma=0.8, gae_lambda=0.0)
    delta = r["rew"] + 0.8 * (1 - r["terminated"]) * r["next_value"] - r["value"]
    np.testing.assert_allclose(adv, delta, rtol=1e-12)


def test_truncation_bootstraps_from_final_obs_value() -> None:
    # one env, two episodes: truncated at t = 1 (V(final_obs) = 10), then rollout end (V = 20)
    rew = np.array([[1.0], [2.0], [3.0]])
    value = np.array([[0.5], [0.25], [0.0]])
    next_value = np.array([[0.25], [10.0], [20.0]])
    terminated = np.zeros((3, 1), dtype=bool)
    truncated = np.array([[False], [True], [False]])
    adv, v_target = gae(rew, value, next_value, terminated, truncated, gamma=0.5, gae_lambda=1.0)
    # λ = 1: v_target is the bootstrapped Monte-Carlo return
    np.testing.assert_allclose(v_target[:, 0], [1 + 0.5 * (2 + 0.5 * 10), 2 + 0.5 * 10, 3 + 10])
    # the same step terminated instead: no bootstrap at all
    adv, v_target = gae(rew, value, next_value, truncated, terminated, gamma=0.5, gae_lambda=1.0)
    np.testing.assert_allclose(v_target[:, 0], [1 + 0.5 * 2, 2, 3 + 10])


def test_discounted_returns_by_hand() -> None:
    rew = torch.tensor([[1.0], [2.0], [3.0]])
    no = torch.zeros(3, 1)
    G = discounted_returns(rew, no, no, gamma=0.5)
    torch.testing.assert_close(G[:, 0], torch.tensor([1 + 0.5 * (2 + 0.5 * 3), 2 + 1.5, 3.0]))

    term0 = torch.tensor([[1.0], [0.0], [0.0]])
    G = discounted_returns(rew, term0, no, gamma=0.5)
    torch.testing.assert_close(G[:, 0], torch.tensor([1.0, 3.5, 3.0]))

    # bootstrap only where the episode is cut: the truncation at t = 1 and the rollout end;
    # next_value at t = 0 (an ordinary step) is ignored
    trunc1 = torch.tensor([[0.0], [1.0], [0.0]])
    next_value = torch.tensor([[100.0], [4.0], [8.0]])
    G = discounted_returns(rew, no, trunc1, gamma=0.5, next_value=next_value)
    torch.testing.assert_close(G[:, 0], torch.tensor([1 + 0.5 * (2 + 2.0), 2 + 2.0, 3 + 4.0]))

    # numpy in → numpy out; terminated wins over the rollout-end bootstrap
    G = discounted_returns(
        rew.numpy(),
        np.array([[0.0], [0.0], [1.0]]),
        no.numpy(),
        gamma=0.5,
        next_value=next_value.numpy(),
    )
    assert isinstance(G, np.ndarray)
    np.testing.assert_allclose(G[:, 0], [1 + 0.5 * (2 + 1.5), 3.5, 3.0])


def test_discounted_returns_is_gae_with_zero_values() -> None:
    r = _random_rollout(11, 9, 3)
    G = discounted_returns(r["rew"], r["terminated"], r["truncated"], gamma=0.9)
    zeros = np.zeros_like(r["rew"])
    adv, _ = gae(r["rew"], zeros, zeros, r["terminated"], r["truncated"], 0.9, 1.0)
    np.testing.assert_allclose(G, adv, rtol=1e-12)


def test_normalize() -> None:
    x = torch.randn(50, generator=torch.Generator().manual_seed(0)) * 3 + 2
    y = normalize(x)
    assert abs(float(y.mean())) < 1e-6 and abs(float(y.std(correction=0)) - 1) < 1e-5
    z = normalize(x.numpy())
    assert isinstance(z, np.ndarray)
    np.testing.assert_allclose(z, y.numpy(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(normalize(torch.tensor([3.0])), torch.tensor([0.0]))


def test_explained_variance_cases():
    from policylab.data import explained_variance

    y = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(y, y) == 1.0
    assert abs(explained_variance(torch.full_like(y, y.mean()), y)) < 1e-6  # a constant guess
    assert explained_variance(-y, y) < 0
    assert np.isnan(explained_variance(y, torch.ones(4)))
