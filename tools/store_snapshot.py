"""A consistent copy of a live results store, for committing while its sweep runs.

    python tools/store_snapshot.py LIVE.db benchmarks/results/duan2016/paper.db

SQLite's online backup API copies the database page by page under its own locking, so the copy
is a complete store as of one moment even while a driver writes to LIVE.db (a plain copy of a
WAL-mode file can miss the WAL's pages or catch a half-written one). The copy is written beside
the destination and moved over it (atomic), in rollback-journal mode so that it is one file.
Runs that were ``running`` in the live store stay ``running`` in the copy: a driver resuming
the copy re-queues them and continues them from their checkpoints where those exist, or starts
them afresh.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
from pathlib import Path


def snapshot(live: Path, dest: Path) -> dict[str, int]:
    """Copy ``live`` to ``dest`` with the backup API; returns the copy's runs per status."""
    if not live.is_file():
        raise SystemExit(f"error: no store at {str(live)!r}; pass the live store's path.")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(dest.name + ".tmp")
    tmp.unlink(missing_ok=True)
    src = sqlite3.connect(f"file:{live}?mode=ro", uri=True, timeout=60.0)
    out = sqlite3.connect(str(tmp))
    try:
        src.backup(out)
        out.execute("PRAGMA journal_mode = DELETE")
        counts = dict(out.execute("SELECT status, COUNT(*) FROM runs GROUP BY status").fetchall())
        out.commit()
    finally:
        out.close()
        src.close()
    os.replace(tmp, dest)
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description="Copy a live policylab results store consistently.")
    ap.add_argument("live", type=Path)
    ap.add_argument("dest", type=Path)
    args = ap.parse_args()
    counts = snapshot(args.live, args.dest)
    print(f"wrote {args.dest}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))


if __name__ == "__main__":
    main()
