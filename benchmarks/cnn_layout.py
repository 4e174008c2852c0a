"""The Nature CNN's memory layout on CPU: NCHW (PyTorch's default) against channels_last (NHWC).

Times a forward pass without gradients and a forward + backward pass of the torso
(:class:`policylab.nn.cnn.NatureCNN`, uint8 ``(B, 4, 84, 84)`` input) at several batch sizes,
both layouts interleaved, best of ``--reps``; prints milliseconds, the NCHW / NHWC ratio and
the largest difference of the outputs. It is what chose ``NatureCNN.channels_last`` and
``CHANNELS_LAST_MIN_BATCH``. ``--rollout`` times instead what PPO's rollout storage changes at
the zoo Atari settings (a rollout of 8 × 128 frame stacks, minibatches of 256): reading a
minibatch into the network's input, and the no-grad value pass over the rollout's final
observations, from float32 NCHW copies against uint8 NHWC storage (``RolloutBuffer(obs_dtype=
torch.uint8, channels_last=True)``; the inputs are equal bit for bit), and the gather alone on
the bytes, ``x[idx]`` against ``take_rows``. Run pinned to one core, e.g.

    taskset -c 0 python benchmarks/cnn_layout.py
    taskset -c 0 python benchmarks/cnn_layout.py --rollout
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

from policylab.data.rollout import take_rows
from policylab.nn.cnn import NatureCNN, scaled_input


def best_ms(fn: Callable[[], object], n: int, reps: int) -> float:
    fn()
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return 1000.0 * best


def features(net: NatureCNN, x: torch.Tensor, nhwc: bool) -> torch.Tensor:
    """The torso's forward in one layout whatever the batch size (as ``NatureCNN.forward``)."""
    h = x.to(torch.float32).mul_(net.scale)
    if nhwc:
        h = h.contiguous(memory_format=torch.channels_last)
    return net.fc(net.convs(h))


def rollout(net: NatureCNN, reps: int, rows: int = 8 * 128, batch: int = 256) -> None:
    """Milliseconds per minibatch input and per value pass, float32 NCHW vs uint8 NHWC."""
    frames = torch.randint(0, 256, (rows, 4, 84, 84), dtype=torch.uint8)
    wide = frames.float()  # the float32 rollout: (T·N, C, H, W) NCHW copies
    byte = frames.contiguous(memory_format=torch.channels_last)  # the uint8 / NHWC rollout
    idx = torch.randperm(rows)[:batch]

    def read_wide() -> torch.Tensor:
        return scaled_input(take_rows(wide, idx), net.scale, torch.float32, True)

    def read_byte() -> torch.Tensor:
        return scaled_input(take_rows(byte, idx), net.scale, torch.float32, True)

    def value(x: torch.Tensor) -> None:
        with torch.no_grad():
            net(x)

    assert torch.equal(read_wide(), read_byte())
    print(f"rollout of {rows} frame stacks: float32 {wide.nbytes / 1e6:.1f} MB, "
          f"uint8 {byte.nbytes / 1e6:.1f} MB")
    print(f"{'pass':<44} {'f32 ms':>8} {'u8 ms':>8} {'ratio':>6}")
    cases = ((f"minibatch of {batch}: rows + scale + NHWC", read_wide, read_byte, 20),
             (f"no-grad value pass over {rows} rows", lambda: value(wide), lambda: value(byte),
              2))
    for name, f32, u8, n in cases:
        ms = {"f32": float("inf"), "u8": float("inf")}
        for key, fn in (("f32", f32), ("u8", u8), ("f32", f32), ("u8", u8)):  # interleaved
            ms[key] = min(ms[key], best_ms(fn, n, reps))
        print(f"{name:<44} {ms['f32']:>8.2f} {ms['u8']:>8.2f} {ms['f32'] / ms['u8']:>5.2f}x")
    # the gather alone on the bytes: advanced indexing against take_rows (index_select)
    fancy, take = (min(best_ms(fn, 20, reps) for _ in range(2))
                   for fn in (lambda: byte[idx], lambda: take_rows(byte, idx)))
    print(f"uint8 NHWC rows: x[idx] {fancy:.2f} ms, take_rows {take:.2f} ms "
          f"({fancy / take:.1f}x)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32, 64, 256])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rollout", action="store_true",
                    help="time PPO's rollout storage (float32 NCHW vs uint8 NHWC) instead")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = NatureCNN((4, 84, 84))
    if args.rollout:
        rollout(net, args.reps)
        return
    print(f"{'batch':>5} {'pass':>8} {'NCHW ms':>8} {'NHWC ms':>8} {'ratio':>6} {'max |diff|':>10}")
    for b in args.batches:
        x = torch.randint(0, 256, (b, 4, 84, 84), dtype=torch.uint8)
        n = max(2, 64 // b)

        def fwd(nhwc: bool, x: torch.Tensor = x) -> None:
            with torch.no_grad():
                features(net, x, nhwc)

        def fwd_bwd(nhwc: bool, x: torch.Tensor = x) -> None:
            features(net, x, nhwc).sum().backward()

        with torch.no_grad():
            diff = (features(net, x, False) - features(net, x, True)).abs().max().item()
        for name, fn in (("fwd", fwd), ("fwd+bwd", fwd_bwd)):
            ms = {False: float("inf"), True: float("inf")}
            for nhwc in (False, True, False, True):  # interleaved: drift hits both
                ms[nhwc] = min(ms[nhwc], best_ms(lambda: fn(nhwc), n, args.reps))  # noqa: B023
            print(f"{b:>5} {name:>8} {ms[False]:>8.2f} {ms[True]:>8.2f} "
                  f"{ms[False] / ms[True]:>5.2f}x {diff:>10.1e}")


if __name__ == "__main__":
    main()
