"""RWR — reward-weighted regression (Peters & Schaal 2007; Dayan & Hinton 1997), in rllab's
episodic batch form (Duan et al. 2016).

Policy search as weighted maximum likelihood (an EM step): collect a batch with the stochastic
policy π_old, weight every sampled action by a non-negative transform u of how good it was, then
fit the policy to the re-weighted actions,

    θ ← argmax_θ Σ_t u_t log π_θ(a_t|s_t) / Σ_t u_t.

"How good" is the advantage Â_t = Ĝ_t − b(s_t) of the discounted return to go Ĝ_t over rllab's
linear time-feature baseline b (``baseline='value'``: a critic V regressed on Ĝ; ``'none'``:
Ĝ_t itself). Weights
(``weighting``):

    'shift':  u_t = Â_t − min_k Â_k                (rllab: shifted by the iteration's minimum)
    'exp':    u_t = exp(β (Â_t − max_k Â_k) / std(Â))   (the exponential transform of RWR)

Both are non-negative and invariant to adding a constant to every Â (and to rescaling them).
The fit is ``fit_iters`` iterations of L-BFGS on the weighted negative log-likelihood, as rllab
does (or Adam epochs with ``optimizer='adam'``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor

from policylab.config import BaseConfig, in_range, one_of, positive
from policylab.data import RolloutBuffer, collect, discounted_returns
from policylab.data.baselines import RolloutLinearBaseline
from policylab.data.sequence import (
    RecurrentState,
    SequenceBuffer,
    collect_sequences,
)
from policylab.fast.lbfgs_passes import (
    FIT_PASSES,
    GRAD_MODES,
    choose_fit,
    numpy_dist,
)
from policylab.nn import ActorCritic
from policylab.nn.fit import fit_critic, fit_policy, fit_recurrent_critic
from policylab.nn.recurrent import build_recurrent, check_recurrent_config, is_recurrent
from policylab.registry import register
from policylab.run import Run


@dataclass
class Config(BaseConfig):
    speed_options: ClassVar[frozenset[str]] = frozenset({"gradient", "fit_passes"})
    total_timesteps: int = 200_000
    """Environment steps to train for, summed over all environment copies."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_workers: int = 0
    """Ray rollout workers sharing the num_envs copies (0: sample in this process)."""
    num_steps: int = 250
    """Steps per copy per iteration; the batch is num_envs·num_steps transitions."""
    gamma: float = 0.99
    """Discount factor γ of the return to go Ĝ_t."""
    baseline: str = "linear"
    """b(s_t): 'linear' (rllab's time-feature baseline, ridge-fitted each batch), 'value' (a
    learned critic regressed on Ĝ) or 'none'."""
    weighting: str = "shift"
    """u(Â): 'shift' (Â − min Â, rllab) or 'exp' (exp(β (Â − max Â) / std Â))."""
    beta: float = 1.0
    """β of weighting='exp' (larger: greedier weights)."""
    optimizer: str = "lbfgs"
    """Weighted maximum-likelihood fit: 'lbfgs' (rllab) or 'adam'."""
    fit_iters: int = 50
    """L-BFGS iterations (optimizer='lbfgs') or Adam epochs (optimizer='adam') per batch."""
    learning_rate: float = 1e-3
    """Adam step size (optimizer='adam'); L-BFGS starts at step 1 with a line search."""
    batch_size: int = 500
    """Adam minibatch size (optimizer='adam')."""
    linear_reg: float = 1e-5
    """Initial ridge coefficient of the linear baseline."""
    bootstrap_truncated: bool = True
    """With the linear baseline: at a time-limit cut, bootstrap the advantages and the baseline's
    return targets from b(final observation) (True), or end the path there with value 0, as
    rllab's sampler does for every path end, horizon cuts included (False: the paper's code)."""
    vf_learning_rate: float = 1e-3
    """Adam step size of the critic (baseline='value')."""
    vf_iters: int = 5
    """Passes of minibatch regression of the critic on Ĝ per iteration (baseline='value')."""
    vf_batch_size: int = 256
    """Minibatch size of the critic regression (baseline='value')."""
    hidden: tuple[int, ...] = (32, 32)
    """Hidden layer sizes of the policy MLP."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    policy: str = "mlp"
    """'mlp' (feed-forward, ``hidden``), or 'gru' / 'lstm': one recurrent layer fed [obs,
    previous action]; the fit goes through whole env columns (docs/internals.md, "Recurrent
    policies")."""
    rnn_hidden: int = 32
    """Units of the recurrent layer (policy='gru'/'lstm'; rllab: 32)."""
    gradient: str = "auto"
    """The fit's gradient: 'closed_form' (policylab.nn.score: the MLP's backward written out,
    in NumPy), 'autograd', or 'auto' (the closed form where the policy is a plain MLP). The
    same gradient up to float rounding; not part of a benchmark run's identity."""
    fit_passes: str = "whole"
    """The L-BFGS fit's closed-form passes: 'whole' (each evaluation one pass over the batch) or
    'blocked' (row blocks of 2,048 that stay in cache, summed: ~1.25× faster a pass at the
    paper's batch, equal to 'whole' to float rounding; policylab.fast.lbfgs_passes). Where the
    closed-form gradient runs; not part of a benchmark run's identity."""

    def validate(self) -> None:
        super().validate()
        one_of(self, "gradient", GRAD_MODES)
        one_of(self, "fit_passes", FIT_PASSES)
        positive(self, "num_envs", "num_steps", "beta", "fit_iters", "learning_rate",
                 "batch_size", "linear_reg", "vf_learning_rate", "vf_iters", "vf_batch_size")
        in_range(self, "gamma", 0.0, 1.0)
        one_of(self, "baseline", ("linear", "value", "none"))
        one_of(self, "weighting", ("shift", "exp"))
        one_of(self, "optimizer", ("lbfgs", "adam"))
        check_recurrent_config(self)


# ----------------------------------------------------------------------------- weights and loss
def rwr_weights(adv: Tensor, weighting: str = "shift", beta: float = 1.0) -> Tensor:
    """u_t ≥ 0, normalised to mean 1 (all ones when every Â_t is equal).

        'shift':  u = Â − min Â
        'exp':    u = exp(β (Â − max Â) / std Â)

    Invariant to Â → Â + c (and Â → kÂ, k > 0).  Shapes: (B,) → (B,).
    """
    if weighting == "shift":
        u = adv - adv.min()
    elif weighting == "exp":
        std = adv.std(correction=0)
        u = torch.exp(beta * (adv - adv.max()) / std) if std > 0 else torch.ones_like(adv)
    else:
        raise ValueError(f"weighting={weighting!r}; use 'shift' or 'exp'")
    total = u.sum()
    return u * (len(u) / total) if total > 0 else torch.ones_like(adv)


# The loss −Σ u_t log π_θ(a_t|s_t) / Σ u_t (weighted_nll) and its fit by L-BFGS or Adam
# (fit_policy) are policylab.nn.fit's, shared with REPS.


# ----------------------------------------------------------------------------- update
def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    if cfg.policy != "mlp":
        return build_recurrent(cfg, observation_space, action_space,
                               critic=cfg.baseline == "value")
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, critic=cfg.baseline == "value",
                       log_std_init=cfg.log_std_init)


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    obs_shape = tuple(run.observation_space.shape)
    lin = RolloutLinearBaseline(obs_shape, cfg.num_envs, cfg.linear_reg, cfg.bootstrap_truncated)
    tracked: dict[str, Any] = {"policy": policy}
    vf_opt = None
    if cfg.baseline == "linear":
        tracked.update(lin.tracked())
    elif cfg.baseline == "value":
        vf_opt = torch.optim.Adam(policy.critic_parameters(), lr=cfg.vf_learning_rate)
        tracked["vf_optimizer"] = vf_opt
    carried = RecurrentState(policy, cfg.num_envs) if is_recurrent(policy) else None
    if carried is not None:
        tracked["recurrent_state"] = carried  # the carry at the rollout boundary
    run.track(**tracked)
    buf = (RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                    run.action_space) if carried is None else
           SequenceBuffer.for_policy(cfg.num_steps, cfg.num_envs, run.observation_space,
                                     run.action_space, policy))
    T, N = cfg.num_steps, cfg.num_envs
    obs = run.env.reset()
    while not run.done:
        value_fn = policy.value if cfg.baseline == "value" else None
        on_tr = lin.on_transition if cfg.baseline == "linear" else None
        # buf.value = b(s_t), buf.next_value = b(s_{t+1}) (zeros for 'none')
        if carried is None:
            obs = collect(run.env, buf, obs, policy.act_logp, value_fn, on_transition=on_tr)
        else:
            obs = collect_sequences(run.env, buf, obs, policy, carried,
                                    value=value_fn is not None, on_transition=on_tr)
        if cfg.baseline == "linear":
            lin.fill(buf)
        flat_obs = buf.obs.reshape(T * N, *obs_shape)
        # Ĝ_t = Σ_k γ^{k−t} r_k, bootstrapped from the baseline where the batch cuts an episode
        G = discounted_returns(buf.rew, buf.terminated, buf.truncated, cfg.gamma,
                               None if cfg.baseline == "none" else buf.next_value)
        adv = (G - buf.value).reshape(T * N)  # Â_t = Ĝ_t − b(s_t)
        weights = rwr_weights(adv, cfg.weighting, cfg.beta)
        act = buf.act.reshape(T * N, *buf.act.shape[2:])
        x = flat_obs  # what π reads: the observations, or (recurrent) whole env columns
        if carried is not None:
            buf.adv.copy_(weights.reshape(T, N))  # the weights travel with their sequences
            buf.v_target.copy_(G)
            x = buf.sequences()
        fast, passes = choose_fit(cfg, policy, sequences=carried is not None)
        with torch.no_grad():
            # a detached *copy*: log_std is a view of the parameter that the fit moves
            old = numpy_dist(policy, x) if fast else copy.deepcopy(policy.dist(x).detach())
        loss = fit_policy(cfg, policy, x, act, weights, passes=passes)
        with torch.no_grad():
            new = numpy_dist(policy, x) if fast else policy.dist(x)
            kl = float(old.kl(new).mean())
            entropy = float(new.entropy().mean())
        extra = {}
        if cfg.baseline == "linear":
            lin.fit(buf, G)  # for the next batch
        elif vf_opt is not None and carried is not None:
            extra["v_loss"] = fit_recurrent_critic(policy, vf_opt, buf, cfg.vf_iters,
                                                   max(T * N // cfg.vf_batch_size, 1))
        elif vf_opt is not None:
            extra["v_loss"] = fit_critic(policy, vf_opt, flat_obs, G.reshape(T * N),
                                         cfg.vf_iters, max(T * N // cfg.vf_batch_size, 1))
        ess = float(weights.sum() ** 2 / (weights ** 2).sum())
        run.log(weighted_nll=loss, kl=kl, entropy=entropy, weight_ess=ess / len(weights),
                **extra)
    return policy


register("rwr", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Peters & Schaal 2007; Duan et al. 2016",
         summary="reward-weighted regression: weighted max-likelihood fit, min-shifted returns")
