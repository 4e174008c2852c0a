"""DQN's speed paths: the loss's gradient in closed form, and the train steps built on it.

:func:`policylab.algos.dqn.dqn_loss` (autograd) is DQN's definition; :func:`dqn_loss_grad`
writes its gradient with respect to the Q-network's outputs, so with
:mod:`policylab.nn.fastmlp`'s closed-form backward one step needs no autograd graph (~2× faster
on small networks). ``tests/unit/test_nn_fastmlp.py`` holds it equal to autograd on
``dqn_loss``. ``dqn.py`` reaches this module through :func:`choose_step`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from policylab.nn import fastmlp
from policylab.nn.qnets import QNetwork, adam_step
from policylab.optim.fused import make_train_step

if TYPE_CHECKING:  # types only: the algorithm file imports this module, not the reverse
    from policylab.algos.dqn import Config

Step = Callable[..., Tensor]


def dqn_loss_grad(q: Tensor, act: Tensor, y: Tensor, *, kind: str = "huber"
                  ) -> tuple[Tensor, Tensor]:
    """∂L/∂Q(s, ·) of ``dqn_loss`` in closed form, from the outputs q ``(B, n)``.

    With d = Q(s, a) − y, ∂L/∂Q(s, a) = clip(d, −1, 1) / B (Huber) or d / B (½x²), and 0 for
    the other actions. Returns (grad ``(B, n)``, [loss, mean Q(s, a)]).
    """
    q_sa = q.gather(1, act[:, None]).squeeze(1)
    d = q_sa - y
    if kind == "huber":
        g = d.clamp(-1.0, 1.0)
        # Huber(d) = g·(d − g/2) with g = clip(d, −1, 1): ½d² inside, |d| − ½ outside (a few
        # 64-element ops instead of smooth_l1_loss's ~30 µs)
        loss = torch.dot(g, d - 0.5 * g) / d.shape[0]
    else:
        g = d
        loss = 0.5 * torch.dot(d, d) / d.shape[0]
    grad = torch.zeros_like(q).scatter_(1, act[:, None], (g / d.shape[0])[:, None])
    return grad, torch.stack([loss, q_sa.mean()])


def choose_step(q_net: torch.nn.Module, opt: torch.optim.Optimizer, cfg: Config, loss_fn,
                steps_per_call: int = 1, target: torch.nn.Module | None = None
                ) -> Step | NumpyRound | None:
    """A faster train step ``step(obs, act, y) -> stats`` for ``q_net``, a :class:`NumpyRound`,
    or None where none fits (then the algorithm file's eager autograd step runs).

    ``cfg.update == 'numpy'`` where :func:`numpy_supports` (and ``target`` is given): the
    rounds in NumPy, :func:`make_numpy_update`. With Adam, ``cfg.compile``:
    :func:`policylab.optim.fused.make_train_step` on ``loss_fn`` (taking ``steps_per_call``
    minibatches per call); a plain-MLP :class:`QNetwork` (no dueling head):
    :func:`dqn_loss_grad` and :func:`policylab.nn.fastmlp.mlp_backward`, no autograd.
    """
    if cfg.update == "numpy" and target is not None and numpy_supports(q_net):
        return make_numpy_update(cfg, q_net, target, opt)
    if cfg.optimizer != "adam":
        return None
    if cfg.compile:
        return make_train_step(q_net, loss_fn, opt, cfg.max_grad_norm, compile=True,
                               steps_per_call=steps_per_call)
    if isinstance(q_net, QNetwork) and not q_net.dueling and fastmlp.supports(q_net.q):
        # the same gradient without autograd: ~2× faster steps on small networks
        def step(o: Tensor, a: Tensor, y: Tensor) -> Tensor:
            q, tape = fastmlp.mlp_forward(q_net.q, o)
            grad, stats = dqn_loss_grad(q, a, y, kind=cfg.loss)
            flat_grad = fastmlp.mlp_backward(tape, grad)
            adam_step(opt, cfg.max_grad_norm, flat_grad)
            return stats

        return step
    return None


# ----------------------------------------------------------------------------- NumPy passes
# update='numpy': the whole round (target pass, forward, closed-form backward) in NumPy, whose
# OpenBLAS runs its pinned AVX2 kernel at full speed, where the reproducible MKL branch runs a
# 32-row product ~3× slower (policylab/numerics.py) — most of a small Q-network's step.


class NumpyQ(NamedTuple):
    """A Q-network as NumPy views of its parameters (zero-copy: in-place optimizer steps and
    ``load_state_dict`` show through): an optional first convolution — ``conv_t`` ``(C·k·k,
    c_out)`` (the weight's rows in its own (c, i, j) order, transposed), ``conv_b``, kernel ``k``,
    stride ``s`` — then the fully connected layers as :func:`policylab.nn.fastmlp.numpy_layers`
    gives them; ``scale`` multiplies the input first (the torso's 1/255 or 1)."""

    conv_t: np.ndarray | None
    conv_b: np.ndarray | None
    k: int
    s: int
    layers: list[tuple[np.ndarray, np.ndarray, int]]
    scale: float


def _cnn_parts(q_net: torch.nn.Module) -> tuple[torch.nn.Conv2d, list] | None:
    """(the convolution, the torso's and head's linear layers with activation codes) of a
    :class:`~policylab.nn.cnn.CNNQNetwork` whose torso has one plain convolution and no dueling
    head, else None."""
    from policylab.nn.cnn import CNNQNetwork

    if not isinstance(q_net, CNNQNetwork) or q_net.dueling:
        return None
    mods = list(q_net.torso.convs)
    if len(mods) != 3 or not isinstance(mods[0], torch.nn.Conv2d):
        return None
    conv = mods[0]
    if (conv.padding != (0, 0) or conv.dilation != (1, 1) or conv.groups != 1
            or conv.bias is None or conv.kernel_size[0] != conv.kernel_size[1]
            or conv.stride[0] != conv.stride[1]):
        return None
    fc = q_net.torso.fc[0]
    return conv, [(fc, 1), (q_net.head, 0)]


def numpy_supports(q_net: torch.nn.Module) -> bool:
    """True where :func:`make_numpy_update` runs ``q_net``: float32 CPU parameters, and a plain
    MLP :class:`QNetwork` or a one-convolution CNN Q-network (MinAtar's), neither dueling."""
    if not all(p.device.type == "cpu" and p.dtype == torch.float32 for p in q_net.parameters()):
        return False
    if isinstance(q_net, QNetwork):
        return not q_net.dueling and fastmlp.supports(q_net.q)
    return _cnn_parts(q_net) is not None


def numpy_views(q_net: torch.nn.Module) -> tuple[NumpyQ, list[tuple[Tensor, np.ndarray]]]:
    """(the network's :class:`NumpyQ`, ``[(parameter, the NumPy array view its gradient is
    written to in the layers' layout)]``) for a :func:`numpy_supports` network."""
    if isinstance(q_net, QNetwork):
        lins = fastmlp.coded_linears(q_net.q) or []
        conv_t = conv_b = None
        k = s = 0
        scale = 1.0
        pairs: list[tuple[Tensor, np.ndarray]] = []
    else:
        parts = _cnn_parts(q_net)
        assert parts is not None, "numpy_views needs a network that numpy_supports()"
        conv, lins = parts
        c_out = conv.out_channels
        conv_t = conv.weight.detach().numpy().reshape(c_out, -1).T
        conv_b = conv.bias.detach().numpy()
        k, s = int(conv.kernel_size[0]), int(conv.stride[0])
        scale = float(q_net.torso.scale)
        pairs = [(conv.weight, conv.weight.detach().numpy().reshape(c_out, -1)),
                 (conv.bias, conv.bias.detach().numpy())]
    layers = [(lin.weight.detach().numpy().T, lin.bias.detach().numpy(), code)
              for lin, code in lins]
    for lin, _ in lins:
        pairs += [(lin.weight, lin.weight.detach().numpy()), (lin.bias, lin.bias.detach().numpy())]
    return NumpyQ(conv_t, conv_b, k, s, layers, scale), pairs


def _patches(x: np.ndarray, k: int, s: int) -> tuple[np.ndarray, int, int]:
    """(B, C, H, W) → the convolution's input rows ``(B·oh·ow, C·k·k)`` (row ``(b, i, j)`` holds
    window (i·s, j·s) in the weight's (c, di, dj) order), oh, ow."""
    win = np.lib.stride_tricks.sliding_window_view(x, (k, k), axis=(2, 3))[:, :, ::s, ::s]
    b, c, oh, ow = win.shape[:4]
    rows = np.ascontiguousarray(win.transpose(0, 2, 3, 1, 4, 5)).reshape(b * oh * ow, c * k * k)
    return rows, oh, ow


def numpy_q_forward(net: NumpyQ, obs: np.ndarray, tape: dict[str, Any] | None = None
                    ) -> np.ndarray:
    """Q(s, ·) ``(B, n)`` float32 of ``obs`` ``(B, *obs_shape)`` (any real dtype: uint8 frames
    are converted and scaled as the torso does). ``tape``: filled for :func:`numpy_q_backward`.
    """
    x = np.asarray(obs).astype(np.float32)
    if net.scale != 1.0:
        x *= np.float32(net.scale)
    if net.conv_t is not None:
        b = x.shape[0]
        rows, oh, ow = _patches(x, net.k, net.s)
        z = rows @ net.conv_t
        z += net.conv_b
        np.maximum(z, 0.0, out=z)
        # torch flattens (c_out, oh, ow): channel-major
        h = np.ascontiguousarray(z.reshape(b, oh * ow, -1).transpose(0, 2, 1)).reshape(b, -1)
        if tape is not None:
            tape.update(rows=rows, z=z, hw=oh * ow)
    else:
        h = x.reshape(x.shape[0], -1)
    outputs = [h] if tape is not None else None
    q = fastmlp.numpy_layers_forward(net.layers, h, outputs)
    if tape is not None:
        tape["outputs"] = outputs
    return q


def numpy_q_backward(net: NumpyQ, grads: list[np.ndarray], tape: dict[str, Any],
                     delta: np.ndarray) -> None:
    """Write ∂L/∂θ into ``grads`` (the arrays of :func:`numpy_views`' pairs, in order) from
    ``delta = ∂L/∂Q`` ``(B, n)`` and the forward's ``tape``."""
    conv = net.conv_t is not None
    off = 2 if conv else 0
    fc_grads = [(grads[off + 2 * i], grads[off + 2 * i + 1]) for i in range(len(net.layers))]
    g_h = fastmlp.numpy_layers_backward(net.layers, fc_grads, tape["outputs"], delta,
                                        input_grad=conv)
    if not conv:
        return
    z, rows, hw = tape["z"], tape["rows"], tape["hw"]
    b, c_out = delta.shape[0], z.shape[1]
    g_z = np.ascontiguousarray(g_h.reshape(b, c_out, hw).transpose(0, 2, 1)).reshape(b * hw,
                                                                                      c_out)
    g_z *= z > 0
    np.matmul(g_z.T, rows, out=grads[0])
    np.matmul(np.ones(g_z.shape[0], np.float32), g_z, out=grads[1])


def numpy_loss_grad(q: np.ndarray, act: np.ndarray, y: np.ndarray, kind: str = "huber"
                    ) -> tuple[np.ndarray, float, float]:
    """:func:`dqn_loss_grad` in NumPy: (∂L/∂Q ``(B, n)``, L, mean Q(s, a))."""
    n = q.shape[0]
    idx = np.arange(n)
    q_sa = q[idx, act]
    d = q_sa - y
    if kind == "huber":
        g = np.clip(d, -1.0, 1.0)
        loss = float(np.dot(g, d - 0.5 * g)) / n
    else:
        g = d
        loss = 0.5 * float(np.dot(d, d)) / n
    grad = np.zeros_like(q)
    grad[idx, act] = g / np.float32(n)
    return grad, loss, float(q_sa.mean())


def numpy_rmsprop(opt: torch.optim.Optimizer) -> Callable[[list[tuple[Tensor, np.ndarray]]],
                                                           None] | None:
    """``step([(parameter, its gradient as an array of the parameter's shape)])``: one step of
    ``opt``, a centred ``torch.optim.RMSprop`` without momentum or weight decay, in NumPy on
    its own state tensors (``square_avg``, ``grad_avg``, ``step``; so checkpoints and
    ``opt.step()`` stay interchangeable), with torch's operations in torch's order::

        v ← α v + (1 − α) g²,   ḡ ← ḡ + (1 − α)(g − ḡ),   θ ← θ − lr · g / (√(v − ḡ²) + ε)

    (~4× faster than ``opt.step()`` on MinAtar's network, whose per-tensor kernels and
    bookkeeping cost more than the arithmetic). None for other optimizers or settings."""
    if not isinstance(opt, torch.optim.RMSprop) or len(opt.param_groups) != 1:
        return None
    group = opt.param_groups[0]
    if (not group["centered"] or group["momentum"] or group["weight_decay"]
            or group["maximize"] or group.get("capturable") or group.get("differentiable")):
        return None
    alpha, eps = float(group["alpha"]), np.float32(group["eps"])
    one_minus = np.float32(1.0 - alpha)

    def state(p: Tensor) -> tuple[np.ndarray, np.ndarray, Tensor]:
        st = opt.state[p]
        if not st:  # as torch.optim.RMSprop creates it
            st["step"] = torch.zeros((), dtype=torch.float32)
            st["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            st["grad_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        return st["square_avg"].numpy(), st["grad_avg"].numpy(), st["step"]

    scratch: dict[int, np.ndarray] = {}

    def step(pairs: list[tuple[Tensor, np.ndarray]]) -> None:
        lr = np.float32(group["lr"])
        for p, g in pairs:
            v, g_bar, n = state(p)
            theta = p.detach().numpy()
            tmp = scratch.get(id(p))
            if tmp is None or tmp.shape != g.shape:
                tmp = scratch[id(p)] = np.empty_like(g)
            v *= np.float32(alpha)
            np.multiply(g, g, out=tmp)
            tmp *= one_minus
            v += tmp
            np.subtract(g, g_bar, out=tmp)
            tmp *= one_minus
            g_bar += tmp
            np.multiply(g_bar, g_bar, out=tmp)
            np.subtract(v, tmp, out=tmp)
            np.sqrt(tmp, out=tmp)
            tmp += eps
            np.divide(g, tmp, out=tmp)
            tmp *= lr
            theta -= tmp
            n += 1

    return step


class NumpyRound(NamedTuple):
    """``update='numpy'``'s replacements (:func:`make_numpy_update`): a whole round of updates
    ``update(replay, rng) -> summed STATS`` and the acting loop's ``act(obs) -> greedy
    actions``."""

    update: Callable[..., Tensor]
    act: Callable[[np.ndarray], np.ndarray]


def make_numpy_update(cfg: Config, q_net: torch.nn.Module, target: torch.nn.Module,
                      opt: torch.optim.Optimizer) -> NumpyRound:
    """``NumpyRound(update(replay, rng) -> summed STATS (2,), act(obs) -> greedy actions)``: one
    round of :func:`policylab.algos.dqn.update` — the same minibatch draw, targets, loss and
    optimizer step — with the passes in NumPy, and the greedy action of the acting loop.

    The optimizer is the algorithm's own torch optimizer and state, given the NumPy gradients
    clipped to ``max_grad_norm`` as ``clip_grad_norm_`` does: centred RMSprop stepped in NumPy
    (:func:`numpy_rmsprop`; ``opt.step()`` for other RMSprop settings), Adam through
    :func:`~policylab.nn.qnets.adam_step`. Not the same bits as the torch update:
    OpenBLAS orders the products' additions differently from MKL, so gradients agree to float32
    rounding (``tests/unit/test_dqn_numpy.py``), except where a ReLU pre-activation within
    rounding of 0 switches a unit on one path only.
    """
    G, B = cfg.gradient_steps, cfg.batch_size
    adam_opt = cfg.optimizer == "adam"
    rmsprop = None if adam_opt else numpy_rmsprop(opt)
    params = [*q_net.parameters(), *target.parameters()]
    views: dict[str, Any] = {}

    def nets() -> tuple[NumpyQ, NumpyQ, list[np.ndarray]]:
        ptrs = tuple(p.data_ptr() for p in params)
        if views.get("ptrs") != ptrs:  # rebuilt where a tensor moved (.to(), reassigned .data)
            online, pairs = numpy_views(q_net)
            views.update(ptrs=ptrs, online=online, target=numpy_views(target)[0])
            # the gradients' own buffers, in the layers' layout and as tensors of the
            # parameters' shapes (the same memory)
            bufs = [np.zeros(a.shape, np.float32) for _, a in pairs]
            views["grads"] = bufs
            views["tensors"] = [(p, torch.from_numpy(g).view(p.shape))
                                for (p, _), g in zip(pairs, bufs, strict=True)]
            views["arrays"] = [(p, t.numpy()) for p, t in views["tensors"]]
        return views["online"], views["target"], views["grads"]

    def act(obs: np.ndarray) -> np.ndarray:
        return numpy_q_forward(nets()[0], obs).argmax(axis=-1)

    @torch.no_grad()
    def update(replay: Any, rng: np.random.Generator) -> Tensor:
        online, tgt, grads = nets()
        b = replay.sample((G, B), rng)
        obs, acts, nxt = b.obs.numpy(), b.act.numpy(), b.next_obs.numpy()
        rew, disc, term = b.rew.numpy(), b.discount.numpy(), b.terminated.numpy()
        q_next_t = numpy_q_forward(tgt, nxt.reshape(G * B, *nxt.shape[2:])).reshape(G, B, -1)
        total = np.zeros(2)
        for g in range(G):
            if cfg.double:
                a_star = numpy_q_forward(online, nxt[g]).argmax(axis=-1)
                q_next = q_next_t[g][np.arange(B), a_star]
            else:
                q_next = q_next_t[g].max(axis=-1)
            y = rew[g] + disc[g] * (1.0 - term[g]) * q_next
            tape: dict[str, Any] = {}
            q = numpy_q_forward(online, obs[g], tape)
            delta, loss, q_mean = numpy_loss_grad(q, acts[g], y.astype(np.float32), cfg.loss)
            numpy_q_backward(online, grads, tape, delta)
            if adam_opt:
                for p, t in views["tensors"]:
                    p.grad = t
                adam_step(opt, cfg.max_grad_norm)
            else:
                norm = float(np.sqrt(sum(float(np.dot(a.ravel(), a.ravel())) for a in grads)))
                coef = cfg.max_grad_norm / (norm + 1e-6)
                if coef < 1.0:
                    for a in grads:
                        a *= np.float32(coef)
                if rmsprop is not None:
                    rmsprop(views["arrays"])
                else:
                    for p, t in views["tensors"]:
                        p.grad = t
                    opt.step()
                    opt.zero_grad(set_to_none=True)
            total += (loss, q_mean)
        return torch.tensor(total, dtype=torch.float32)

    return NumpyRound(update, act)
