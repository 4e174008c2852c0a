"""REPS — relative entropy policy search (Peters, Mülling & Altün 2010), in its episodic form
with a state-feature baseline (Deisenroth, Neumann & Peters 2013, §2.4.2; rllab's REPS settings,
Duan et al. 2016).

Each sample t of the batch (collected with π_old) is a state s_t, an action a_t and its
discounted return to go Ĝ_t. REPS looks for the re-weighting q of the samples that maximises the
expected return while staying close to the data, KL(q ‖ p) ≤ ε (p uniform over the batch), and
keeps the state-feature averages of the data, Σ_t q_t φ(s_t) = φ̄ (so the weights judge actions,
not the states they were taken in). Its Lagrangian dual in the temperature η > 0 and the
feature multipliers v,

    g(η, v) = η ε + η log (1/B) Σ_t exp(δ_t / η),      δ_t = Ĝ_t − vᵀ(φ(s_t) − φ̄),

is convex; vᵀφ(s) acts as a baseline V(s). It is minimised with SciPy's L-BFGS-B (η bounded
below, analytic gradient, the log-sum-exp shifted by max δ). The solution gives the weights

    q_t = softmax(δ / η)_t,      KL(q ‖ p) = Σ_t q_t log(B q_t) = ε when the bound is active,

and the policy is fitted to them by weighted maximum likelihood,
θ ← argmax_θ Σ_t q_t log π_θ(a_t|s_t) (``fit_iters`` L-BFGS iterations, as rllab).

φ(s) are rllab's features [o, o², t/100, (t/100)², (t/100)³] (o clipped to ±10; the constant
drops out after centring), each column centred and scaled to unit variance before the solve —
which leaves q unchanged (only the span of the columns matters) and keeps L-BFGS-B well
conditioned. ``baseline='none'`` solves for η alone (δ_t = Ĝ_t).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
import scipy.optimize
import torch

from policylab.config import BaseConfig, in_range, non_negative, one_of, positive
from policylab.data import RolloutBuffer, collect, discounted_returns
from policylab.data.baselines import EpisodeClock, time_features
from policylab.fast.lbfgs_passes import (
    FIT_PASSES,
    GRAD_MODES,
    choose_fit,
    numpy_dist,
)
from policylab.nn import ActorCritic
from policylab.nn.fit import fit_policy
from policylab.registry import register
from policylab.run import Run


@dataclass
class Config(BaseConfig):
    speed_options: ClassVar[frozenset[str]] = frozenset({"gradient", "fit_passes"})
    total_timesteps: int = 200_000
    """Environment steps to train for, summed over all environment copies."""
    num_envs: int = 8
    """Parallel environment copies."""
    num_steps: int = 250
    """Steps per copy per iteration; the batch is num_envs·num_steps transitions."""
    epsilon: float = 0.5
    """ε, the bound on KL(q ‖ p) between re-weighted and sampled data (rllab: 0.5)."""
    gamma: float = 0.99
    """Discount factor γ of the return to go Ĝ_t."""
    baseline: str = "linear"
    """'linear': the state-feature baseline vᵀφ(s) solved in the dual; 'none': δ_t = Ĝ_t."""
    dual_l2: float = 0.0
    """L2 penalty ½ λ ‖v‖² on the (standardized) feature multipliers in the dual."""
    eta_init: float = 1.0
    """Initial η (each solve then starts from the previous η, with v = 0)."""
    dual_iters: int = 200
    """Maximum L-BFGS-B iterations of the dual."""
    optimizer: str = "lbfgs"
    """Weighted maximum-likelihood fit: 'lbfgs' (rllab) or 'adam'."""
    fit_iters: int = 50
    """L-BFGS iterations (or Adam epochs) of the policy fit per batch."""
    learning_rate: float = 1e-3
    """Adam step size (optimizer='adam')."""
    batch_size: int = 500
    """Adam minibatch size (optimizer='adam')."""
    hidden: tuple[int, ...] = (32, 32)
    """Hidden layer sizes of the policy MLP."""
    activation: str = "tanh"
    """Hidden activation."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy (Box actions)."""
    gradient: str = "auto"
    """The policy fit's gradient: 'closed_form' (policylab.nn.score), 'autograd', or 'auto' (the
    closed form where the policy is a plain MLP). The same gradient up to float rounding; not
    part of a benchmark run's identity."""
    fit_passes: str = "whole"
    """The L-BFGS fit's closed-form passes: 'whole' (each evaluation one pass over the batch) or
    'blocked' (row blocks of 2,048 that stay in cache, summed: ~1.25× faster a pass at the
    paper's batch, equal to 'whole' to float rounding; policylab.fast.lbfgs_passes). Where the
    closed-form gradient runs; not part of a benchmark run's identity."""

    def validate(self) -> None:
        super().validate()
        one_of(self, "gradient", GRAD_MODES)
        one_of(self, "fit_passes", FIT_PASSES)
        positive(self, "num_envs", "num_steps", "epsilon", "eta_init", "dual_iters",
                 "fit_iters", "learning_rate", "batch_size")
        non_negative(self, "dual_l2")
        in_range(self, "gamma", 0.0, 1.0)
        one_of(self, "baseline", ("linear", "none"))
        one_of(self, "optimizer", ("lbfgs", "adam"))


