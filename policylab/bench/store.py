"""The results store of ``policylab bench``: one SQLite file (stdlib ``sqlite3``, WAL mode).

Tables (schema version :data:`SCHEMA_VERSION`, documented in ``docs/bench.md``):

- ``meta(key, value)``: ``format = policylab-bench`` and ``schema_version``;
- ``sweeps(name, created, command)``: one row per named sweep;
- ``runs``: one row per (sweep, task, algo, seed, config hash): the full config as JSON, status
  ``pending`` / ``running`` / ``done`` / ``failed``, attempts, error text, the paper's metric (as
  recorded; readers recompute it and the pooled mean from ``iterations``), the
  final deterministic evaluation, steps, wall time, start / end (UNIX seconds), host, versions
  (JSON) and the git commit;
- ``iterations(run_id, iteration, timesteps, return_sum, episodes, return_mean, wall_time)``.

Only the sweep driver writes; workers hand their results back to it. :meth:`Store.record_result`
replaces a run's iterations and its result in one transaction, so a run recorded twice (a
resumed sweep) never leaves duplicate rows.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import socket
import sqlite3
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from policylab.errors import PolicylabError

__all__ = ["SCHEMA_VERSION", "STATUSES", "IterRecord", "RunRecord", "Store", "config_hash",
           "paper_metric", "pooled_metric"]

SCHEMA_VERSION = 1
FORMAT = "policylab-bench"
STATUSES = ("pending", "running", "done", "failed")

# Added within version 1 (opened stores get it when missing): the tuning protocol's choices.
_CHOICES = """
CREATE TABLE IF NOT EXISTS choices (
    sweep TEXT NOT NULL,
    grp TEXT NOT NULL,
    algo TEXT NOT NULL,
    options TEXT NOT NULL,
    score REAL,
    detail TEXT,
    PRIMARY KEY (sweep, grp, algo)
);
"""

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sweeps (
    name TEXT PRIMARY KEY,
    created REAL NOT NULL,
    command TEXT
);
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    sweep TEXT NOT NULL REFERENCES sweeps(name),
    task TEXT NOT NULL,
    algo TEXT NOT NULL,
    seed INTEGER NOT NULL,
    config TEXT NOT NULL,
    config_hash TEXT NOT NULL,
    status TEXT NOT NULL DEFAULT 'pending'
        CHECK (status IN ('pending', 'running', 'done', 'failed')),
    attempts INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    metric REAL,
    final_eval REAL,
    steps INTEGER,
    wall_time REAL,
    started REAL,
    ended REAL,
    host TEXT,
    versions TEXT,
    git_commit TEXT,
    UNIQUE (sweep, task, algo, seed, config_hash)
);
CREATE INDEX runs_by_sweep ON runs (sweep, status);
CREATE TABLE iterations (
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    iteration INTEGER NOT NULL,
    timesteps INTEGER NOT NULL,
    return_sum REAL NOT NULL,
    episodes INTEGER NOT NULL,
    return_mean REAL,
    wall_time REAL,
    PRIMARY KEY (run_id, iteration)
);
""" + _CHOICES



@functools.cache
def speed_options(algo: str) -> frozenset[str]:
    """The options of ``algo`` that choose how a run computes, not what it computes (a
    closed-form speed path beside its autograd reference, workers whose results equal the local
    evaluation's number for number): its Config's ``speed_options``. Unknown algorithms have
    none."""
    try:
        from policylab import registry

        return frozenset(getattr(registry.get(str(algo)).config_cls, "speed_options", ()))
    except Exception:  # not an algorithm of this version: every option counts
        return frozenset()


@functools.cache
def option_defaults(algo: str) -> dict[str, Any]:
    """Each Config field of ``algo`` with its default, as canonical JSON values (none for an
    algorithm this version does not know)."""
    import dataclasses

    try:
        from policylab import registry

        cls = registry.get(str(algo)).config_cls
    except Exception:
        return {}
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = _plain(f.default)
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            out[f.name] = _plain(f.default_factory())  # type: ignore[misc]
    return out


_NO_DEFAULT = object()


