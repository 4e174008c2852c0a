"""`policylab train` on pixels: an Atari preset and a MinAtar id, progress CSV and evaluation."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

pytest.importorskip("ale_py")
pytest.importorskip("minatar")


def _train(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "policylab", "train", *args],
                          capture_output=True, text=True, timeout=300)


def test_train_dqn_pong_with_zoo_preset(tmp_path):
    out = _train("dqn", "ALE/Pong-v5", "--preset", "zoo-atari-dqn", "--total-timesteps", "200",
                 "--run-dir", str(tmp_path / "r"), "--eval-episodes", "1")
    assert out.returncode == 0, out.stderr
    rows = list(csv.DictReader(open(tmp_path / "r" / "progress.csv")))
    assert rows and int(rows[-1]["timesteps"]) == 200
    assert "return -21" in out.stdout or "-21.00" in out.stdout or "return" in out.stdout
    assert (tmp_path / "r" / "replay").is_dir()  # the frame replay's checkpoint chunks


def test_train_ppo_minatar_and_bad_rom(tmp_path):
    out = _train("ppo", "MinAtar/Breakout-v1", "--total-timesteps", "512", "--run-dir",
                 str(tmp_path / "m"), "--eval-episodes", "2")
    assert out.returncode == 0, out.stderr
    bad = _train("ppo", "ALE/Breakoutt-v5", "--total-timesteps", "10")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "no Atari game 'ALE/Breakoutt-v5'" in bad.stderr and "ALE/Breakout-v5" in bad.stderr
