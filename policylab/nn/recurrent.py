"""Recurrent policies (GRU / LSTM) for the partially observable tasks.

rllab's recurrent policy (Duan et al. 2016) is one GRU layer of 32 tanh units whose input is the
observation *and the previous action*, a linear Gaussian mean on the hidden state and a
state-independent log-std; the paper's text says one LSTM layer of 32 units.  Both are here,
with a Categorical head for Discrete actions.

**The cell equations live in one place**, as pure functions of stacked parameters
(:func:`gru_cell`, :func:`lstm_cell`).  They are PyTorch's own (``torch.nn.GRU`` /
``torch.nn.LSTM``, gate order r, z, n and i, f, g, o; tests/unit/test_recurrent.py checks them
against torch) and broadcast over any leading dimensions, so a population of ``P`` members steps
with weights stacked ``(P, 3H, D)``:

    GRU:   r = σ(W_ir x + b_ir + W_hr h + b_hr)      z = σ(W_iz x + b_iz + W_hz h + b_hz)
           n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))      h' = (1 − z) ⊙ n + z ⊙ h
    LSTM:  i, f, o = σ(·), g = tanh(·) of W_i* x + b_i* + W_h* h + b_h*
           c' = f ⊙ c + i ⊙ g      h' = o ⊙ tanh(c')

**State ("carry").**  Everything a step needs from the past is one flat tensor per env copy,
``carry (N, C)`` = ``[h | c (LSTM only) | encoded previous action]``.  An episode start zeroes
the whole carry, which resets the hidden state *and* makes the previous action zero, as rllab
does.  The previous action is encoded as a one-hot vector (Discrete) or the sampled action
itself (Box).  The critic of the actor-critic methods is its own recurrent net (same input, own
carry): on the partially observable tasks an MLP on the observation cannot tell apart states
that the policy distinguishes (a velocity it has to infer), and a separate net keeps the actor's
parameters θ — what TRPO/TNPG step and what their Fisher matrix is over — apart from the critic.

**Sequences.**  Acting calls :meth:`RecurrentActorCritic.act_step` once per env step; losses
recompute whole sequences (:meth:`RecurrentActorCritic.dist`, :meth:`~RecurrentActorCritic.value`)
from a :class:`policylab.data.sequence.SequenceBatch`: time-major ``(L, B)`` steps, the carry at
each sequence start, the episode-start flags and a validity mask.  Both use the gate functions
above (:func:`gru_gates`, :func:`lstm_gates`) — the recompute on the fast paths of
:attr:`RecurrentActorCritic.fused` (PyTorch's fused LSTM kernel, :class:`GRUSequence`) — so
recomputed log-probabilities equal the acting ones to float rounding (tested to 1e-6).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from policylab.errors import ConfigError, EnvError
from policylab.nn.heads import Distribution, make_head
from policylab.nn.mlp import init_linear

if TYPE_CHECKING:
    from policylab.data.sequence import SequenceBatch

RECURRENT_KINDS = ("gru", "lstm")
"""Recurrent cells: ``policy='gru'`` or ``'lstm'``."""

POLICY_KINDS = ("mlp", *RECURRENT_KINDS)
"""Values of the algorithms' ``policy`` config field."""

GATES = {"gru": 3, "lstm": 4}
"""Gate blocks stacked in the weight matrices (rows ``GATES[kind] · H``)."""