# ----------------------------------------------------------------------------- the dual
ETA_MIN = 1e-8
"""Lower bound of η in the L-BFGS-B solve (g is finite and smooth for every η > 0)."""


def reps_dual(x: np.ndarray, R: np.ndarray, Psi: np.ndarray, epsilon: float,
              l2: float = 0.0) -> tuple[float, np.ndarray]:
    """g(η, v) and its gradient at x = [η, v].

        δ = R − Ψ v,     g = η ε + η log mean exp(δ / η) + ½ λ ‖v‖²
        ∂g/∂η = ε + log mean exp(δ / η) − Σ_t q_t δ_t / η,     ∂g/∂v = −Ψᵀ q + λ v

    with q = softmax(δ / η); the log-mean-exp is computed shifted by max δ.
    Shapes: x (1 + k,), R (B,), Psi (B, k) → (scalar, (1 + k,)).
    """
    eta, v = float(x[0]), x[1:]
    delta = R - Psi @ v
    dmax = float(delta.max())
    e = np.exp((delta - dmax) / eta)  # (B,) in (0, 1]
    log_mean = float(np.log(e.mean()))  # log mean exp((δ − max δ)/η)
    q = e / e.sum()
    g = eta * epsilon + dmax + eta * log_mean + 0.5 * l2 * float(v @ v)
    d_eta = epsilon + log_mean - float(q @ (delta - dmax)) / eta
    d_v = -(Psi.T @ q) + l2 * v
    return g, np.concatenate([[d_eta], d_v])


class DualSolution(NamedTuple):
    """The minimiser of g and what it implies. Shapes: v (k,), weights (B,)."""

    eta: float  # η
    v: np.ndarray  # (k,) feature multipliers
    weights: np.ndarray  # (B,) q_t = softmax(δ/η)_t, summing to 1
    kl: float  # KL(q ‖ uniform) = Σ_t q_t log(B q_t), ≤ ε
    dual: float  # g(η, v)
    iterations: int  # L-BFGS-B iterations used


def solve_dual(R: np.ndarray, Psi: np.ndarray, epsilon: float, eta0: float = 1.0,
               l2: float = 0.0, maxiter: int = 200) -> DualSolution:
    """Minimise g(η, v) with L-BFGS-B from (η0, v = 0), η ≥ ETA_MIN; return η, v, the weights
    q = softmax(δ/η) and KL(q ‖ uniform) (= ε when the bound is active, < ε otherwise).

    The solve runs on R' = (R − max R) / std R: q is unchanged by that shift and scale (η and v
    scale with R), and the solver's relative tolerances then mean the same for any reward
    scale. Shapes: R (B,), Psi (B, k) (k may be 0).
    """
    R = np.asarray(R, dtype=np.float64)
    Psi = np.asarray(Psi, dtype=np.float64).reshape(len(R), -1)
    k = Psi.shape[1]
    shift, scale = float(R.max()), float(R.std())
    scale = scale if scale > 0 else 1.0
    Rs = (R - shift) / scale
    x0 = np.concatenate([[max(float(eta0) / scale, ETA_MIN)], np.zeros(k)])
    bounds = [(ETA_MIN, None)] + [(None, None)] * k
    # ½λ‖v‖² in the original units is ½(λ·scale)‖v'‖² in the scaled ones (v = scale·v')
    res = scipy.optimize.minimize(reps_dual, x0, args=(Rs, Psi, epsilon, l2 * scale), jac=True,
                                  method="L-BFGS-B", bounds=bounds,
                                  options={"maxiter": int(maxiter)})
    eta, v = float(res.x[0]), res.x[1:].copy()
    z = (Rs - Psi @ v) / eta
    q = np.exp(z - z.max())
    q /= q.sum()
    kl = float(np.sum(q * np.log(np.maximum(len(q) * q, 1e-300))))
    return DualSolution(eta * scale, v * scale, q, kl, float(res.fun) * scale + shift,
                        int(res.nit))


