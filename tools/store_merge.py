"""Merge the finished runs of one results store into another.

    python tools/store_merge.py FROM.db INTO.db [--sweep NAME]

For a sweep run somewhere else — another machine, a cluster, a fresh store made to time it —
whose runs should join a store kept elsewhere (the committed one). Every done run of FROM
(of ``--sweep``, or of every sweep) lands in INTO's same sweep: it replaces INTO's run with the
same task, algorithm, seed and config (the config hash recomputed from each stored config, as
``policylab bench`` compares them), or is added; its iterations, host, versions, commit and run
directory come along. INTO's other runs are left as they are; FROM is only read. Runs are a
pure function of config and seed, so a merged run is the run INTO would have made (where both
stores hold a done run of one config, their numbers differ only if the code did).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from policylab.bench.runner import copy_run
from policylab.bench.store import Store, config_hash


def merge(src_path: Path, dst_path: Path, sweep: str | None = None) -> dict[str, int]:
    """Copy FROM's done runs into INTO; returns how many replaced, added and were unchanged."""
    out = {"replaced": 0, "added": 0, "unchanged": 0}
    with Store.open(src_path) as src, Store.open(dst_path) as dst, dst.acquire_driver(
            f"tools/store_merge.py {src_path} {dst_path}"):
        have = {(r.sweep, r.task, r.algo, r.seed, config_hash(r.config)): r for r in dst.runs()}
        for r in src.runs(sweep):
            if r.status != "done":
                continue
            old = have.get((r.sweep, r.task, r.algo, r.seed, config_hash(r.config)))
            if old is not None and old.status == "done" and old.metric == r.metric \
                    and old.final_eval == r.final_eval and [
                        (i.timesteps, i.return_sum, i.episodes) for i in dst.iterations(old.id)
                    ] == [(i.timesteps, i.return_sum, i.episodes) for i in src.iterations(r.id)]:
                out["unchanged"] += 1
                continue
            dst.add_sweep(r.sweep)
            run_id = old.id if old is not None else dst.add_run(r.sweep, r.task, r.algo, r.seed,
                                                                r.config)
            copy_run(src, r, dst, run_id)
            out["replaced" if old is not None else "added"] += 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("src", type=Path, metavar="FROM.db")
    ap.add_argument("dst", type=Path, metavar="INTO.db")
    ap.add_argument("--sweep", default=None, help="only this sweep's runs (default: all)")
    args = ap.parse_args()
    counts = merge(args.src, args.dst, args.sweep)
    print(f"merged {args.src} into {args.dst}: {counts['replaced']} replaced, "
          f"{counts['added']} added, {counts['unchanged']} unchanged")


if __name__ == "__main__":
    main()
