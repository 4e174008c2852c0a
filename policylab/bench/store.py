"""The results store of ``policylab bench``: one SQLite file (stdlib ``sqlite3``, WAL mode).

Tables (schema version :data:`SCHEMA_VERSION`, documented in ``docs/bench.md``):

- ``meta(key, value)``: ``format = policylab-bench`` and ``schema_version``;
- ``sweeps(name, created, command)``: one row per named sweep;
- ``runs``: one row per (sweep, task, algo, seed, config hash): the full config as JSON, status
  ``pending`` / ``running`` / ``done`` / ``failed``, attempts, error text, the paper's metric (as
  recorded; readers recompute it and the pooled mean from ``iterations``), the
  final deterministic evaluation, steps, wall time, start / end (UNIX seconds), host, versions
  (JSON) and the git commit;
- ``iterations(run_id, iteration, timesteps, return_sum, episodes, return_mean, wall_time)``;
- ``driver``: at most one row, the lease of the driver that writes the store now (host, pid,
  since when, its latest heartbeat).

Only the sweep driver writes; workers hand their results back to it. One driver at a time:
:meth:`Store.acquire_driver` takes the store's lease, a thread renews it every few seconds, and
a second driver is refused with one sentence naming the live one (see :class:`DriverLease`).
:meth:`Store.record_result` replaces a run's iterations and its result in one transaction, so a
run recorded twice (a resumed sweep) never leaves duplicate rows.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import socket
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from policylab.errors import PolicylabError

__all__ = ["SCHEMA_VERSION", "STATUSES", "DriverInfo", "DriverLease", "IterRecord", "LeaseLost",
           "RunRecord", "Store", "StoreBusy", "config_hash", "paper_metric", "pooled_metric"]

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

# Added within version 1 (opened stores get it when missing): the lease of the one driver.
_DRIVER = """
CREATE TABLE IF NOT EXISTS driver (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    token TEXT NOT NULL,
    host TEXT NOT NULL,
    boot TEXT,
    pid INTEGER NOT NULL,
    started REAL NOT NULL,
    heartbeat REAL NOT NULL,
    interval REAL NOT NULL,
    command TEXT
);
"""

HEARTBEAT_S = 5.0
"""Seconds between a driver's heartbeats."""
STALE_BEATS = 6
"""A lease whose heartbeat is older than this many beats belongs to a stopped driver."""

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
""" + _CHOICES + _DRIVER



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


TUNE_SUFFIX = ":tune"
"""A tuning sweep is named after its main sweep plus this (``basic-paper:tune``)."""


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


class StoreBusy(PolicylabError):
    """Another driver, alive, holds the store's lease."""


class LeaseLost(PolicylabError):
    """This driver's lease went to another driver (its heartbeat went stale, e.g. while the
    process was paused); it must stop writing."""


class StoreDamaged(PolicylabError):
    """An SQLite results store whose file is truncated or corrupt."""


def _boot_id() -> str | None:
    """This boot of this machine (Linux), so that a pid is only trusted on the machine and boot
    it was recorded on."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip() or None
    except OSError:
        return None


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine exists and is not a zombie."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: it exists
        return True
    except OSError:
        return False
    try:  # a killed child its parent has not reaped yet is gone for our purpose
        stat = Path(f"/proc/{int(pid)}/stat").read_text()
        return stat.rpartition(")")[2].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _when(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(t))


@dataclass(frozen=True)
class DriverInfo:
    """The store's lease as recorded: which driver holds it, since when, its latest beat."""

    host: str
    pid: int
    started: float
    heartbeat: float
    interval: float
    command: str | None = None
    boot: str | None = None
    token: str = ""

    def age(self, now: float | None = None) -> float:
        """Seconds since the latest heartbeat."""
        return max(0.0, (time.time() if now is None else now) - self.heartbeat)

    def stale(self, now: float | None = None) -> bool:
        """True when the driver is gone: its process no longer exists (known only on its own
        machine and boot), or it missed :data:`STALE_BEATS` heartbeats in a row."""
        if (self.host == socket.gethostname() and self.boot is not None
                and self.boot == _boot_id()):
            if not _pid_alive(self.pid):
                return True
            if self.pid == os.getpid() and self.token not in _HELD:
                return True  # this process's own lease, left by a hold cut short (Ctrl-C)
        return self.age(now) > STALE_BEATS * self.interval

    def describe(self) -> str:
        """``pid 123 on host h, driving since <UTC time>, last heartbeat 2 s ago``."""
        return (f"pid {self.pid} on host {self.host}, driving since {_when(self.started)}, "
                f"last heartbeat {self.age():.0f} s ago")


