"""A Ray cluster of two nodes on this machine, through Ray's own multi-node mechanics (`ray start
--head`, `ray start --address`, each node its own raylet and temp dir), driven by `policylab bench
--backend ray --ray-address auto`:

1. the second node is lost (its run's worker, raylet and every other process SIGKILLed) while a
   run is mid-way on it: Ray retries the lost run on the head, it continues from its
   checkpoint, and the sweep finishes;
2. the head then dies (every process of it SIGKILLed) while runs are under way: the driver ends;
3. a new cluster and a restarted driver resume from the store;

and every run ends with the numbers the local backend gives. Every process the test starts is
a child of a `ray start --block` it launched in a session of its own, and is killed by pid.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from policylab.bench import runner
from policylab.bench.protocol import load_protocol
from policylab.bench.store import Store

pytestmark = pytest.mark.slow
ray = pytest.importorskip("ray")

PROTOCOL = """
description: test protocol (tiny budgets, a checkpoint every iteration)
eval_episodes: {value: 2, source: test}
checkpoint_every: {value: 1, source: test}
categories:
  classic:
    batch_size: {value: 512, source: test}
    iterations: {value: 12, source: test}
    horizon: {value: null, source: test}
    discount: {value: 0.99, source: test}
    presets: {}
algorithms:
  reinforce:
    kind: batch
    options:
      hidden: {value: [16], source: test}
"""
SEEDS = "0-3"
RAY = str(Path(sys.executable).with_name("ray"))
DEADLINE_S = 420.0  # the whole test; each wait below is bounded by what is left of it


def _free_ports(n: int) -> list[int]:
    """``n`` distinct ports free now (all bound at once, so none is handed out twice)."""
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


_PORTS: list[int] = []


def _port() -> int:
    if not _PORTS:
        _PORTS.extend(_free_ports(48))
    return _PORTS.pop()


def _session(sid: int) -> list[int]:
    """Every live process of session ``sid`` (a `ray start --block` and all it started)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat.rpartition(")")[2].split()
        if int(fields[3]) == sid and fields[0] != "Z":
            out.append(int(d.name))
    return out


class Node:
    """One Ray node: `ray start ... --block` in a session of its own, so its processes are
    known by pid (the session's members) and nothing else is touched."""

    def __init__(self, tmp: Path, name: str, head_port: int, head: bool) -> None:
        self.temp = tmp / name  # Ray's socket paths are short-limited: keep this short
        self.name = name
        ports = [_port() for _ in range(7)]
        worker = 20000 + 50 * (os.getpid() % 200) + (10 if head else 30)
        cmd = [RAY, "start", "--num-cpus", "1", "--temp-dir", str(self.temp), "--block",
               "--disable-usage-stats", "--object-store-memory", str(80 * 1024 ** 2),
               "--node-manager-port", str(ports[0]), "--object-manager-port", str(ports[1]),
               "--dashboard-agent-listen-port", str(ports[2]),
               "--dashboard-agent-grpc-port", str(ports[3]),
               "--runtime-env-agent-port", str(ports[4]), "--metrics-export-port", str(ports[5]),
               "--min-worker-port", str(worker), "--max-worker-port", str(worker + 15)]
        if head:
            cmd += ["--head", "--port", str(head_port), "--include-dashboard", "false",
                    "--dashboard-port", str(ports[6])]
        else:
            cmd += ["--address", f"127.0.0.1:{head_port}"]
        self.log = open(tmp / f"{name}.log", "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True,
                                     env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})

    def pids(self) -> list[int]:
        return _session(self.proc.pid)

    def kill(self) -> None:
        """SIGKILL every process of this node, by pid."""
        for _ in range(3):
            pids = self.pids()
            if not pids:
                break
            for pid in pids:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            time.sleep(0.5)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        self.log.close()


def _alive_nodes(head_port: int, nodes: list[Node], until: float) -> None:
    """Wait until the cluster lists ``nodes`` alive."""
    env = {**os.environ, "RAY_ADDRESS": f"127.0.0.1:{head_port}"}
    code = "import ray; ray.init(log_to_driver=False); print(sum(x['Alive'] for x in ray.nodes()))"
    n = len(nodes)
    while time.time() < until:
        for node in nodes:
            if node.proc.poll() is not None:
                node.log.flush()
                tail = (node.temp.parent / f"{node.name}.log").read_text()[-1500:]
                pytest.fail(f"`ray start` of node {node.name} exited: {tail}")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             env=env, timeout=max(5.0, until - time.time()))
        if out.returncode == 0 and out.stdout.strip().splitlines()[-1:] == [str(n)]:
            return
        time.sleep(1)
    pytest.fail(f"the Ray cluster never had {n} nodes alive")


def _rows(store: Path, sql: str) -> list[tuple]:
    try:
        con = sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute(sql).fetchall()
        finally:
            con.close()
    except sqlite3.Error:
        return []


def _mid_way(store: Path) -> list[tuple[int, int]]:
    """(run id, worker pid) of the running runs that have written a checkpoint in their run
    directory by now."""
    out = []
    runs_dir = store.with_name(store.name + ".runs")
    for (run_id,) in _rows(store, "SELECT id FROM runs WHERE status = 'running'"):
        for d in runs_dir.glob(f"{run_id:05d}-*"):
            if (d / "checkpoint" / "manifest.json").is_file() and (d / "worker.pid").is_file():
                try:
                    out.append((run_id, int((d / "worker.pid").read_text())))
                except ValueError:
                    pass
    return out


