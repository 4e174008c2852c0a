"""DQN: targets against hand-computed values, the dueling head, target-network updates."""

from __future__ import annotations

import pytest
import torch

import policylab as pl
from policylab.algos.dqn import dqn_loss, q_target, update_target
from policylab.nn.qnets import QNetwork


def test_dqn_and_double_dqn_targets_by_hand():
    rew = torch.tensor([1.0, 0.5, -1.0])
    disc = torch.tensor([0.9, 0.9, 0.81])  # γ, γ, γ² (a 2-step sample)
    term = torch.tensor([0.0, 1.0, 0.0])
    q_next_target = torch.tensor([[2.0, 5.0], [3.0, 1.0], [4.0, -2.0]])
    q_next_online = torch.tensor([[9.0, 0.0], [0.0, 1.0], [0.0, 7.0]])
    # DQN: y = r + γ (1 − d) max_a' Q⁻(s', a')
    y = q_target(rew, disc, term, q_next_target)
    assert y.tolist() == pytest.approx([1 + 0.9 * 5, 0.5, -1 + 0.81 * 4])
    # Double DQN: a' = argmax Q(s', ·) = [0, 1, 1]; y = r + γ (1 − d) Q⁻(s', a')
    y2 = q_target(rew, disc, term, q_next_target, q_next_online)
    assert y2.tolist() == pytest.approx([1 + 0.9 * 2, 0.5, -1 + 0.81 * -2])


def test_huber_loss_on_the_taken_action():
    torch.manual_seed(0)
    net = QNetwork(3, 2, (8,))
    obs, act = torch.randn(4, 3), torch.tensor([0, 1, 1, 0])
    q_sa = net(obs)[torch.arange(4), act]
    y = q_sa.detach() + torch.tensor([0.5, -2.0, 0.0, 3.0])
    loss, stats = dqn_loss(net, obs, act, y)
    # huber(x) = ½x² for |x| ≤ 1, |x| − ½ beyond
    assert loss.item() == pytest.approx((0.125 + 1.5 + 0.0 + 2.5) / 4, rel=1e-5)
    assert stats[1].item() == pytest.approx(q_sa.mean().item(), rel=1e-5)


def test_dueling_head_is_value_plus_centred_advantage():
    torch.manual_seed(0)
    net = QNetwork(3, 4, (16, 16), dueling=True)
    obs = torch.randn(5, 3)
    q = net(obs)
    h = net.torso_act(net.torso(obs))
    assert torch.allclose(q.mean(-1), net.value(h).squeeze(-1), atol=1e-6)
    assert net.act(obs).shape == (5,) and net.act(obs).dtype == torch.long


def test_target_update_copy_and_polyak():
    a, b = QNetwork(2, 2, (4,)), QNetwork(2, 2, (4,))
    old = [p.clone() for p in b.parameters()]
    update_target(b, a, 0.25)
    for pb, pa, po in zip(b.parameters(), a.parameters(), old):
        assert torch.allclose(pb, 0.25 * pa + 0.75 * po)
    update_target(b, a, 1.0)
    assert all(torch.equal(pa, pb) for pa, pb in zip(a.parameters(), b.parameters()))


@pytest.mark.parametrize("algo", ["dqn"])
def test_discrete_only_message(algo):
    with pytest.raises(pl.errors.EnvError, match="needs a Discrete action space"):
        pl.train(algo, "Pendulum-v1", total_timesteps=10)
