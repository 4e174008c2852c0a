"""tools/store_merge.py: a store's finished runs replace or join another store's, config by
config, with their iterations and run directories; the rest of the target is left alone."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from policylab.bench.runner import run_dir_for
from policylab.bench.store import IterRecord, Store

_PATH = Path(__file__).resolve().parents[2] / "tools" / "store_merge.py"
_spec = importlib.util.spec_from_file_location("store_merge", _PATH)
tool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tool)


def _done(st: Store, sweep: str, seed: int, value: float, cfg: dict) -> int:
    rid = st.add_run(sweep, "T", "trpo", seed, cfg)
    st.record_result(rid, final_eval=value, iterations=[IterRecord(1, 10, 2 * value, 2, value,
                                                                   0.1)], host="elsewhere")
    return rid


def test_merge_replaces_same_configs_adds_new_ones_and_keeps_the_rest(tmp_path):
    src, dst = tmp_path / "from.db", tmp_path / "into.db"
    with Store.create(dst) as d:
        old = _done(d, "s", 0, 1.0, {"lr": 1})
        other = _done(d, "s", 0, 5.0, {"lr": 2})  # another config: untouched
        pending = d.add_run("s", "T", "trpo", 2, {"lr": 1})
    with Store.create(src) as s:
        new0 = _done(s, "s", 0, 3.0, {"lr": 1})
        _done(s, "s", 1, 4.0, {"lr": 1})
        s.add_run("s", "T", "trpo", 3, {"lr": 1})  # not done: not merged
    run_dir = run_dir_for(src, new0, "T", "trpo", 0)
    run_dir.mkdir(parents=True)
    (run_dir / "progress.csv").write_text("iteration\n1\n")
    assert tool.merge(src, dst) == {"replaced": 1, "added": 1, "unchanged": 0}
    with Store.open(dst) as d:
        runs = {(r.seed, r.config["lr"]): r for r in d.runs("s")}
        assert runs[(0, 1)].id == old and runs[(0, 1)].metric == 3.0
        assert runs[(0, 1)].host == "elsewhere"
        assert runs[(1, 1)].metric == 4.0
        assert runs[(0, 2)].id == other and runs[(0, 2)].metric == 5.0
        assert runs[(2, 1)].id == pending and runs[(2, 1)].status == "pending"
        assert (3, 1) not in runs
        assert [i.return_sum for i in d.iterations(old)] == [6.0]
    copied = run_dir_for(dst, old, "T", "trpo", 0) / "progress.csv"
    assert copied.read_text() == "iteration\n1\n"
    assert tool.merge(src, dst) == {"replaced": 0, "added": 0, "unchanged": 2}