def _read_driver(conn: sqlite3.Connection) -> DriverInfo | None:
    row = conn.execute("SELECT host, pid, started, heartbeat, interval, command, boot, token "
                       "FROM driver WHERE id = 1").fetchone()
    if row is None:
        return None
    host, pid, started, beat, interval, command, boot, token = row
    return DriverInfo(str(host), int(pid), float(started), float(beat), float(interval),
                      command, boot, str(token))


_HELD: set[str] = set()
"""The tokens of the leases this process holds now."""

_BEAT_LOCK = threading.Lock()
"""Held by a heartbeat while it is inside SQLite, and around ``fork`` (below), so that a worker
forked by the driver never inherits a connection or a lock mid-use."""
if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_BEAT_LOCK.acquire, after_in_parent=_BEAT_LOCK.release,
                        after_in_child=_BEAT_LOCK.release)

HEARTBEAT_THREAD = "policylab-store-heartbeat"
"""The name of the lease's heartbeat thread (fork-safe: see ``_BEAT_LOCK``)."""


class DriverLease:
    """The lease of the one driver that writes a store: a row in its ``driver`` table that a
    daemon thread renews every ``interval`` seconds through its own connection.

    A driver is refused the store while another driver's lease is live; a lease is taken over
    when its holder is gone (:meth:`DriverInfo.stale`). If this driver's lease is taken over (it
    was paused longer than the stale limit), :attr:`lost` is set and the store's writes raise
    :class:`LeaseLost` rather than write beside the new driver. One driver, not several
    cooperating ones: a driver's backend already spreads its runs over every core or Ray node,
    two drivers on one machine would each claim all its cores, and SQLite's locks are not to be
    trusted on the network file systems several machines would share a store through.
    """

    def __init__(self, path: Path, info: DriverInfo, previous: DriverInfo | None,
                 on_exit: Any = None) -> None:
        self.path = path
        self._on_exit = on_exit
        self.info = info
        self.previous = previous
        """The stale lease this one replaced (a killed driver's), if any."""
        self.lost = threading.Event()
        self._stop = threading.Event()
        _HELD.add(info.token)
        self._thread = threading.Thread(target=self._beat, name=HEARTBEAT_THREAD, daemon=True)
        self._thread.start()

    @property
    def token(self) -> str:
        return self.info.token

    def __enter__(self) -> DriverLease:
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._on_exit is not None:
            self._on_exit()

    def _beat(self) -> None:
        conn = None
        try:
            while not self._stop.wait(self.info.interval):
                try:
                    with _BEAT_LOCK:
                        if conn is None:
                            conn = sqlite3.connect(str(self.path), timeout=self.info.interval,
                                                   isolation_level=None)
                        cur = conn.execute("UPDATE driver SET heartbeat = ? WHERE id = 1 AND "
                                           "token = ?", (time.time(), self.token))
                    if cur.rowcount == 0:
                        self.lost.set()
                        return
                except sqlite3.Error:  # busy or briefly unreadable: the next beat tries again
                    continue
        finally:
            if conn is not None:
                with _BEAT_LOCK:
                    conn.close()

    def release(self, conn: sqlite3.Connection | None) -> None:
        """Stop the heartbeat and delete the lease (if it is still ours)."""
        _HELD.discard(self.token)
        self._stop.set()
        self._thread.join(timeout=max(5.0, 2 * self.info.interval))
        if conn is not None and not self.lost.is_set():
            try:
                conn.execute("DELETE FROM driver WHERE id = 1 AND token = ?", (self.token,))
            except sqlite3.Error:  # it goes stale by itself
                pass

    def lost_error(self, conn: sqlite3.Connection | None = None) -> LeaseLost:
        now = _read_driver(conn) if conn is not None else None
        who = f" ({now.describe()})" if now is not None and now.token != self.token else ""
        return LeaseLost(
            f"this driver lost the lease of {str(self.path)!r}: its heartbeat stopped for over "
            f"{STALE_BEATS * self.info.interval:.0f} s (was the process paused?) and another "
            f"driver{who} took the store over and re-queued its runs; this one stopped writing, "
            "so watch the sweep with `policylab bench --status` or rerun once that driver ends."
        )


_DAMAGED_HINT = ("it is left as it is: restore it from a copy (or salvage it with sqlite3's "
                 "`.recover`), or pass a new --store")


