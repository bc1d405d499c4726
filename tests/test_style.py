"""The style configuration of pyproject.toml ([tool.ruff]) holds for the whole tree."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("ruff")
    cmd = [exe] if exe else [sys.executable, "-m", "ruff"]
    return subprocess.run([*cmd, *args], cwd=ROOT, capture_output=True, text=True)


@pytest.mark.parametrize(
    "args",
    [("check", "src", "tests", "benchmarks", "docs"), ("format", "--check", "src", "tests", "benchmarks", "docs")],
)
def test_ruff(args):
    r = _ruff(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-1000:]
