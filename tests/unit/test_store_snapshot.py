"""tools/store_snapshot.py: a consistent one-file copy of a store a driver is writing."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from policylab.bench.store import IterRecord, Store

_PATH = Path(__file__).resolve().parents[2] / "tools" / "store_snapshot.py"
_spec = importlib.util.spec_from_file_location("store_snapshot", _PATH)
snap = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(snap)


def test_snapshot_of_a_live_store_holds_what_the_wal_holds(tmp_path):
    live = tmp_path / "live.db"
    st = Store.create(live)  # stays open: its writes sit in the WAL, not yet in live.db
    a = st.add_run("s", "T", "trpo", 0, {})
    st.mark_running(a)
    st.record_result(a, iterations=[IterRecord(1, 10, 30.0, 3, 10.0, 0.1)])
    b = st.add_run("s", "T", "trpo", 1, {})
    st.mark_running(b)
    assert (tmp_path / "live.db-wal").exists()
    counts = snap.snapshot(live, tmp_path / "out" / "copy.db")
    st.close()
    assert counts == {"done": 1, "running": 1}
    assert not (tmp_path / "out" / "copy.db-wal").exists()
    with Store.open(tmp_path / "out" / "copy.db") as c:
        assert [r.status for r in c.runs()] == ["done", "running"]
        assert c.run(a).metric == 10.0
