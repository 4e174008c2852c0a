"""The store's driver lease: one live driver per store, refused with one sentence naming it; a
stale lease (a killed driver, or missed heartbeats) is taken over; a driver whose lease was taken
over stops writing."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from policylab.bench import store as store_mod
from policylab.bench.store import LeaseLost, Store, StoreBusy


def _fake_driver(path, *, host: str, pid: int, heartbeat: float, boot=None,
                 interval: float = 5.0) -> None:
    """Write another driver's lease row, as a driver on ``host`` would have."""
    with Store.create(path) as st:
        st._conn.execute(
            "INSERT OR REPLACE INTO driver (id, token, host, boot, pid, started, heartbeat, "
            "interval, command) VALUES (1, 'other', ?, ?, ?, ?, ?, ?, 'policylab bench ...')",
            (host, boot, pid, heartbeat - 60, heartbeat, interval))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_acquire_writes_the_lease_and_release_deletes_it(tmp_path):
    path = tmp_path / "s.db"
    with Store.create(path) as st:
        assert st.driver() is None
        with st.acquire_driver("policylab bench x") as lease:
            d = st.driver()
            assert (d.host, d.pid, d.command) == (socket.gethostname(), os.getpid(),
                                                  "policylab bench x")
            assert d.token == lease.token and not d.stale()
            with st.acquire_driver() as again:  # re-entrant for the same Store
                assert again is lease
            assert st.driver() is not None  # the outer hold still has it
            st.add_run("s", "CartPole-v1", "random", 0, {"algo": "random", "options": {}})
        assert st.driver() is None
        assert lease.previous is None


def test_a_second_live_driver_is_refused_with_one_sentence(tmp_path):
    path = tmp_path / "s.db"
    with Store.create(path) as a, Store.open(path) as b:
        a.acquire_driver("policylab bench first")
        with pytest.raises(StoreBusy) as e:
            b.acquire_driver("policylab bench second")
        msg = str(e.value)
        assert f"pid {os.getpid()} on host {socket.gethostname()}" in msg
        assert "driving since" in msg and "UTC" in msg and "pass another --store" in msg
        assert "\n" not in msg
        assert b.lease is None and a.driver().command == "policylab bench first"
        # a live driver on another machine is refused too (its heartbeat is fresh)
    other = tmp_path / "o.db"
    _fake_driver(other, host="node-7", pid=4242, heartbeat=time.time())
    with Store.open(other) as st, pytest.raises(StoreBusy, match="pid 4242 on host node-7"):
        st.acquire_driver()


def test_a_killed_driver_on_this_machine_is_taken_over_at_once(tmp_path):
    path = tmp_path / "s.db"
    pid = _dead_pid()
    _fake_driver(path, host=socket.gethostname(), pid=pid, heartbeat=time.time(),
                 boot=store_mod._boot_id())
    with Store.open(path) as st:
        assert st.driver().stale()
        with st.acquire_driver() as lease:
            assert lease.previous is not None and lease.previous.pid == pid
            assert st.driver().pid == os.getpid()


def test_a_driver_elsewhere_is_stale_after_its_missed_beats(tmp_path):
    path = tmp_path / "s.db"
    now = time.time()
    limit = store_mod.STALE_BEATS * 5.0
    _fake_driver(path, host="node-7", pid=1, heartbeat=now - limit + 5)
    with Store.open(path) as st:
        d = st.driver()
        assert not d.stale(now) and d.stale(now + 6)  # the pid means nothing on another host
        with pytest.raises(StoreBusy):
            st.acquire_driver()
    _fake_driver(path, host="node-7", pid=1, heartbeat=now - limit - 1)
    with Store.open(path) as st, st.acquire_driver() as lease:
        assert lease.previous.host == "node-7"
    # the same host name after a reboot: the pid is not trusted, the beats decide
    _fake_driver(path, host=socket.gethostname(), pid=_dead_pid(), heartbeat=now, boot="before")
    with Store.open(path) as st:
        assert not st.driver().stale()


def test_the_heartbeat_advances(tmp_path):
    with Store.create(tmp_path / "s.db") as st, st.acquire_driver(interval=0.05):
        first = st.driver().heartbeat
        t0 = time.time()
        while st.driver().heartbeat == first and time.time() - t0 < 10:
            time.sleep(0.02)
        assert st.driver().heartbeat > first


def test_a_taken_over_driver_stops_writing(tmp_path):
    path = tmp_path / "s.db"
    with Store.create(path) as st:
        run = st.add_run("s", "CartPole-v1", "random", 0, {"algo": "random", "options": {}})
        lease = st.acquire_driver(interval=0.05)
        # what a second driver does once this one's beats look stale
        other = Store.open(path)
        other._conn.execute("UPDATE driver SET token = 'theirs', pid = 4242, host = 'node-7'")
        t0 = time.time()
        while not lease.lost.is_set() and time.time() - t0 < 10:
            time.sleep(0.02)
        assert lease.lost.is_set()
        with pytest.raises(LeaseLost, match="pid 4242 on host node-7") as e:
            st.mark_running(run)
        assert "\n" not in str(e.value)
        assert st.run(run).status == "pending"
        with pytest.raises(LeaseLost):
            st.acquire_driver()
    # closing the first store left the new driver's lease alone
    assert other.driver().token == "theirs"
    other.close()


def test_a_write_between_beats_is_refused_too(tmp_path):
    path = tmp_path / "s.db"
    with Store.create(path) as st, st.acquire_driver(interval=3600) as lease:
        run = st.add_run("s", "CartPole-v1", "random", 0, {"algo": "random", "options": {}})
        with Store.open(path) as other:
            other._conn.execute("UPDATE driver SET token = 'theirs'")
        assert not lease.lost.is_set()  # no beat yet: the transaction itself checks
        with pytest.raises(LeaseLost):
            st.record_failure(run, "x")
        assert lease.lost.is_set()


def test_workers_are_still_forked_beside_the_heartbeat(tmp_path):
    from policylab.bench.runner import LocalBackend

    with Store.create(tmp_path / "s.db") as st, st.acquire_driver(interval=0.01):
        pool = LocalBackend(1)
        try:
            proc, _ = pool._idle[0]
            assert type(proc).__name__ == "ForkProcess"
        finally:
            pool.shutdown()


def test_a_read_only_store_refuses_a_driver_with_one_sentence(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes read-only files")
    path = tmp_path / "s.db"
    Store.create(path).close()
    path.chmod(0o444)
    with Store.open(path) as st, pytest.raises(store_mod.PolicylabError,
                                              match="a driver needs a store it can write"):
        st.acquire_driver()


def test_readers_leave_a_store_from_before_leases_as_it_is(tmp_path):
    import hashlib
    import sqlite3

    path = tmp_path / "old.db"
    Store.create(path).close()
    con = sqlite3.connect(path)
    con.execute("DROP TABLE driver")  # as a store written before leases existed
    con.commit()
    con.close()
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    with Store.open(path) as st:  # what `policylab report` and `bench --status` do
        assert st.driver() is None and st.runs() == []
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest
    with Store.open(path) as st, st.acquire_driver():  # the first driver adds the table
        assert st.driver().pid == os.getpid()
