"""The closed-form Fisher-vector product (policylab.nn.fisher) against double backprop through
the mean KL, in float64, for Categorical and Gaussian heads, tanh and ReLU; and the TRPO / TNPG
steps it feeds."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from policylab.algos import tnpg, trpo
from policylab.errors import ConfigError
from policylab.nn import ActorCritic
from policylab.nn.fisher import choose_fvp, closed_form_fvp
from policylab.optim.trust_region import fisher_vector_product

OBS = gym.spaces.Box(-1, 1, (5,), np.float32)
SPACES = {"discrete": gym.spaces.Discrete(4), "box": gym.spaces.Box(-1, 1, (3,), np.float32)}


def _policy(kind: str, activation: str) -> ActorCritic:
    torch.manual_seed(0)
    pol = ActorCritic(OBS, SPACES[kind], hidden=(16, 8), activation=activation,
                      log_std_init=-0.3).double()
    with torch.no_grad():  # move the output layer off its near-zero init: non-uniform π
        for p in pol.actor_parameters():
            p.add_(0.3 * torch.randn_like(p))
    return pol


@pytest.mark.parametrize("kind", ["discrete", "box"])
@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_closed_form_equals_double_backprop(kind: str, activation: str) -> None:
    pol = _policy(kind, activation)
    obs = torch.randn(64, 5, dtype=torch.float64)
    params = pol.actor_parameters()
    with torch.no_grad():
        old = trpo.frozen(pol.dist(obs))
    ref = fisher_vector_product(lambda: trpo.mean_kl(old, pol.dist(obs)), params, damping=0.1)
    fast = closed_form_fvp(pol, obs, params, damping=0.1)
    assert fast is not None
    n = sum(p.numel() for p in params)
    for seed in range(3):
        v = torch.randn(n, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
        torch.testing.assert_close(fast(v), ref(v), rtol=1e-10, atol=1e-12)


def test_unsupported_policies_fall_back_or_say_why() -> None:
    pol = _policy("box", "tanh")
    obs = torch.randn(8, 5, dtype=torch.float64)
    params = pol.actor_parameters()
    assert closed_form_fvp(pol, obs, params[:-1], 0.1) is None  # another parameter layout
    assert choose_fvp("autograd", pol, obs, params, 0.1) is None
    # a subclass that reshapes the distribution (PCL's tanh-bounded mean): not the plain MLP's
    from policylab.nn.bounded import BoundedActorCritic

    bounded = BoundedActorCritic(OBS, SPACES["box"], hidden=(16, 8), activation="tanh").double()
    assert closed_form_fvp(bounded, obs, bounded.actor_parameters(), 0.1) is None
    assert closed_form_fvp(pol, obs, params, 0.1) is not None
    pol.pi.log_std = None  # no state-independent log σ: not the closed form's Gaussian
    assert closed_form_fvp(pol, obs, params, 0.1) is None
    with pytest.raises(ConfigError, match="fvp='closed_form' needs a feed-forward MLP"):
        choose_fvp("closed_form", pol, obs, params, 0.1)


@pytest.mark.parametrize("algo", [trpo, tnpg])
def test_steps_agree_with_the_autograd_reference(algo) -> None:
    """One TRPO / TNPG step with either product moves θ to the same place (float64)."""
    obs = torch.randn(256, 5, dtype=torch.float64)
    results = []
    for mode in ("autograd", "closed_form"):
        pol = _policy("box", "tanh")
        with torch.no_grad():
            act = pol.dist(obs).sample()
        adv = torch.randn(256, dtype=torch.float64)
        cfg = algo.Config(fvp=mode, cg_damping=0.01)
        algo.policy_step(cfg, pol, obs, act, adv)
        results.append(torch.cat([p.detach().reshape(-1) for p in pol.actor_parameters()]))
    torch.testing.assert_close(results[0], results[1], rtol=1e-9, atol=1e-10)


def test_bad_fvp_option_is_one_sentence() -> None:
    with pytest.raises(ConfigError, match="fvp"):
        trpo.Config(fvp="fast").validate()
