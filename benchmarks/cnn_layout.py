"""The Nature CNN's memory layout on CPU: NCHW (PyTorch's default) against channels_last (NHWC).

Times a forward pass without gradients and a forward + backward pass of the torso
(:class:`policylab.nn.cnn.NatureCNN`, uint8 ``(B, 4, 84, 84)`` input) at several batch sizes,
both layouts interleaved, best of ``--reps``; prints milliseconds, the NCHW / NHWC ratio and
the largest difference of the outputs. It is what chose ``NatureCNN.channels_last`` and
``CHANNELS_LAST_MIN_BATCH``. Run pinned to one core, e.g.

    taskset -c 0 python benchmarks/cnn_layout.py
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

from policylab.nn.cnn import NatureCNN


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32, 64, 256])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = NatureCNN((4, 84, 84))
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
