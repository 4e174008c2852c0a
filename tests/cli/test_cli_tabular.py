"""``policylab plan`` and ``policylab tabular`` by subprocess: files, messages, exit codes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "policylab", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def assert_clean_error(proc: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for fragment in fragments:
        assert fragment in lines[0]


def test_plan_builtin_maze_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "pictures" / "maze.png"
    proc = run("plan", "maze", "--gamma", "0.95", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "value-iteration: 12 iterations" in proc.stdout and " ms" in proc.stdout
    assert "→" in proc.stdout and "↓" in proc.stdout and "█" in proc.stdout
    assert "V(start) = -8.6240" in proc.stdout                 # −Σ_{t<11} 0.95^t
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_plan_map_file_with_policy_iteration(tmp_path: Path) -> None:
    path = tmp_path / "corridor.txt"
    path.write_text("S~.G\n#..#\n")
    proc = run("plan", str(path), "--algo", "policy-iteration", "--slip", "0.1")
    assert proc.returncode == 0, proc.stderr
    assert "policy-iteration:" in proc.stdout and "evaluations" in proc.stdout


@pytest.mark.parametrize("args, fragments", [
    (["plan", "no_such_map.txt"], ["'no_such_map.txt' is neither a builtin map", "maze"]),
    (["plan", "maze", "--gamma", "1.5"], ["gamma=1.5 is outside [0, 1]"]),
    (["plan", "maze", "--slip", "-0.2"], ["slip=-0.2 is outside [0, 1]"]),
    (["tabular", "q-learning", "--env", "CartPole-v1", "--episodes", "1"],
     ["needs Discrete observation and action spaces", "CartPole-v1"]),
    (["tabular", "sarsa", "--env", "NoSuchEnv-v9", "--episodes", "1"],
     ["cannot make Gymnasium env 'NoSuchEnv-v9'"]),
])
def test_bad_input_is_one_sentence_on_stderr(args: list[str], fragments: list[str]) -> None:
    assert_clean_error(run(*args), *fragments)


def test_bad_map_character_is_located(tmp_path: Path) -> None:
    path = tmp_path / "bad.txt"
    path.write_text("S..\n.?G\n")
    assert_clean_error(run("plan", str(path)), "unknown map character '?' at row 1, column 1")


def test_tabular_q_learning_on_frozenlake_prints_learned_and_optimal() -> None:
    proc = run("tabular", "q-learning", "--env", "FrozenLake-v1", "--episodes", "300",
               "--seed", "0", "--gamma", "0.95")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "q-learning on FrozenLake-v1: 300 episodes, seed 0" in out
    assert "greedy policy value from ρ0: learned" in out and "optimal" in out
    assert "V_learned" in out and "V*" in out and len(out.splitlines()) > 16


def test_tabular_expected_sarsa_on_a_builtin_map() -> None:
    proc = run("tabular", "expected-sarsa", "--env", "cliff", "--episodes", "200", "--gamma", "1")
    assert proc.returncode == 0, proc.stderr
    assert "optimal (value iteration):" in proc.stdout
    assert proc.stdout.rstrip().splitlines()[-1].split()[0] == "-13.0↑"   # V*(S), go north