def _results(store: Path) -> dict:
    with Store.open(store) as st:
        return {(r.task, r.algo, r.seed): (r.status, r.metric, r.final_eval, r.steps,
                                           [(i.timesteps, i.return_sum, i.episodes)
                                            for i in st.iterations(r.id)])
                for r in st.runs()}


def _attempts(store: Path, run_id: int) -> list[dict]:
    runs_dir = store.with_name(store.name + ".runs")
    (d,) = runs_dir.glob(f"{run_id:05d}-*")
    return [json.loads(line) for line in (d / "attempts.jsonl").read_text().splitlines()]


def test_a_two_node_cluster_loses_a_node_then_its_head(tmp_path_factory):
    t_end = time.time() + DEADLINE_S
    base = Path(tmp_path_factory.mktemp("rc"))
    short = Path("/tmp") / f"plrc{os.getpid()}"  # Ray's unix socket paths must stay short
    short.mkdir()
    (base / "tiny.yaml").write_text(PROTOCOL)
    proto = load_protocol(str(base / "tiny.yaml"))
    plan, _ = runner.plan_runs(["CartPole-v1"], ["reinforce"], runner.parse_seeds(SEEDS), proto)
    with Store.create(base / "local.db") as st:  # the reference: the local backend
        assert runner.run_sweep(st, "tasks-tiny", plan, backend="local", workers=2).done == 4
    ref = _results(base / "local.db")

    store = base / "ray.db"
    head_port = _port()
    env = {**os.environ, "RAY_ADDRESS": f"127.0.0.1:{head_port}", "OMP_NUM_THREADS": "1",
           "RAY_USAGE_STATS_ENABLED": "0"}
    cmd = [sys.executable, "-m", "policylab", "bench", "--tasks", "CartPole-v1", "--algos",
           "reinforce", "--seeds", SEEDS, "--protocol", str(base / "tiny.yaml"), "--store",
           str(store), "--backend", "ray", "--ray-address", "auto", "--no-progress"]
    nodes: list[Node] = []
    drivers: list[subprocess.Popen] = []
    try:
        head = Node(short, "h1", head_port, head=True)
        nodes.append(head)
        second = Node(short, "n2", head_port, head=False)
        nodes.append(second)
        _alive_nodes(head_port, nodes, t_end)

        # 1. the second node dies while a run is mid-way on it
        driver = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=env)
        drivers.append(driver)
        lost = None
        while lost is None and time.time() < t_end and driver.poll() is None:
            on_second = set(second.pids())
            lost, pid = next(((r, p) for r, p in _mid_way(store) if p in on_second), (None, 0))
            time.sleep(0.1)
        assert lost is not None, "no run went mid-way on the second node"
        # the node is lost with everything on it, its run's worker first: a raylet killed alone
        # leaves the worker able to finish its run and hand the result to the driver directly
        # (seen on a loaded machine), and then nothing is retried
        os.kill(pid, signal.SIGKILL)
        second.kill()

        # 2. the head dies once the lost run is done again (retried) and others are under way
        def lost_run_redone() -> bool:
            return _rows(store, f"SELECT status FROM runs WHERE id = {lost}") == [("done",)]

        while not lost_run_redone() and time.time() < t_end and driver.poll() is None:
            time.sleep(0.1)
        assert lost_run_redone(), driver.communicate(timeout=30)
        attempts = _attempts(store, lost)
        assert len(attempts) >= 2 and attempts[-1]["resumed"], attempts
        assert attempts[-1]["node"] != attempts[0]["node"]
        while not _mid_way(store) and time.time() < t_end and driver.poll() is None:
            time.sleep(0.1)
        running = _mid_way(store)
        done_before = _rows(store, "SELECT COUNT(*) FROM runs WHERE status = 'done'")[0][0]
        head.kill()
        second.kill()
        out, err = driver.communicate(timeout=max(10.0, t_end - time.time()))
        # the driver notices within seconds, puts its runs back to pending and says so
        assert driver.returncode == 2 and "Traceback" not in err, err
        assert "error: lost the Ray cluster: its head at" in err, err
        assert _rows(store, "SELECT COUNT(*) FROM runs WHERE status = 'running'") == [(0,)]
        assert _rows(store, "SELECT * FROM driver") == []

        # 3. a new cluster; the restarted driver resumes from the store
        head_port = _port()
        env["RAY_ADDRESS"] = f"127.0.0.1:{head_port}"
        nodes.append(Node(short, "h3", head_port, head=True))
        nodes.append(Node(short, "n4", head_port, head=False))
        _alive_nodes(head_port, nodes[2:], t_end)
        again = subprocess.run(cmd, capture_output=True, text=True, env=env,
                               timeout=max(10.0, t_end - time.time()))
        assert again.returncode == 0, again.stderr
        assert f"({4 - done_before} finished now, {done_before} skipped)" in again.stdout
        for run_id, _ in running:  # cut off mid-way by the head's death: resumed
            assert _attempts(store, run_id)[-1]["resumed"], run_id
    finally:
        for d in drivers:
            if d.poll() is None:
                d.kill()
                d.wait()
        for n in nodes:
            n.kill()
        shutil.rmtree(short, ignore_errors=True)
    got = _results(store)
    assert got.keys() == ref.keys()
    for k in ref:
        assert got[k] == ref[k], k