def config_hash(config: Mapping[str, Any]) -> str:
    """SHA-256 (16 hex digits) of the config's canonical JSON: stable across processes and runs.

    Two kinds of option in ``config["options"]`` do not count, so that resuming a committed
    store does not start its runs again: the algorithm's :func:`speed_options` (a run stored
    before such an option existed, or with another of its values, is the same run), and options
    at their Config default (a run stored before an option was added, which by convention
    defaults to the old behaviour, is the same run as one that spells the default out). Stores
    compare recomputed hashes (not the stored column), so these rules apply to runs stored under
    older ones.
    """
    plain = _plain(config)
    algo = plain.get("algo")
    skip = speed_options(str(algo))
    if isinstance(plain.get("options"), dict):
        defaults = option_defaults(str(algo))
        plain["options"] = {k: v for k, v in plain["options"].items()
                            if k not in skip and defaults.get(k, _NO_DEFAULT) != v}
    text = json.dumps(plain, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(obj: Any) -> Any:
    """Tuples → lists and NumPy scalars → Python numbers, so the JSON (and hash) is canonical."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):
        return obj.item()
    return obj


@dataclass(frozen=True)
class IterRecord:
    """One training iteration of one run.

    ``return_sum`` and ``episodes`` are the sum of the returns and the number of the episodes that
    ended during the iteration; ``return_mean`` is their ratio (NaN when none ended);
    ``wall_time`` is the run's training seconds up to the end of the iteration.
    """

    iteration: int
    timesteps: int
    return_sum: float
    episodes: int
    return_mean: float
    wall_time: float


@dataclass(frozen=True)
class RunRecord:
    """One run of a sweep as stored (``metric`` etc. are None until it is done)."""

    id: int
    sweep: str
    task: str
    algo: str
    seed: int
    config: dict[str, Any]
    config_hash: str
    status: str
    attempts: int
    error: str | None
    metric: float | None
    """Duan et al.'s metric: the mean over iterations of each iteration's average return
    (:func:`paper_metric`), computed from the stored iterations."""
    final_eval: float | None
    """Mean return of the deterministic policy after training."""
    steps: int | None
    wall_time: float | None
    started: float | None
    """UNIX seconds when the latest attempt started."""
    ended: float | None
    host: str | None
    versions: dict[str, str] = field(default_factory=dict)
    git_commit: str | None = None
    metric_pooled: float | None = None
    """Σ returns / Σ episodes over every trajectory of every iteration (:func:`pooled_metric`):
    not the paper's metric, kept beside it because rllab's users reported this one."""


def paper_metric(iterations: Iterable[IterRecord]) -> float:
    """Duan et al.'s metric, "average return over all training iterations": the mean over
    iterations of each iteration's average return Σ returns / episodes (rllab logs it per
    iteration as ``AverageReturn``; Table 1 averages that column). Iterations in which no
    episode ended have no average and are left out; NaN when none has one.

    Not :func:`pooled_metric`: pooling weighs the many short episodes of the first iterations.
    """
    means = [float(it.return_sum) / int(it.episodes) for it in iterations if int(it.episodes) > 0]
    return math.fsum(means) / len(means) if means else math.nan


def pooled_metric(iterations: Iterable[IterRecord]) -> float:
    """Σ returns / Σ episodes over all iterations (NaN with no episode): every trajectory
    weighs the same, so an iteration that ends many short episodes weighs more."""
    total, n = 0.0, 0
    for it in iterations:
        total += float(it.return_sum)
        n += int(it.episodes)
    return total / n if n else math.nan


def _none_if_nan(v: float | None) -> float | None:
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


class Store:
    """A results store file. Open one with :meth:`open` (existing) or :meth:`create` (new or
    existing); both give one-sentence :class:`PolicylabError` for a foreign file."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self._conn = conn
        self.path = path

    # ------------------------------------------------------------------ opening
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(str(path), timeout=60.0, isolation_level=None)
        conn.execute("PRAGMA foreign_keys = ON")
        return conn

    @classmethod
    def open(cls, path: str | Path) -> Store:
        """Open an existing store; a missing file, a file that is not a store or a store of
        another schema version gives one sentence."""
        p = Path(path)
        if not p.is_file():
            raise PolicylabError(
                f"no results store at {str(p)!r}: the file does not exist; run `policylab bench "
                f"... --store {p}` to create one."
            )
        conn = None
        try:
            conn = cls._connect(p)
            rows = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError:
            if conn is not None:
                conn.close()
            raise PolicylabError(
                f"{str(p)!r} is not a policylab results store (not an SQLite database with a "
                "meta table); pass a file written by `policylab bench --store`."
            ) from None
        if rows.get("format") != FORMAT:
            conn.close()
            raise PolicylabError(
                f"{str(p)!r} is an SQLite database but not a policylab results store; pass a "
                "file written by `policylab bench --store`."
            )
        version = rows.get("schema_version")
        if version != str(SCHEMA_VERSION):
            conn.close()
            raise PolicylabError(
                f"{str(p)!r} is a results store of schema version {version}, but this policylab "
                f"reads version {SCHEMA_VERSION}; use the policylab that wrote it or start a new "
                "store."
            )
        try:
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute(_CHOICES)
        except sqlite3.OperationalError:  # a read-only store can still be read
            pass
        return cls(conn, p)

    @classmethod
    def create(cls, path: str | Path) -> Store:
        """Create a new store at ``path`` (parents too), or open the store already there."""
        p = Path(path)
        if p.exists():
            return cls.open(p)
        p.parent.mkdir(parents=True, exist_ok=True)
        conn = cls._connect(p)
        try:
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute("BEGIN IMMEDIATE")
            exists = conn.execute(
                "SELECT 1 FROM sqlite_master WHERE name = 'meta'").fetchone()
            if exists is None:  # another process may have created it between the checks
                for stmt in _SCHEMA.split(";"):
                    if stmt.strip():
                        conn.execute(stmt)
                conn.executemany("INSERT INTO meta (key, value) VALUES (?, ?)",
                                 [("format", FORMAT), ("schema_version", str(SCHEMA_VERSION))])
            conn.execute("COMMIT")
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            conn.close()
            raise
        conn.close()
        return cls.open(p)

    def close(self) -> None:
        """Close the connection (the WAL is checkpointed into the main file)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None  # type: ignore[assignment]

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _tx(self, statements: Sequence[tuple[str, Sequence[Any]]]) -> list[sqlite3.Cursor]:
        """Run ``statements`` in one immediate transaction."""
        conn = self._conn
        out = []
        conn.execute("BEGIN IMMEDIATE")
        try:
            for sql, params in statements:
                out.append(conn.execute(sql, params))
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        return out

    # ------------------------------------------------------------------ reading
    def sweeps(self) -> list[str]:
        """Sweep names in the order they were created."""
        return [r[0] for r in self._conn.execute(
            "SELECT name FROM sweeps ORDER BY created, name").fetchall()]

    def runs(self, sweep: str | None = None) -> list[RunRecord]:
        """Every run (of ``sweep``, or of all sweeps), in the order they were added."""
        sql = "SELECT * FROM runs"
        params: tuple[Any, ...] = ()
        if sweep is not None:
            sql += " WHERE sweep = ?"
            params = (sweep,)
        cur = self._conn.execute(sql + " ORDER BY id", params)
        names = [d[0] for d in cur.description]
        rows = [dict(zip(names, row)) for row in cur.fetchall()]
        sums = self._iteration_sums(None if sweep is None else sweep)
        return [self._record(r, sums.get(r["id"])) for r in rows]

    def run(self, run_id: int) -> RunRecord:
        """One run by id."""
        cur = self._conn.execute("SELECT * FROM runs WHERE id = ?", (int(run_id),))
        row = cur.fetchone()
        if row is None:
            raise PolicylabError(f"the store {str(self.path)!r} has no run {run_id}.")
        sums = [(it.return_sum, it.episodes) for it in self.iterations(run_id)]
        return self._record(dict(zip([d[0] for d in cur.description], row)), sums)

    def _iteration_sums(self, sweep: str | None) -> dict[int, list[tuple[float, int]]]:
        """run id → [(return_sum, episodes)] in iteration order, for the metrics."""
        sql = "SELECT i.run_id, i.return_sum, i.episodes FROM iterations i"
        params: tuple[Any, ...] = ()
        if sweep is not None:
            sql += " JOIN runs r ON r.id = i.run_id WHERE r.sweep = ?"
            params = (sweep,)
        out: dict[int, list[tuple[float, int]]] = {}
        for rid, s, n in self._conn.execute(sql + " ORDER BY i.run_id, i.iteration", params):
            out.setdefault(int(rid), []).append((float(s), int(n)))
        return out

    @staticmethod
    def _record(r: dict[str, Any], sums: list[tuple[float, int]] | None = None) -> RunRecord:
        # Both metrics come from the stored iterations, so a store written when the `metric`
        # column held the pooled mean reads the same as a new one; a done run stored without
        # iterations keeps its column's value.
        metric, pooled = r["metric"], None
        if r["status"] == "done" and sums:
            its = [IterRecord(0, 0, s, n, math.nan, math.nan) for s, n in sums]
            metric = _none_if_nan(paper_metric(its))
            pooled = _none_if_nan(pooled_metric(its))
        return RunRecord(
            id=r["id"], sweep=r["sweep"], task=r["task"], algo=r["algo"], seed=r["seed"],
            config=json.loads(r["config"]), config_hash=r["config_hash"], status=r["status"],
            attempts=r["attempts"], error=r["error"], metric=metric, metric_pooled=pooled,
            final_eval=r["final_eval"], steps=r["steps"], wall_time=r["wall_time"],
            started=r["started"], ended=r["ended"], host=r["host"],
            versions=json.loads(r["versions"]) if r["versions"] else {},
            git_commit=r["git_commit"])

    def iterations(self, run_id: int) -> list[IterRecord]:
        """The per-iteration curve of one run, in iteration order."""
        rows = self._conn.execute(
            "SELECT iteration, timesteps, return_sum, episodes, return_mean, wall_time "
            "FROM iterations WHERE run_id = ? ORDER BY iteration", (int(run_id),)).fetchall()
        return [IterRecord(i, t, s, n, math.nan if m is None else m,
                           math.nan if w is None else w) for i, t, s, n, m, w in rows]

    def counts(self, sweep: str | None = None) -> dict[str, int]:
        """Runs per status (every status present, zeros included)."""
        sql = "SELECT status, COUNT(*) FROM runs"
        params: tuple[Any, ...] = ()
        if sweep is not None:
            sql += " WHERE sweep = ?"
            params = (sweep,)
        got = dict(self._conn.execute(sql + " GROUP BY status", params).fetchall())
        return {s: int(got.get(s, 0)) for s in STATUSES}

    # ------------------------------------------------------------------ writing (driver only)
    def add_sweep(self, name: str, command: str | None = None) -> None:
        """Create sweep ``name`` if it is new (its command line is kept for the record)."""
        self._tx([("INSERT OR IGNORE INTO sweeps (name, created, command) VALUES (?, ?, ?)",
                   (str(name), time.time(), command))])

    def add_run(self, sweep: str, task: str, algo: str, seed: int,
                config: Mapping[str, Any]) -> int:
        """The id of the run (sweep, task, algo, seed, config): added as ``pending`` if new,
        the existing row (whatever its status) otherwise."""
        cfg = _plain(config)
        h = config_hash(cfg)
        key = (str(sweep), str(task), str(algo), int(seed), h)
        self.add_sweep(sweep)
        for run_id, stored in self._conn.execute(
                "SELECT id, config FROM runs WHERE sweep = ? AND task = ? AND algo = ? AND "
                "seed = ?", key[:4]).fetchall():
            if config_hash(json.loads(stored)) == h:  # the same run, stored under older rules
                return int(run_id)
        self._tx([(
            "INSERT OR IGNORE INTO runs (sweep, task, algo, seed, config, config_hash) "
            "VALUES (?, ?, ?, ?, ?, ?)",
            (*key[:4], json.dumps(cfg, sort_keys=True), h))])
        row = self._conn.execute(
            "SELECT id FROM runs WHERE sweep = ? AND task = ? AND algo = ? AND seed = ? "
            "AND config_hash = ?", key).fetchone()
        return int(row[0])

    def mark_running(self, run_id: int, *, host: str | None = None) -> None:
        """A new attempt of the run starts now."""
        self._tx([(
            "UPDATE runs SET status = 'running', attempts = attempts + 1, started = ?, "
            "ended = NULL, host = ? WHERE id = ?",
            (time.time(), host or socket.gethostname(), int(run_id)))])

    def record_result(self, run_id: int, *, metric: float | None = None,
                      final_eval: float | None = None, steps: int | None = None,
                      wall_time: float | None = None,
                      iterations: Sequence[IterRecord] = (), host: str | None = None,
                      versions: Mapping[str, str] | None = None,
                      git_commit: str | None = None) -> None:
        """Mark the run done with its result; its iterations replace any stored before.

        ``metric=None`` computes :func:`paper_metric` from ``iterations``.
        """
        iterations = list(iterations)
        if metric is None:
            metric = paper_metric(iterations)
        sets = ["status = 'done'", "error = NULL", "metric = ?", "final_eval = ?", "steps = ?",
                "wall_time = ?", "ended = ?"]
        params: list[Any] = [_none_if_nan(metric), _none_if_nan(final_eval),
                             None if steps is None else int(steps),
                             None if wall_time is None else float(wall_time), time.time()]
        for col, val in (("host", host), ("git_commit", git_commit)):
            if val is not None:
                sets.append(f"{col} = ?")
                params.append(val)
        if versions is not None:
            sets.append("versions = ?")
            params.append(json.dumps(dict(versions), sort_keys=True))
        stmts: list[tuple[str, Sequence[Any]]] = [
            ("DELETE FROM iterations WHERE run_id = ?", (int(run_id),)),
            (f"UPDATE runs SET {', '.join(sets)} WHERE id = ?", (*params, int(run_id)))]
        for it in iterations:
            stmts.append((
                "INSERT INTO iterations (run_id, iteration, timesteps, return_sum, episodes, "
                "return_mean, wall_time) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (int(run_id), int(it.iteration), int(it.timesteps), float(it.return_sum),
                 int(it.episodes), _none_if_nan(it.return_mean), _none_if_nan(it.wall_time))))
        self._tx(stmts)

    def record_failure(self, run_id: int, error: str, *, wall_time: float | None = None,
                       host: str | None = None) -> None:
        """Mark the run failed with its error text (kept until a later attempt succeeds)."""
        sets = "status = 'failed', error = ?, ended = ?, wall_time = ?"
        params: list[Any] = [str(error), time.time(),
                             None if wall_time is None else float(wall_time)]
        if host is not None:
            sets += ", host = ?"
            params.append(host)
        self._tx([(f"UPDATE runs SET {sets} WHERE id = ?", (*params, int(run_id)))])

    def requeue_stale(self, sweep: str | None = None) -> int:
        """Runs left ``running`` by a killed driver become ``pending``; returns how many."""
        sql = "UPDATE runs SET status = 'pending' WHERE status = 'running'"
        params: tuple[Any, ...] = ()
        if sweep is not None:
            sql += " AND sweep = ?"
            params = (sweep,)
        return int(self._tx([(sql, params)])[0].rowcount)

    def record_choice(self, sweep: str, group: str, algo: str, options: Mapping[str, Any],
                      score: float, detail: Mapping[str, Any] | None = None) -> None:
        """Keep the tuning protocol's choice of ``options`` for ``algo`` on ``group``'s tasks."""
        self._tx([("INSERT OR REPLACE INTO choices (sweep, grp, algo, options, score, detail) "
                   "VALUES (?, ?, ?, ?, ?, ?)",
                   (str(sweep), str(group), str(algo), json.dumps(_plain(options), sort_keys=True),
                    _none_if_nan(score), json.dumps(_plain(detail or {}), sort_keys=True)))])

    def choices(self, sweep: str) -> dict[tuple[str, str], dict[str, Any]]:
        """(group, algo) → chosen options of a tuning sweep."""
        rows = self._conn.execute("SELECT grp, algo, options FROM choices WHERE sweep = ?",
                                  (str(sweep),)).fetchall()
        return {(g, a): json.loads(o) for g, a, o in rows}

    def set_versions(self, run_id: int, versions: Mapping[str, str],
                     git_commit: str | None) -> None:
        """Record the library versions and git commit a run used."""
        self._tx([("UPDATE runs SET versions = ?, git_commit = ? WHERE id = ?",
                   (json.dumps(dict(versions), sort_keys=True), git_commit, int(run_id)))])
