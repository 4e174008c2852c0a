"""SAC / TD3 / DDPG pieces: target smoothing and clipping, clipped double-Q targets, the entropy
temperature's direction, the squashed-Gaussian log-density, the batched twin-critic ensemble."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from policylab.algos.ddpg import ddpg_target
from policylab.algos.sac import alpha_loss, critic_loss, soft_q_target
from policylab.algos.td3 import smoothed_target_action, td3_target
from policylab.nn.qnets import EnsembleQ, TanhGaussianActor, adam, adam_step


def test_td3_target_smoothing_noise_is_clipped_and_actions_stay_in_bounds():
    torch.manual_seed(0)
    mu = torch.tensor([[0.0], [0.95], [-0.95]]).repeat(2000, 1)
    a = smoothed_target_action(mu, policy_noise=1.0, noise_clip=0.3)
    eps = a - mu
    assert a.abs().max() <= 1.0
    inner = mu.abs() < 0.5  # away from the action bounds only the noise clip acts
    assert eps[inner].abs().max() <= 0.3 + 1e-6 and eps[inner].abs().max() > 0.29
    assert a[~inner].abs().max() == 1.0  # clipped to the bound


def test_td3_zero_noise_is_the_target_action():
    mu = torch.tensor([[0.2, -0.4]])
    assert torch.equal(smoothed_target_action(mu, 0.0, 0.5), mu)


def test_clipped_double_q_and_ddpg_targets_by_hand():
    rew, disc, term = torch.tensor([1.0, 2.0]), torch.tensor([0.9, 0.9]), torch.tensor([0., 1.])
    q_next = torch.tensor([[3.0, 7.0], [5.0, 4.0]])  # (K=2, B=2)
    assert td3_target(rew, disc, term, q_next).tolist() == pytest.approx([1 + 0.9 * 3, 2.0])
    assert ddpg_target(rew, disc, term, q_next[0]).tolist() == pytest.approx([1 + 0.9 * 3, 2.0])


def test_soft_target_and_critic_loss_by_hand():
    rew, disc, term = torch.tensor([1.0]), torch.tensor([0.5]), torch.tensor([0.0])
    q_next, logp_next = torch.tensor([[2.0], [4.0]]), torch.tensor([-1.0])
    y = soft_q_target(rew, disc, term, q_next, logp_next, torch.tensor(0.2))
    assert y.item() == pytest.approx(1 + 0.5 * (2.0 + 0.2))  # min Q − α log π
    q = torch.tensor([[3.0], [1.0]])
    assert critic_loss(q, torch.tensor([2.0])).item() == pytest.approx(0.5 * 1 + 0.5 * 1)


@pytest.mark.parametrize("entropy,direction", [(-3.0, +1), (2.0, -1)])
def test_sac_temperature_moves_toward_target_entropy(entropy, direction):
    """Entropy −log π below H̄ → α grows; above → α shrinks."""
    target_entropy = -1.0
    log_alpha = torch.nn.Parameter(torch.tensor(0.0))
    opt = torch.optim.Adam([log_alpha], lr=0.1)
    logp = torch.full((64,), -entropy)
    for _ in range(5):
        opt.zero_grad()
        alpha_loss(log_alpha, logp, target_entropy).backward()
        opt.step()
    assert math.copysign(1, log_alpha.item()) == direction and abs(log_alpha.item()) > 0.3


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    torch.manual_seed(0)
    actor = TanhGaussianActor(3, 2, (8,))
    obs = torch.randn(5, 3)
    torch.manual_seed(1)
    a, logp = actor.sample(obs)
    mean, log_std = actor(obs)
    u = torch.atanh(a.clamp(-1 + 1e-6, 1 - 1e-6))
    base = torch.distributions.Normal(mean, log_std.exp()).log_prob(u)
    expected = (base - torch.log(1 - a.pow(2))).sum(-1)
    torch.testing.assert_close(logp, expected, rtol=1e-3, atol=1e-3)
    assert actor.act(obs, deterministic=True).equal(torch.tanh(mean))


def test_ensemble_members_are_independent_linear_critics():
    torch.manual_seed(0)
    ens = EnsembleQ(3, 1, (8,), k=2)
    obs, act = torch.randn(4, 3), torch.randn(4, 1)
    q = ens(obs, act)
    x = torch.cat([obs, act], -1)
    for k in range(2):
        l0, l1 = ens.layers
        h = torch.relu(x @ l0.weight[k] + l0.bias[k])
        torch.testing.assert_close(q[k], (h @ l1.weight[k] + l1.bias[k]).squeeze(-1))
    # frozen: gradient reaches the actions, not the weights
    a = act.clone().requires_grad_(True)
    ens(obs, a, frozen=True).sum().backward()
    assert a.grad is not None and all(p.grad is None for p in ens.parameters())


def test_adam_step_equals_torch_adam():
    torch.manual_seed(0)
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    b.load_state_dict(a.state_dict())
    oa, ob = torch.optim.Adam(a.parameters(), lr=0.01), adam(b.parameters(), 0.01)
    x = torch.randn(8, 3)

    def steps(n: int) -> None:  # n clipped Adam steps on each, then compare
        for _ in range(n):
            oa.zero_grad()
            a(x).pow(2).sum().backward()
            torch.nn.utils.clip_grad_norm_(a.parameters(), 0.5)
            oa.step()
            b(x).pow(2).sum().backward()
            adam_step(ob, 0.5)
        for pa, pb in zip(a.parameters(), b.parameters()):
            torch.testing.assert_close(pa, pb)
            assert pb.grad is None and float(ob.state[pb]["step"]) == float(oa.state[pa]["step"])

    steps(4)
    # a resumed optimizer (new state tensors) is followed, not the cached old ones
    ob.load_state_dict(copy.deepcopy(oa.state_dict()))
    steps(2)