def _damaged(p: Path, why: str) -> StoreDamaged:
    why = " ".join(why.split())  # one line, whatever SQLite said
    return StoreDamaged(f"{str(p)!r} is a damaged policylab results store ({why}); "
                        f"{_DAMAGED_HINT}.")


def _is_damage(e: sqlite3.DatabaseError) -> bool:
    text = str(e).lower()
    return any(w in text for w in ("malformed", "not a database", "disk i/o", "corrupt"))


def _sqlite_header(p: Path) -> tuple[int, bytes]:
    """The file's size and its first 100 bytes (SQLite's header), or a sentence why not."""
    try:
        with open(p, "rb") as f:
            return os.fstat(f.fileno()).st_size, f.read(100)
    except OSError as e:
        raise PolicylabError(f"cannot read the results store {str(p)!r} ({e.strerror}); check "
                             "its permissions or pass another --store.") from None


def _truncated(p: Path, size: int, header: bytes) -> str | None:
    """Why the SQLite file is shorter than its header says (None when it is not, or when a
    live write-ahead log or journal means the main file alone need not be complete)."""
    if len(header) < 100:
        return f"the file is {size} bytes, shorter than SQLite's 100-byte header"
    for suffix in ("-wal", "-journal"):
        side = p.with_name(p.name + suffix)
        try:
            if side.stat().st_size > 0:
                return None
        except OSError:
            pass
    page = int.from_bytes(header[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(header[28:32], "big")
    if header[24:28] != header[92:96] or pages == 0:  # the in-header size is not valid
        return None
    if size < pages * page:
        return (f"the file is {size:,} bytes but its header says {pages * page:,}: it was cut "
                "short")
    return None


def _reads(method: Any) -> Any:
    """A store method whose SQLite "malformed" errors become one :class:`StoreDamaged`
    sentence (a damage that opening could not see, e.g. behind a live write-ahead log)."""

    @functools.wraps(method)
    def wrapper(self: Store, *args: Any, **kw: Any) -> Any:
        try:
            return method(self, *args, **kw)
        except sqlite3.DatabaseError as e:
            if _is_damage(e):
                raise _damaged(self.path, f"SQLite says: {e}") from None
            raise

    return wrapper


class Store:
    """A results store file. Open one with :meth:`open` (existing) or :meth:`create` (new or
    existing); both give one-sentence :class:`PolicylabError` for a foreign file."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self._conn = conn
        self.path = path
        self._lease: DriverLease | None = None
        self._lease_depth = 0

    # ------------------------------------------------------------------ opening
    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(str(path), timeout=60.0, isolation_level=None)
        conn.execute("PRAGMA foreign_keys = ON")
        return conn

    @staticmethod
    def check_path(path: str | Path) -> None:
        """One sentence (:class:`PolicylabError`) when ``path`` cannot be a store file: a
        directory, or something other than a regular file. A missing path is fine."""
        p = Path(path)
        if p.is_dir():
            raise PolicylabError(
                f"{str(p)!r} is a directory, not a results store file; pass a file path such "
                f"as {str(p / 'results.db')!r}.")
        if p.exists() and not p.is_file():
            raise PolicylabError(f"{str(p)!r} is not a regular file, so it cannot be a results "
                                 "store; pass a file path such as results.db.")

    @classmethod
    def open(cls, path: str | Path) -> Store:
        """Open an existing store; a missing file, a directory, a file that is not a store, a
        damaged (e.g. truncated) store or a store of another schema version gives one sentence.
        Nothing is written to a file that is not a sound store."""
        p = Path(path)
        cls.check_path(p)
        if not p.exists():
            raise PolicylabError(
                f"no results store at {str(p)!r}: the file does not exist; pass the path of a "
                "store that `policylab bench --store` wrote (check the spelling)."
            )
        size, header = _sqlite_header(p)
        if not header.startswith(b"SQLite format 3\x00"):
            raise PolicylabError(
                f"{str(p)!r} is not a policylab results store (not an SQLite database with a "
                "meta table); pass a file written by `policylab bench --store`."
            )
        why = _truncated(p, size, header)
        if why is not None:
            raise _damaged(p, why)
        conn = None
        try:
            conn = cls._connect(p)
            rows = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError as e:
            if conn is not None:
                conn.close()
            if _is_damage(e):
                raise _damaged(p, f"SQLite says: {e}") from None
            if "unable to open" in str(e):
                raise PolicylabError(f"cannot open the results store {str(p)!r} (SQLite says: "
                                     f"{e}); check the file's and its directory's permissions."
                                     ) from None
            raise PolicylabError(
                f"{str(p)!r} is an SQLite database but not a policylab results store (it has "
                "no meta table); pass a file written by `policylab bench --store`."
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
        try:  # reads every page, so a store cut off behind a live write-ahead log shows too
            check = conn.execute("PRAGMA quick_check(1)").fetchone()
        except sqlite3.DatabaseError as e:
            conn.close()
            if _is_damage(e):
                raise _damaged(p, f"SQLite says: {e}") from None
            raise
        if check is None or check[0] != "ok":
            conn.close()
            said = " ".join(str(check[0] if check else "?")
                            .replace("*** in database main ***", "").split())
            raise _damaged(p, f"SQLite's integrity check says: {said}")
        try:
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute(_CHOICES)
        except sqlite3.OperationalError:  # a read-only store can still be read
            pass
        return cls(conn, p)  # the driver table comes with the first driver, not with a reader

    @classmethod
    def create(cls, path: str | Path) -> Store:
        """Create a new store at ``path`` (parents too), or open the store already there (an
        empty file becomes a new store; anything else is opened, never overwritten)."""
        p = Path(path)
        cls.check_path(p)
        if p.exists() and p.stat().st_size > 0:
            return cls.open(p)
        made = False
        try:
            parent = p.parent
            while not parent.exists() and parent != parent.parent:
                parent = parent.parent
            if not parent.is_dir():  # e.g. a file where the path needs a directory
                raise NotADirectoryError(20, os.strerror(20))
            p.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.close(os.open(p, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
                made = True
            except FileExistsError:  # another driver created it between the checks
                pass
        except OSError as e:
            note = ""
            if not parent.is_dir():
                note = f": {str(parent)!r} is not a directory"
            elif isinstance(e, FileNotFoundError):
                note = f": {str(parent)!r} does not take new files"
            raise PolicylabError(
                f"cannot create a results store at {str(p)!r} ({e.strerror}{note}); pass a "
                "--store path in a directory you can write, e.g. results.db."
            ) from None
        try:
            conn = cls._connect(p)
        except sqlite3.Error as e:
            if made:
                p.unlink(missing_ok=True)
            raise PolicylabError(f"cannot create a results store at {str(p)!r} (SQLite says: "
                                 f"{e}); pass a --store path in a directory you can write."
                                 ) from None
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
        except sqlite3.DatabaseError as e:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            conn.close()
            if made:
                p.unlink(missing_ok=True)
            raise PolicylabError(f"cannot create a results store at {str(p)!r} (SQLite says: "
                                 f"{e}); pass a --store path in a directory you can write."
                                 ) from None
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            conn.close()
            raise
        conn.close()
        return cls.open(p)

    def close(self) -> None:
        """Release the driver lease if this store holds it, and close the connection (the WAL
        is checkpointed into the main file)."""
        if self._lease is not None:
            self._lease.release(self._conn)
            self._lease, self._lease_depth = None, 0
        if self._conn is not None:
            self._conn.close()
            self._conn = None  # type: ignore[assignment]

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ the driver lease
    def driver(self) -> DriverInfo | None:
        """The store's lease as recorded (its holder may be gone: see :meth:`DriverInfo.stale`),
        None when no driver holds it."""
        try:
            return _read_driver(self._conn)
        except sqlite3.OperationalError:  # a read-only store of an older version: no table
            return None

    def acquire_driver(self, command: str | None = None, *,
                       interval: float = HEARTBEAT_S) -> DriverLease:
        """Take the store's driver lease (a context manager that releases it), or raise
        :class:`StoreBusy` naming the live driver that holds it. A stale lease (its driver
        killed) is taken over; :attr:`DriverLease.previous` says whose it was. Re-entrant for
        this Store object."""
        if self._lease is not None:
            if self._lease.lost.is_set():
                raise self._lease.lost_error(self._conn)
            self._lease_depth += 1
            return self._lease
        conn = self._conn
        now = time.time()
        info = DriverInfo(socket.gethostname(), os.getpid(), now, now, float(interval),
                          command, _boot_id(), uuid.uuid4().hex)
        try:
            conn.execute("BEGIN IMMEDIATE")
            conn.execute(_DRIVER)  # a store written before leases existed gets the table now
        except sqlite3.OperationalError as e:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise PolicylabError(f"cannot write the results store {str(self.path)!r} (SQLite "
                                 f"says: {e}); a driver needs a store it can write.") from None
        try:
            held = _read_driver(conn)
            if held is not None and not held.stale():
                conn.execute("ROLLBACK")
                raise StoreBusy(
                    f"the results store {str(self.path)!r} is in use by another driver, "
                    f"{held.describe()}; wait for it to finish (`policylab bench --status "
                    f"{self.path}` shows its progress), stop it, or pass another --store.")
            conn.execute(
                "INSERT OR REPLACE INTO driver (id, token, host, boot, pid, started, heartbeat, "
                "interval, command) VALUES (1, ?, ?, ?, ?, ?, ?, ?, ?)",
                (info.token, info.host, info.boot, info.pid, info.started, info.heartbeat,
                 info.interval, command))
            conn.execute("COMMIT")
        except StoreBusy:
            raise
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        self._lease = DriverLease(self.path, info, held, on_exit=self.release_driver)
        self._lease_depth = 1
        return self._lease

    def release_driver(self) -> None:
        """Give one hold of the lease back; the last one deletes it."""
        if self._lease is None:
            return
        self._lease_depth -= 1
        if self._lease_depth <= 0:
            self._lease.release(self._conn)
            self._lease, self._lease_depth = None, 0

    @property
    def lease(self) -> DriverLease | None:
        """The driver lease this Store holds, if any."""
        return self._lease

    @_reads
    def _tx(self, statements: Sequence[tuple[str, Sequence[Any]]]) -> list[sqlite3.Cursor]:
        """Run ``statements`` in one immediate transaction; while this Store holds the driver
        lease, only if the lease is still its own (checked inside the transaction)."""
        conn = self._conn
        out = []
        conn.execute("BEGIN IMMEDIATE")
        try:
            if self._lease is not None:
                row = conn.execute("SELECT token FROM driver WHERE id = 1").fetchone()
                if row is None or row[0] != self._lease.token:
                    self._lease.lost.set()
                    raise self._lease.lost_error(conn)
            for sql, params in statements:
                out.append(conn.execute(sql, params))
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        return out

    # ------------------------------------------------------------------ reading
    @_reads
    def sweeps(self) -> list[str]:
        """Sweep names in the order they were created."""
        return [r[0] for r in self._conn.execute(
            "SELECT name FROM sweeps ORDER BY created, name").fetchall()]

    @_reads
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

    @_reads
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

    @_reads
    def iterations(self, run_id: int) -> list[IterRecord]:
        """The per-iteration curve of one run, in iteration order."""
        rows = self._conn.execute(
            "SELECT iteration, timesteps, return_sum, episodes, return_mean, wall_time "
            "FROM iterations WHERE run_id = ? ORDER BY iteration", (int(run_id),)).fetchall()
        return [IterRecord(i, t, s, n, math.nan if m is None else m,
                           math.nan if w is None else w) for i, t, s, n, m, w in rows]

    @_reads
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

    @_reads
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

    def reset_run(self, run_id: int) -> None:
        """Forget run ``run_id``'s result, iterations and attempts: ``pending`` again."""
        self._tx([("DELETE FROM iterations WHERE run_id = ?", (int(run_id),)),
                  ("UPDATE runs SET status = 'pending', attempts = 0, error = NULL, "
                   "metric = NULL, final_eval = NULL, steps = NULL, wall_time = NULL, "
                   "started = NULL, ended = NULL WHERE id = ?", (int(run_id),))])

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

    @_reads
    def tuning(self) -> list[dict[str, Any]]:
        """Every stored tuning choice: sweep, group, algo, options, score and detail (the
        per-task mean − std of each setting, as :func:`~policylab.bench.runner.tune` kept it)."""
        rows = self._conn.execute("SELECT sweep, grp, algo, options, score, detail FROM choices "
                                  "ORDER BY sweep, grp, algo").fetchall()
        return [{"sweep": sw, "group": g, "algo": a, "options": json.loads(o), "score": sc,
                 "detail": json.loads(d) if d else {}} for sw, g, a, o, sc, d in rows]

    @_reads
    def choices(self, sweep: str) -> dict[tuple[str, str], dict[str, Any]]:
        """(group, algo) → chosen options of a tuning sweep."""
        return {(c["group"], c["algo"]): c["options"] for c in self.tuning()
                if c["sweep"] == str(sweep)}

    def set_versions(self, run_id: int, versions: Mapping[str, str],
                     git_commit: str | None) -> None:
        """Record the library versions and git commit a run used."""
        self._tx([("UPDATE runs SET versions = ?, git_commit = ? WHERE id = ?",
                   (json.dumps(dict(versions), sort_keys=True), git_commit, int(run_id)))])
