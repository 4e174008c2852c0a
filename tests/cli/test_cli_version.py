"""The version is written in one place (policylab/__init__.py); pyproject reads it from there and
`policylab --version` prints it."""

from __future__ import annotations

from pathlib import Path

import pytest

import policylab
from policylab.cli import main

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11


def test_version_flag_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"policylab {policylab.__version__}"


def test_pyproject_reads_the_version_from_the_package():
    meta = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
    assert "version" not in meta["project"] and "version" in meta["project"]["dynamic"]
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "policylab.__version__"}