def standardized_features(phi: np.ndarray) -> np.ndarray:
    """Ψ = (φ − φ̄) / std φ per column, constant columns dropped.  Shapes: (B, k) → (B, k')."""
    centred = phi - phi.mean(axis=0)
    std = centred.std(axis=0)
    keep = std > 1e-8 * max(1.0, float(np.abs(phi).max()))
    return centred[:, keep] / std[keep]


class DualState:
    """η of the last solve, the next solve's start; a tracked (checkpointed) object."""

    def __init__(self, eta_init: float) -> None:
        self.eta = float(eta_init)

    def state_dict(self) -> dict[str, Any]:
        return {"eta": self.eta}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.eta = float(state["eta"])


# ----------------------------------------------------------------------------- train
def build_policy(cfg: Config, observation_space, action_space) -> ActorCritic:
    return ActorCritic(observation_space, action_space, hidden=cfg.hidden,
                       activation=cfg.activation, critic=False, log_std_init=cfg.log_std_init)


def train(cfg: Config, run: Run) -> ActorCritic:
    policy = build_policy(cfg, run.observation_space, run.action_space)
    obs_shape = tuple(run.observation_space.shape)
    dual = DualState(cfg.eta_init)
    clock = EpisodeClock(cfg.num_envs)
    run.track(policy=policy, dual=dual, episode_clock=clock)
    buf = RolloutBuffer.for_spaces(cfg.num_steps, cfg.num_envs, run.observation_space,
                                   run.action_space)
    T, N = cfg.num_steps, cfg.num_envs
    obs = run.env.reset()
    while not run.done:
        obs = collect(run.env, buf, obs, policy.act_logp, on_transition=clock.on_transition)
        t = clock.pop().reshape(T * N)
        flat_obs = buf.obs.reshape(T * N, *obs_shape)
        # Ĝ_t = Σ_k γ^{k−t} r_k within the batch (episodes cut by the batch end are not
        # bootstrapped: REPS has no value function to bootstrap from)
        G = discounted_returns(buf.rew, buf.terminated, buf.truncated, cfg.gamma)
        R = G.reshape(T * N).numpy().astype(np.float64)
        if cfg.baseline == "linear":
            Psi = standardized_features(time_features(flat_obs.numpy(), t))
        else:
            Psi = np.zeros((T * N, 0))
        sol = solve_dual(R, Psi, cfg.epsilon, dual.eta, cfg.dual_l2, cfg.dual_iters)
        dual.eta = sol.eta
        weights = torch.as_tensor(sol.weights * len(sol.weights), dtype=torch.float32)
        act = buf.act.reshape(T * N, *buf.act.shape[2:])
        fast, passes = choose_fit(cfg, policy)
        with torch.no_grad():
            # a detached *copy*: log_std is a view of the parameter that the fit moves
            old = (numpy_dist(policy, flat_obs) if fast
                   else copy.deepcopy(policy.dist(flat_obs).detach()))
        loss = fit_policy(cfg, policy, flat_obs, act, weights, passes=passes)
        with torch.no_grad():
            new = numpy_dist(policy, flat_obs) if fast else policy.dist(flat_obs)
            policy_kl = float(old.kl(new).mean())
            entropy = float(new.entropy().mean())
        ess = 1.0 / float(np.sum(sol.weights ** 2)) / len(sol.weights)
        run.log(eta=sol.eta, sample_kl=sol.kl, dual=sol.dual, dual_iterations=sol.iterations,
                weight_ess=ess, policy_kl=policy_kl, weighted_nll=loss, entropy=entropy)
    return policy


register("reps", Config, build_policy, train, action_spaces=("discrete", "box"),
         paper="Peters et al. 2010; Duan et al. 2016",
         summary="relative entropy policy search: KL-bounded dual (L-BFGS-B), weighted ML fit")
