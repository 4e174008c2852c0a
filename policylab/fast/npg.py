"""TNPG's and TRPO's full-batch passes in NumPy: the speed path beside their torch definitions.

:func:`policylab.algos.tnpg.policy_step` and :func:`policylab.algos.trpo.policy_step` (autograd
on the surrogate, the closed-form or double-backprop Fisher-vector products of
:mod:`policylab.nn.fisher`) are the definitions. At the paper's setting (50,000 samples, the
100-50-25 tanh policy) an iteration spends most of its update in a few large passes — the
surrogate's forward and gradient, ~11 Fisher-vector products, the KL and surrogate of every
line-search candidate — and torch runs their products under MKL's reproducible branch
(``policylab/numerics.py``), ~4× slower on a 50,000 × 100 × 50 product than NumPy's pinned
OpenBLAS, which keeps the same bits on every machine of our kind. :class:`NumpyPasses` computes
the same quantities with :mod:`policylab.nn.fastmlp`'s NumPy MLP on zero-copy views of the
parameters (so ``set_flat_params`` shows through), equal to the torch passes to float32
rounding (``tests/unit/test_npg_numpy.py``):

- L(θ) = E[exp(logp − logp_old) Â] and KL̄(θ) = E_s[KL(π_old ‖ π_θ)] from one forward pass;
- g = ∇_θ L at θ_old by the closed-form backward (at θ_old the ratio is 1, so
  ∂L/∂logp = Â / B), with ∂logp/∂μ = (a − μ)/σ², ∂logp/∂log σ = z² − 1 (Gaussian) or
  ∂logp/∂z = onehot(a) − π (Categorical);
- (F + λI) v = E_s[J_sᵀ M_s J_s v] + λv, :mod:`policylab.nn.fisher`'s closed form: a
  forward-mode pass (J v, :func:`_jvp`, the NumPy twin of ``fastmlp.mlp_jvp``) and
  ``fastmlp.numpy_layers_backward`` (Jᵀ u) over activations taped once per update;
- s ≈ (F + λI)⁻¹ g by the same :func:`policylab.optim.trust_region.conjugate_gradient` (torch,
  on P-vectors: cheap).

Where it applies: a feed-forward :class:`~policylab.nn.actor_critic.ActorCritic` whose actor is a
plain MLP (``fastmlp.supports``) with float32 CPU weights and a Categorical or state-independent
Gaussian head, θ exactly its parameters. Anything else (recurrent policies, Q-Prop's own
objective) keeps the torch passes. The algorithm files reach this module through one line.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch
from torch import Tensor

from policylab.nn import fastmlp
from policylab.nn.fisher import FVP_MODES, choose_fvp
from policylab.nn.heads import _HALF_LOG_2PI
from policylab.optim.trust_region import NaturalGradient, conjugate_gradient

if TYPE_CHECKING:
    from policylab.nn.actor_critic import ActorCritic

__all__ = ["FVP_MODES", "PASSES", "NumpyPasses", "PolicyEval", "choose_fvp", "choose_passes"]

PASSES = ("torch", "numpy")
"""The ``passes`` option of TRPO and TNPG."""

_Layers = list[tuple[np.ndarray, np.ndarray, int]]


class PolicyEval(NamedTuple):
    """π_θ at the current parameters against π_old on the whole batch."""

    surrogate: float
    """L(θ) = E[exp(logp − logp_old) Â]."""
    kl: float
    """KL̄(θ) = E_s[KL(π_old(·|s) ‖ π_θ(·|s))]."""
    entropy: float
    """E_s[H(π_θ(·|s))]."""


def choose_passes(cfg: object, policy: object, obs: object, act: Tensor,
                  adv: Tensor) -> NumpyPasses | None:
    """The NumPy passes for a config's ``passes`` option: None (the torch passes) for 'torch',
    and for 'numpy' where :class:`NumpyPasses` does not apply (a recurrent policy's sequences,
    another head or network); otherwise :class:`NumpyPasses` at the current parameters."""
    if getattr(cfg, "passes", "torch") != "numpy":
        return None
    return NumpyPasses.build(policy, obs, act, adv)


def _jvp(layers: _Layers, tape: Sequence[np.ndarray], derivs: Sequence[np.ndarray | None],
         tangent: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """J v of the network's output at the taped input for a parameter tangent given as
    ``(dW (out, in), db (out,))`` per layer (``fastmlp.mlp_jvp``'s recursion):

        dz_l = dh_{l−1} W_lᵀ + h_{l−1} dW_lᵀ + db_l,   dh_l = φ'(z_l) ⊙ dz_l,   dh_0 = 0,

    with ``derivs[l]`` = φ'(z_l) precomputed (None: no activation). Shapes → ``(B, out_dim)``.
    """
    dh: np.ndarray | None = None
    for (w_t, _b, _code), h, d, (dw, db) in zip(layers, tape, derivs, tangent):
        dz = h @ dw.T
        dz += db
        if dh is not None:
            dz += dh @ w_t
        if d is not None:
            dz *= d
        dh = dz
    assert dh is not None
    return dh


class NumpyPasses:
    """The full-batch passes of one TRPO / TNPG step in NumPy, π_old taped at construction.

    Build with :meth:`build` (None where it does not apply); then :meth:`natural_gradient`
    (needs :meth:`set_fisher_rows` first) and :meth:`evaluate` at any parameters written with
    ``set_flat_params(policy.actor_parameters(), θ)``.

    Shapes: obs ``(B, obs_dim)``, act ``(B,)`` or ``(B, d)``, adv ``(B,)``; θ and every
    vector ``(P,)`` in ``policy.actor_parameters()`` order.
    """

    def __init__(self, policy: ActorCritic, obs: np.ndarray, act: np.ndarray,
                 adv: np.ndarray) -> None:
        params = policy.actor_parameters()
        net = policy._actor_net
        self.discrete = bool(policy.discrete)
        self.layers: _Layers = fastmlp.numpy_layers(net)  # views: set_flat_params shows through
        offset, off = {}, 0
        for p in params:
            offset[id(p)] = off
            off += p.numel()
        self.size = off
        # (slice of W, its shape, slice of b) per layer in θ's layout
        self._slices = [(slice(offset[id(lin.weight)], offset[id(lin.weight)] + lin.weight.numel()),
                         tuple(lin.weight.shape),
                         slice(offset[id(lin.bias)], offset[id(lin.bias)] + lin.bias.numel()))
                        for lin, _code in fastmlp.coded_linears(net)]
        self._log_std: np.ndarray | None = None
        self._ls_slice: slice | None = None
        if not self.discrete:
            ls = policy.pi.log_std
            self._log_std = ls.detach().numpy()
            self._ls_slice = slice(offset[id(ls)], offset[id(ls)] + ls.numel())
        self.obs, self.adv = obs, adv
        n = obs.shape[0]
        self.n = n
        # π_old: one taped forward at θ_old on the whole batch
        tape = [obs]
        y = fastmlp.numpy_layers_forward(self.layers, obs, outputs=tape)
        if self.discrete:
            self.act = act.astype(np.intp)
            self._rows = np.arange(n)
            self._logpi_old = self._log_softmax(y)  # (B, n) log π_old
            self._pi_old = np.exp(self._logpi_old)
            self.logp_old = self._logpi_old[self._rows, self.act]
            # ∂logp/∂z = onehot(a) − π
            dlogp = -self._pi_old
            dlogp[self._rows, self.act] += 1.0
        else:
            self.act = act
            self._mean_old = y.copy()  # (B, d)
            self._ls_old = self._log_std.copy()  # (d,): the parameter moves in place
            std_old = np.exp(self._ls_old)
            z = (act - y) / std_old
            self.logp_old = self._gauss_logp(z, self._ls_old)
        # L(θ_old) = E[1 · Â] (the ratio is exactly 1 at θ_old, as in the torch pass)
        self.surrogate_old = float(self._mean(adv))
        w = adv / np.float32(n)  # ∂L/∂logp = ratio · Â / B
        g = np.zeros(self.size, np.float32)
        if self.discrete:
            g_out = w[:, None] * dlogp
        else:
            g_out = w[:, None] * z / std_old  # ∂logp/∂μ = (a − μ)/σ²
            g[self._ls_slice] = (w[:, None] * (z * z - 1.0)).sum(0)  # ∂logp/∂log σ = z² − 1
        self._tape = tape
        self._g_out = g_out.astype(np.float32, copy=False)
        self._g = g
        self._fisher: tuple | None = None
        self._obs_tensor: object = None  # the batch as given (fisher_rows returns it at 1.0)

    @classmethod
    def build(cls, policy: object, obs: object, act: Tensor, adv: Tensor) -> NumpyPasses | None:
        """The passes at ``policy``'s current parameters, or None where they do not apply (see
        the module docstring)."""
        from policylab.nn.actor_critic import ActorCritic

        if (not isinstance(policy, ActorCritic) or type(policy).dist is not ActorCritic.dist
                or not isinstance(obs, Tensor) or obs.device.type != "cpu"
                or obs.dtype != torch.float32):
            return None
        net = getattr(policy, "_actor_net", None)
        if net is None or not fastmlp.numpy_supports(net):  # also: float32 CPU weights
            return None
        expected = list(net.parameters())
        if not policy.discrete:
            log_std = getattr(policy.pi, "log_std", None)
            if not (isinstance(log_std, torch.nn.Parameter) and log_std.ndim == 1
                    and log_std.dtype == torch.float32 and log_std.device.type == "cpu"):
                return None
            expected.append(log_std)
        if sorted(map(id, policy.actor_parameters())) != sorted(map(id, expected)):
            return None  # a shared critic torso, extra modules
        x = policy._flat(obs).detach().numpy()
        a = act.detach().numpy()
        if not policy.discrete and a.dtype != np.float32:
            return None
        passes = cls(policy, x, a, adv.detach().numpy().astype(np.float32, copy=False))
        passes._obs_tensor = obs
        return passes

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _mean(x: np.ndarray) -> np.float32:
        return np.float32(np.add.reduce(x, dtype=np.float32) / np.float32(x.shape[0]))

    @staticmethod
    def _log_softmax(y: np.ndarray) -> np.ndarray:
        z = y - y.max(-1, keepdims=True)
        return z - np.log(np.exp(z).sum(-1, keepdims=True))

    @staticmethod
    def _gauss_logp(z: np.ndarray, log_std: np.ndarray) -> np.ndarray:
        # log π(a|s) = Σ_i [−½ z_i² − log σ_i] − d/2 log 2π   (DiagGaussian.log_prob)
        return ((-0.5 * z * z - log_std).sum(-1)
                - np.float32(_HALF_LOG_2PI * z.shape[-1])).astype(np.float32, copy=False)

    def _views(self, flat: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(W-shaped, b-shaped)`` views of a θ-layout vector, per layer."""
        return [(flat[sw].reshape(shape), flat[sb]) for sw, shape, sb in self._slices]

    # ------------------------------------------------------------------ the passes
    def gradient(self) -> Tensor:
        """g = ∇_θ L(θ) at θ_old ``(P,)``. Consumes π_old's tape (call once, before the
        products when F's rows are the whole batch: :meth:`set_fisher_rows` copies them)."""
        if self._g_out is not None:
            tape = self._tape
            if self._fisher is not None and self._fisher[0] is tape:  # F's tape: keep it
                tape = [tape[0]] + [out.copy() if code == 2 else out
                                    for (_w, _b, code), out in zip(self.layers, tape[1:])]
            fastmlp.numpy_layers_backward(self.layers, self._views(self._g), tape,
                                          self._g_out)
            self._g_out = None
            self._tape = None
        return torch.from_numpy(self._g)

    def set_fisher_rows(self, obs_f: object) -> None:
        """Tape the network at θ_old on the rows F is estimated on (``fisher_rows``' draw, or the
        batch itself)."""
        if isinstance(obs_f, Tensor) and obs_f is not self._obs_tensor:
            x = obs_f.detach().numpy()
            tape = [x.reshape(x.shape[0], -1)]
            y = fastmlp.numpy_layers_forward(self.layers, tape[0], outputs=tape)
        elif self._tape is not None:  # the whole batch, π_old's tape not yet consumed
            tape = self._tape
            y = tape[-1]
        else:
            tape = [self.obs]
            y = fastmlp.numpy_layers_forward(self.layers, self.obs, outputs=tape)
        derivs = []
        for (_w, _b, code), out in zip(self.layers, tape[1:]):
            derivs.append((out > 0).astype(out.dtype) if code == 1 else
                          1.0 - out * out if code == 2 else None)
        if self.discrete:
            m = np.exp(self._log_softmax(y))  # p for M = diag(p) − p pᵀ
        else:
            m = np.exp(-2.0 * self._ls_old).astype(np.float32)  # 1/σ² for M = diag(1/σ²)
        scratch = [out.copy() if code == 2 else out
                   for (_w, _b, code), out in zip(self.layers, tape[1:])]
        self._fisher = (tape, derivs, m, scratch)

    def fvp(self, v: Tensor, damping: float) -> Tensor:
        """(F + λI) v for ``v`` ``(P,)``: J v forward, M, Jᵀ back, mean over F's rows; the
        log σ block of a Gaussian is 2·I (no cross terms at θ_old)."""
        assert self._fisher is not None, "call set_fisher_rows first"
        tape, derivs, m, scratch = self._fisher
        vn = v.detach().numpy()
        jv = _jvp(self.layers, tape, derivs, self._views(vn))  # (n_f, out)
        if self.discrete:
            mjv = m * (jv - (m * jv).sum(-1, keepdims=True))
        else:
            mjv = jv * m
        mjv /= np.float32(tape[0].shape[0])
        # numpy_layers_backward turns tanh outputs into δ ⊙ φ' in place: give it fresh copies
        hs = [tape[0]]
        for (_w, _b, code), out, buf in zip(self.layers, tape[1:], scratch):
            if code == 2:
                np.copyto(buf, out)
            hs.append(buf)
        out = np.empty(self.size, np.float32)
        fastmlp.numpy_layers_backward(self.layers, self._views(out), hs, mjv)
        if self._ls_slice is not None:
            out[self._ls_slice] = 2.0 * vn[self._ls_slice]
        out += np.float32(damping) * vn
        return torch.from_numpy(out)

    def natural_gradient(self, damping: float, cg_iters: int,
                         residual_tol: float = 1e-10) -> NaturalGradient:
        """:func:`policylab.optim.trust_region.natural_gradient` on these passes: g, s ≈
        (F + λI)⁻¹ g by ``cg_iters`` conjugate-gradient steps, sᵀFs and gᵀs."""
        g = self.gradient()

        def fvp(v: Tensor) -> Tensor:
            return self.fvp(v, damping)

        step_dir = conjugate_gradient(fvp, g, cg_iters, residual_tol)
        return NaturalGradient(g, step_dir, float(step_dir.dot(fvp(step_dir))),
                               float(g.dot(step_dir)))

    def evaluate(self) -> PolicyEval:
        """L(θ), KL̄(π_old ‖ π_θ) and the mean entropy at the parameters as they are now, from
        one forward pass over the batch."""
        y = fastmlp.numpy_layers_forward(self.layers, self.obs)
        if self.discrete:
            logpi = self._log_softmax(y)
            logp = logpi[self._rows, self.act]
            tiny = np.finfo(np.float32).min  # as Categorical.kl / entropy: 0 · (−inf) is 0
            lp_old, lp = np.maximum(self._logpi_old, tiny), np.maximum(logpi, tiny)
            kl = self._mean((self._pi_old * (lp_old - lp)).sum(-1))
            entropy = self._mean(-(np.exp(lp) * lp).sum(-1))
        else:
            ls = self._log_std
            std = np.exp(ls)
            logp = self._gauss_logp((self.act - y) / std, ls)
            # KL = Σ_i [½ (σ_p²/σ_q² + (μ_p − μ_q)²/σ_q² − 1) + log σ_q − log σ_p]
            var_ratio = np.exp(2.0 * (self._ls_old - ls))
            mean_term = np.square((self._mean_old - y) / std)
            kl = self._mean((0.5 * (var_ratio + mean_term - 1.0) + ls - self._ls_old).sum(-1))
            entropy = float(ls.sum() + (0.5 + _HALF_LOG_2PI) * y.shape[-1])
        ratio = np.exp(logp - self.logp_old)
        return PolicyEval(float(self._mean(ratio * self.adv)), float(kl), float(entropy))