# ----------------------------------------------------------------------------- cell equations
def _affine(x: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """x Wᵀ + b over leading dims: x ``(..., B, D)``, w ``(..., G, D)``, b ``(..., G)``."""
    return torch.matmul(x, w.transpose(-1, -2)) + b.unsqueeze(-2)


def gru_cell(x: Tensor, h: Tensor, w_ih: Tensor, w_hh: Tensor, b_ih: Tensor,
             b_hh: Tensor) -> Tensor:
    """One GRU step (``torch.nn.GRU``'s equations, gates r, z, n), a pure function.

    Shapes: x ``(..., B, D)``, h ``(..., B, H)``, w_ih ``(..., 3H, D)``, w_hh ``(..., 3H, H)``,
    b_ih, b_hh ``(..., 3H)``; returns h' ``(..., B, H)``.  Leading dims (e.g. ``P`` population
    members) broadcast.
    """
    return gru_from_input(_affine(x, w_ih, b_ih), h, w_hh, b_hh)


def gru_from_input(gi: Tensor, h: Tensor, w_hh: Tensor, b_hh: Tensor) -> Tensor:
    """:func:`gru_cell` given its input projection ``gi = W_i x + b_i`` ``(..., B, 3H)`` (a
    sequence's projections are one matrix product over all its steps)."""
    return gru_gates(gi, _affine(h, w_hh, b_hh), h)


def gru_gates(gi: Tensor, gh: Tensor, h: Tensor, saved: list[Tensor] | None = None) -> Tensor:
    """The GRU update from both projections, gi = W_i x + b_i and gh = W_h h + b_h
    ``(..., B, 3H)`` (rows r, z, n): r, z = σ(gi + gh) on the first 2H, n = tanh(gi_n + r ⊙ gh_n),
    h' = (1 − z) ⊙ n + z ⊙ h.  ``saved`` collects ``[r | z | n | gh_n]`` for a hand-written
    backward (:class:`GRUSequence`)."""
    H = h.shape[-1]
    i_rz, i_n = gi.split_with_sizes((2 * H, H), -1)
    h_rz, h_n = gh.split_with_sizes((2 * H, H), -1)
    rz = torch.sigmoid(i_rz + h_rz)
    r, z = rz.chunk(2, -1)
    n = torch.tanh(i_n + r * h_n)
    if saved is not None:
        saved.append(torch.cat([rz, n, h_n], -1))
    return n + z * (h - n)  # (1 − z) n + z h


def lstm_cell(x: Tensor, h: Tensor, c: Tensor, w_ih: Tensor, w_hh: Tensor, b_ih: Tensor,
              b_hh: Tensor) -> tuple[Tensor, Tensor]:
    """One LSTM step (``torch.nn.LSTM``'s equations, gates i, f, g, o), a pure function.

    Shapes: x ``(..., B, D)``, h, c ``(..., B, H)``, w_ih ``(..., 4H, D)``, w_hh ``(..., 4H, H)``,
    b_ih, b_hh ``(..., 4H)``; returns (h', c') ``(..., B, H)`` each.
    """
    return lstm_from_input(_affine(x, w_ih, b_ih), h, c, w_hh, b_hh)


def lstm_from_input(gi: Tensor, h: Tensor, c: Tensor, w_hh: Tensor, b_hh: Tensor
                    ) -> tuple[Tensor, Tensor]:
    """:func:`lstm_cell` given its input projection ``gi = W_i x + b_i`` ``(..., B, 4H)``."""
    return lstm_gates(gi, _affine(h, w_hh, b_hh), c)


def lstm_gates(gi: Tensor, gh: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """The LSTM update from both projections gi = W_i x + b_i, gh = W_h h + b_h
    ``(..., B, 4H)`` (rows i, f, g, o): c' = σ(f) ⊙ c + σ(i) ⊙ tanh(g), h' = σ(o) ⊙ tanh(c')."""
    i, f, g, o = (gi + gh).chunk(4, -1)
    c_new = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c_new), c_new


def cell_step(kind: str, x: Tensor, state: Tensor, w_ih: Tensor, w_hh: Tensor, b_ih: Tensor,
              b_hh: Tensor) -> tuple[Tensor, Tensor]:
    """One step of ``kind`` on a flat state: GRU ``state = h``, LSTM ``state = [h | c]``.

    Returns (output h' ``(..., B, H)``, state' of the same shape as ``state``).  The one entry
    point for single networks and stacked populations alike.
    """
    return step_from_input(kind, _affine(x, w_ih, b_ih), state, w_hh, b_hh)


def step_from_input(kind: str, gi: Tensor, state: Tensor, w_hh: Tensor, b_hh: Tensor
                    ) -> tuple[Tensor, Tensor]:
    """:func:`cell_step` given the input projection ``gi = W_i x + b_i`` ``(..., B, G·H)``."""
    if kind == "gru":
        h = gru_from_input(gi, state, w_hh, b_hh)
        return h, h
    h, c = state.chunk(2, -1)
    h, c = lstm_from_input(gi, h, c, w_hh, b_hh)
    return h, torch.cat([h, c], -1)


def _gru_loop(gi: Tensor, h: Tensor, keep: Tensor, w_hh: Tensor, b_hh: Tensor,
              h_ins: list[Tensor] | None = None, gates: list[Tensor] | None = None) -> Tensor:
    """GRU outputs ``(L, B, H)`` over input projections ``gi (L, B, 3H)`` from ``h (B, H)``,
    multiplying the state by ``keep (L, B, 1)`` (0 at episode starts) before each step; appends
    each step's (reset) input state to ``h_ins`` and its gates to ``gates`` when given."""
    w_hh_t = w_hh.t()
    resets = (keep < 1).any(2).any(1).tolist()  # steps where some sequence is reset
    out = []
    for gi_t, keep_t, reset in zip(gi.unbind(0), keep.unbind(0), resets):
        if reset:
            h = h * keep_t
        if h_ins is not None:
            h_ins.append(h)
        h = gru_gates(gi_t, torch.addmm(b_hh, h, w_hh_t), h, gates)
        out.append(h)
    return torch.stack(out)


class GRUSequence(torch.autograd.Function):
    """:func:`gru_gates` over a whole sequence with resets, as one autograd node.

    Forward runs the loop without building a graph; backward is back-propagation through time
    written out (the derivative of :func:`gru_gates`, from the gates the forward saved), so a
    first-order gradient costs two plain loops instead of an autograd graph of ~12 nodes per
    step.  Under ``create_graph`` (TRPO's Fisher-vector products) backward instead
    re-runs :func:`_gru_loop` with autograd and differentiates it, so the gradient is itself
    differentiable.

    ``apply(gi (L, B, 3H), h0 (B, H), keep (L, B, 1), w_hh (3H, H), b_hh (3H,)) -> (L, B, H)``.
    """

    @staticmethod
    def forward(ctx: Any, gi: Tensor, h0: Tensor, keep: Tensor, w_hh: Tensor, b_hh: Tensor
                ) -> Tensor:
        h_ins: list[Tensor] = []
        gates: list[Tensor] = []
        out = _gru_loop(gi, h0, keep, w_hh, b_hh, h_ins, gates)
        ctx.save_for_backward(gi, h0, keep, w_hh, b_hh, torch.stack(h_ins), torch.stack(gates))
        return out

    @staticmethod
    def backward(ctx: Any, d_out: Tensor) -> tuple[Tensor | None, ...]:
        gi, h0, keep, w_hh, b_hh, h_ins, gates = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph: differentiate the autograd loop instead
            inputs = [x for x, need in zip((gi, h0, w_hh, b_hh), ctx.needs_input_grad[:2]
                                           + ctx.needs_input_grad[3:]) if need]
            out = _gru_loop(gi, h0, keep, w_hh, b_hh)
            grads = iter(torch.autograd.grad(out, inputs, d_out, create_graph=True,
                                             allow_unused=True))
            need = ctx.needs_input_grad
            return (next(grads) if need[0] else None, next(grads) if need[1] else None, None,
                    next(grads) if need[3] else None, next(grads) if need[4] else None)
        r, z, n, h_n = gates.chunk(4, -1)  # (L, B, H) each, saved by the forward loop
        # h' = n + z (h − n), n = tanh(i_n + r h_n), r = σ(a_r), z = σ(a_z), per unit of ∂L/∂h':
        to_an = (1.0 - z) * (1.0 - n * n)  # ∂a_n
        to_az = (h_ins - n) * z * (1.0 - z)  # ∂a_z
        an_to_ar = h_n * r * (1.0 - r)  # ∂a_r per unit of ∂a_n
        d_gi = torch.empty_like(gi)  # (L, B, 3H): ∂ of W_i x + b_i, rows r, z, n
        d_gh = torch.empty_like(gi)  # (L, B, 3H): ∂ of W_h h + b_h
        dh = torch.zeros_like(h0)
        H2 = 2 * h0.shape[-1]
        resets = (keep < 1).any(2).any(1).tolist()
        for t in range(gi.shape[0] - 1, -1, -1):
            dh = dh + d_out[t]  # ∂L/∂h'_t: from the output and from step t + 1
            da_n = dh * to_an[t]
            d_gi[t] = torch.cat([da_n * an_to_ar[t], dh * to_az[t], da_n], -1)
            d_gh[t] = torch.cat([d_gi[t, :, :H2], da_n * r[t]], -1)
            dh = torch.addmm(dh * z[t], d_gh[t], w_hh)  # to h'_{t−1} ...
            if resets[t]:
                dh = dh * keep[t]  # ... through the reset
        d_w = torch.einsum("lbg,lbh->gh", d_gh, h_ins)
        d_b = d_gh.sum((0, 1))
        need = ctx.needs_input_grad
        return (d_gi if need[0] else None, dh if need[1] else None, None,
                d_w if need[3] else None, d_b if need[4] else None)


def state_size(kind: str, hidden: int) -> int:
    """Width of the flat recurrent state: H (GRU) or 2H (LSTM, ``[h | c]``)."""
    return hidden * (2 if kind == "lstm" else 1)


def check_recurrent_config(cfg: Any, kinds: tuple[str, ...] = POLICY_KINDS) -> None:
    """One sentence for a bad ``policy`` / ``rnn_hidden`` pair (called by the Configs);
    ``kinds`` the policies the algorithm takes (PPO and A2C add ``'cnn'``)."""
    algo = getattr(cfg, "algo_name", "this algorithm")
    if cfg.policy not in kinds:
        raise ConfigError(
            f"{algo} option policy={cfg.policy!r} is invalid: policy must be one of "
            + ", ".join(repr(k) for k in kinds) + ", e.g. policy='gru'."
        )
    h = cfg.rnn_hidden
    if isinstance(h, bool) or not isinstance(h, int) or h < 1:
        raise ConfigError(
            f"{algo} option rnn_hidden={h!r} is invalid: rnn_hidden must be a positive integer "
            "(the recurrent layer's units), e.g. rnn_hidden=32."
        )


class RecurrentCell(nn.Module):
    """The parameters of one GRU/LSTM layer, laid out as ``torch.nn.GRU`` / ``nn.LSTM`` do
    (``w_ih (G·H, D)``, ``w_hh (G·H, H)``, ``b_ih``, ``b_hh (G·H,)``), stepped by
    :func:`cell_step`.

    Initialisation: each gate block orthogonal (gain 1), biases zero — the recurrent-PPO
    practice (CleanRL's "LSTM implementation details"); the LSTM forget-gate bias is 1 so the
    initial cell keeps its memory.
    """

    def __init__(self, kind: str, in_dim: int, hidden: int) -> None:
        super().__init__()
        if kind not in RECURRENT_KINDS:
            raise ConfigError(f"unknown recurrent cell {kind!r}; use 'gru' or 'lstm'.")
        self.kind, self.in_dim, self.hidden = kind, int(in_dim), int(hidden)
        g = GATES[kind] * self.hidden
        self.w_ih = nn.Parameter(torch.empty(g, self.in_dim))
        self.w_hh = nn.Parameter(torch.empty(g, self.hidden))
        self.b_ih = nn.Parameter(torch.zeros(g))
        self.b_hh = nn.Parameter(torch.zeros(g))
        with torch.no_grad():
            for w in (self.w_ih, self.w_hh):
                for block in w.split(self.hidden, 0):
                    nn.init.orthogonal_(block, gain=1.0)
            if kind == "lstm":
                self.b_ih[self.hidden: 2 * self.hidden] = 1.0  # forget gate

    @property
    def state_size(self) -> int:
        return state_size(self.kind, self.hidden)

    def forward(self, x: Tensor, state: Tensor) -> tuple[Tensor, Tensor]:
        """x ``(B, D)``, state ``(B, S)`` → (h' ``(B, H)``, state' ``(B, S)``)."""
        return cell_step(self.kind, x, state, self.w_ih, self.w_hh, self.b_ih, self.b_hh)


# ----------------------------------------------------------------------------- the module
class RecurrentActorCritic(nn.Module):
    """π(·|history) on one GRU/LSTM layer, and (``critic=True``) a recurrent V(history).

    Input of both nets at step t: ``[obs_t, prev_action_t]`` with ``prev_action_t`` the encoded
    a_{t−1} (one-hot for Discrete, the sampled action for Box), zero on an episode's first step.

    Args:
        obs_space: a Box (flattened to ``obs_dim`` features).
        action_space: Discrete (Categorical head) or 1-D Box (diagonal Gaussian, state-independent
            log-std).
        kind: ``'gru'`` or ``'lstm'``.
        rnn_hidden: H, units of the recurrent layer (rllab: 32).
        critic: build the recurrent value function.
        log_std_init: initial log σ of a Gaussian policy.

    Attributes: ``rnn``, ``pi`` (the head), ``v_rnn`` and ``v`` (critic cell and linear output;
    None without a critic); ``carry_size`` / ``critic_carry_size``: C of the actor's / critic's
    flat carry ``[state | prev_action]``.
    """

    recurrent = True
    """Marks a policy that needs a carry (Agent, rollouts and checkpoints test for it)."""
    fused = True
    """Recompute sequences on the fast paths, the same results to float rounding: LSTM through
    PyTorch's fused kernel (``torch.lstm``, oneDNN on CPU, on the episode layout of
    :meth:`_fused_lstm`), GRU through :class:`GRUSequence` (a graph-free loop with a
    hand-written backward).  False: the autograd step loop (the reference)."""

    def __init__(self, obs_space: gym.Space, action_space: gym.Space, kind: str = "gru",
                 rnn_hidden: int = 32, critic: bool = True, log_std_init: float = 0.0) -> None:
        super().__init__()
        if not isinstance(obs_space, gym.spaces.Box):
            raise EnvError(
                f"unsupported observation space {obs_space}; a recurrent policy needs a Box "
                "observation space, so wrap the env with gymnasium.wrappers.FlattenObservation."
            )
        self.kind, self.hidden = kind, int(rnn_hidden)
        self.obs_shape: tuple[int, ...] = tuple(int(s) for s in obs_space.shape)
        self.obs_dim = int(np.prod(self.obs_shape))
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        self.pi = make_head(action_space, self.hidden, log_std_init)  # validates the space
        self.act_dim = int(action_space.n) if self.discrete else int(np.prod(action_space.shape))
        in_dim = self.obs_dim + self.act_dim
        self.rnn = RecurrentCell(kind, in_dim, self.hidden)
        self.has_critic = bool(critic)
        self.v_rnn = RecurrentCell(kind, in_dim, self.hidden) if critic else None
        self.v = init_linear(nn.Linear(self.hidden, 1), 1.0) if critic else None
        self.carry_size = self.rnn.state_size + self.act_dim
        self.critic_carry_size = self.carry_size if critic else 0

    # ------------------------------------------------------------------ parameters and carries
    def actor_parameters(self) -> list[nn.Parameter]:
        """θ: the actor's cell and head (TRPO / TNPG step only these)."""
        return [*self.rnn.parameters(), *self.pi.parameters()]

    def critic_parameters(self) -> list[nn.Parameter]:
        """The critic's cell and output layer (empty without a critic)."""
        if self.v_rnn is None or self.v is None:
            return []
        return [*self.v_rnn.parameters(), *self.v.parameters()]

    def initial_carry(self, n: int, critic: bool = False) -> Tensor:
        """Zeros ``(n, C)``: the carry of a fresh episode (actor's, or the critic's)."""
        return torch.zeros(int(n), self.critic_carry_size if critic else self.carry_size)

    def encode_action(self, act: Tensor) -> Tensor:
        """a → the previous-action input: one-hot ``(..., n)`` (Discrete) or a float copy
        ``(..., act_dim)`` (Box)."""
        if self.discrete:
            return nn.functional.one_hot(act.long(), self.act_dim).to(torch.float32)
        return act.to(torch.float32).reshape(*act.shape[:-1], self.act_dim)

    def _flat_obs(self, obs: Tensor) -> Tensor:
        if len(self.obs_shape) == 1:
            return obs
        return obs.reshape(*obs.shape[: obs.ndim - len(self.obs_shape)], self.obs_dim)

    # ------------------------------------------------------------------ one step
    @staticmethod
    def _step(cell: RecurrentCell, obs: Tensor, carry: Tensor, start: Tensor
              ) -> tuple[Tensor, Tensor]:
        """Reset at episode starts, then one cell step: obs ``(B, obs_dim)``, carry ``(B, C)``,
        start ``(B,)`` 0/1 → (features h' ``(B, H)``, new recurrent state ``(B, S)``)."""
        carry = carry * (1.0 - start.to(carry.dtype)).unsqueeze(-1)  # zero state and prev action
        s = cell.state_size
        return cell(torch.cat([obs, carry[:, s:]], -1), carry[:, :s])

    def act_step(self, obs: Tensor, carry: Tensor, start: Tensor, deterministic: bool = False
                 ) -> tuple[Tensor, Tensor, Tensor]:
        """One no-grad acting step of N copies.

        Args:
            obs: ``(N, *obs_shape)`` float32.
            carry: ``(N, C)``, the carry entering this step (as returned by the previous step).
            start: ``(N,)`` 0/1, 1 where ``obs`` is the first observation of an episode.
            deterministic: the mode instead of a sample.

        Returns:
            (action ``(N,)`` long or ``(N, act_dim)``, logp ``(N,)``, next carry ``(N, C)``).
        """
        with torch.no_grad():
            h, state = self._step(self.rnn, self._flat_obs(obs), carry, start)
            d = self.pi(h)
            action = d.mode() if deterministic else d.sample()
            return action, d.log_prob(action), torch.cat([state, self.encode_action(action)], -1)

    def act(self, obs: Tensor, deterministic: bool = False) -> Tensor:
        """Refused: a recurrent policy acts on a history, not on one observation."""
        raise ConfigError(
            "a recurrent policy needs its state to act; call act_step(obs, carry, start) or "
            "agent.predict(obs, state=state, episode_start=starts)."
        )

    # ------------------------------------------------------------------ sequences
    def _scan(self, cell: RecurrentCell, seq: SequenceBatch, record: bool = False
              ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """Run ``cell`` over every step of ``seq`` from its start carries.

        The inputs [s_t, a_{t−1}] of all steps are known up front (a_{t−1} from the stored
        actions, the start carry's for t = 0, zero at episode starts), so their projection
        W_i x + b_i is one matrix product; only the recurrent half loops over time.  Padded
        slots (mask 0) are zeroed before they enter the net (they sit after the valid steps of
        their sequence, so they never reach a valid output either).

        Returns (features ``(L, B, H)``, the carry entering each step ``(L, B, C)`` when
        ``record`` else None, the carry after the last step ``(B, C)``, or None on the fused
        LSTM path).
        """
        valid = seq.mask > 0
        obs = self._flat_obs(seq.obs)
        obs = torch.where(valid.unsqueeze(-1), obs, torch.zeros((), dtype=obs.dtype))
        act = torch.where(valid if self.discrete else valid.unsqueeze(-1), seq.act,
                          torch.zeros((), dtype=seq.act.dtype))
        act_enc = self.encode_action(act).to(obs.dtype)  # (L, B, A)
        carry0 = seq.carry0 if cell is self.rnn else seq.critic_carry0
        s = cell.state_size
        prev = torch.cat([carry0[:, s:].unsqueeze(0), act_enc[:-1]])  # (L, B, A) a_{t−1}
        keep = (1.0 - seq.start.to(obs.dtype)).unsqueeze(-1)  # (L, B, 1) 0 at episode starts
        x = torch.cat([obs, prev * keep], -1)  # (L, B, D + A) the net's inputs
        if cell.kind == "lstm" and self.fused and not record:
            return self._fused_lstm(cell, x, seq.start > 0, carry0[:, :s]), None, None
        gi = _affine(x, cell.w_ih, cell.b_ih)  # (L, B, G·H)
        state = carry0[:, :s]
        if cell.kind == "gru" and self.fused and not record:
            return GRUSequence.apply(gi, state, keep, cell.w_hh, cell.b_hh), None, None
        w_hh_t, b_hh = cell.w_hh.t(), cell.b_hh  # transposed once for the whole loop
        resets = seq.start.any(1).tolist()  # steps where some sequence starts an episode
        feats, carries = [], []
        for t, gi_t in enumerate(gi.unbind(0)):
            if record:
                carries.append(torch.cat([state, prev[t]], -1))
            if resets[t]:
                state = state * keep[t]
            if cell.kind == "gru":
                h = state = gru_gates(gi_t, torch.addmm(b_hh, state, w_hh_t), state)
            else:  # state = [h | c]; W_h acts on h
                h_prev, c_prev = state.chunk(2, -1)
                h, c = lstm_gates(gi_t, torch.addmm(b_hh, h_prev, w_hh_t), c_prev)
                state = torch.cat([h, c], -1)
            feats.append(h)
        last = torch.cat([state, act_enc[-1]], -1)
        return torch.stack(feats), (torch.stack(carries) if record else None), last

    @staticmethod
    def _fused_lstm(cell: RecurrentCell, x: Tensor, start: Tensor, state0: Tensor) -> Tensor:
        """LSTM features ``(L, B, H)`` for inputs ``x (L, B, D)`` by one ``torch.lstm`` call.

        The fused kernel cannot reset inside a sequence, so each column is cut at its episode
        starts into segments, which are packed side by side into a ``(L_max, n_seg)`` batch
        (padding after each segment's end); a segment starts from ``state0`` (``[h | c]``) when
        it begins a column mid-episode, from zeros otherwise.  Features are gathered back.
        """
        L, B = start.shape
        H = cell.hidden
        begin = start.clone()
        begin[0] = True  # every column starts a segment at t = 0
        seg = (begin.t().reshape(-1).cumsum(0) - 1).reshape(B, L).t()  # (L, B) segment ids
        n_seg = int(seg[-1, -1]) + 1
        t_idx = torch.arange(L).unsqueeze(1).expand(L, B)
        first_t = torch.zeros(n_seg, dtype=torch.long)
        first_t[seg[begin]] = t_idx[begin]
        pos = t_idx - first_t[seg]  # (L, B) step within the segment
        xs = x.new_zeros(int(pos.max()) + 1, n_seg, x.shape[-1])
        xs = xs.index_put((pos, seg), x)  # (L_max, n_seg, D)
        h0 = x.new_zeros(n_seg, 2 * H)
        cont = ~start[0]  # columns that continue an episode at t = 0
        h0 = h0.index_put((seg[0][cont],), state0[cont].to(x.dtype))
        out, _, _ = torch.lstm(xs, (h0[:, :H].unsqueeze(0).contiguous(),
                                    h0[:, H:].unsqueeze(0).contiguous()),
                               [cell.w_ih, cell.w_hh, cell.b_ih, cell.b_hh],
                               True, 1, 0.0, False, False, False)
        return out[pos, seg]  # (L, B, H)

    def dist(self, seq: SequenceBatch) -> Distribution:
        """π(·|history) at the valid steps of ``seq``, flattened time-major: the rows of
        ``seq.flat()`` (row order t·B + b over mask-1 slots)."""
        feats, _, _ = self._scan(self.rnn, seq)
        return self.pi(feats[seq.mask > 0])

    def value(self, seq: SequenceBatch) -> Tensor:
        """V(history) at the valid steps of ``seq``, ``(M,)`` in the rows of ``seq.flat()``."""
        if self.v_rnn is None or self.v is None:
            raise ConfigError(
                "this recurrent policy was built with critic=False and has no value function; "
                "build it with critic=True to call value()."
            )
        feats, _, _ = self._scan(self.v_rnn, seq)
        return self.v(feats[seq.mask > 0]).squeeze(-1)

    def critic_pass(self, seq: SequenceBatch, final_obs: Tensor
                    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """After a rollout (no grad): values, bootstrap values and critic carries.

        ``next_value[t]`` = V of the true next observation ``final_obs[t]`` seen with the
        critic's state after step t (the same episode, so no reset): one more batched cell step.

        Args:
            seq: whole columns of the rollout (mask all 1).
            final_obs: ``(T, N, *obs_shape)``, s_{t+1} before any autoreset.

        Returns:
            value ``(T, N)``, next_value ``(T, N)``, the critic carry entering each step
            ``(T, N, C)``, the critic carry after the last step ``(N, C)``.
        """
        assert self.v_rnn is not None and self.v is not None
        with torch.no_grad():
            feats, carries, last = self._scan(self.v_rnn, seq, record=True)
            assert carries is not None
            after = torch.cat([carries[1:], last.unsqueeze(0)])  # carry entering step t + 1
            T, N = seq.obs.shape[:2]
            no_start = torch.zeros(T * N)
            h, _ = self._step(self.v_rnn, self._flat_obs(final_obs).reshape(T * N, -1),
                              after.reshape(T * N, -1), no_start)
            value = self.v(feats).squeeze(-1)
            next_value = self.v(h).reshape(T, N)
            return value, next_value, carries, last

    def forward(self, seq: SequenceBatch) -> Tensor:
        """The mode of π at the valid steps of ``seq`` (the deterministic actions)."""
        with torch.no_grad():
            return self.dist(seq).mode()


def is_recurrent(policy: Any) -> bool:
    """True for a policy that acts on a carried state (:class:`RecurrentActorCritic`)."""
    return bool(getattr(policy, "recurrent", False))


def build_recurrent(cfg: Any, observation_space: gym.Space, action_space: gym.Space,
                    critic: bool) -> RecurrentActorCritic:
    """The recurrent policy a Config with ``policy``, ``rnn_hidden`` and ``log_std_init`` asks
    for."""
    return RecurrentActorCritic(observation_space, action_space, kind=cfg.policy,
                                rnn_hidden=cfg.rnn_hidden, critic=critic,
                                log_std_init=float(getattr(cfg, "log_std_init", 0.0)))

