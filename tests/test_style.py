"""The style configuration of pyproject.toml ([tool.ruff]) holds for the whole tree."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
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


def _mypy_errors() -> dict[str, int]:
    """mypy's error count per file of ``src/graycal`` ([tool.mypy] of pyproject.toml)."""
    with tempfile.TemporaryDirectory() as cache:
        r = subprocess.run(
            [sys.executable, "-m", "mypy", "--cache-dir", cache, "src/graycal"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
    ran = r.returncode in (0, 1) and ("Success:" in r.stdout or "Found " in r.stdout)
    assert ran, r.stdout[-2000:] + r.stderr[-2000:]
    counts: dict[str, int] = {}
    for line in r.stdout.splitlines():
        path, _, rest = line.partition(":")
        if path.startswith("src/") and " error: " in rest:
            counts[path] = counts.get(path, 0) + 1
    return counts


BASELINE = ROOT / "tests" / "data" / "mypy-baseline.txt"


def _baseline() -> dict[str, int]:
    out = {}
    for line in BASELINE.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            path, count = line.rsplit(" ", 1)
            out[path] = int(count)
    return out


def test_types_no_new_mypy_error():
    """The type checker beside ruff, as a ratchet: no file has more mypy errors than
    ``tests/data/mypy-baseline.txt`` records for it (new files none), so new code type-checks
    and the old errors can only go. Fix errors, then lower the file's line."""
    baseline = _baseline()
    worse = {p: (n, baseline.get(p, 0)) for p, n in _mypy_errors().items() if n > baseline.get(p, 0)}
    assert not worse, "mypy errors above the baseline (file: now, allowed): " + ", ".join(
        f"{p}: {n}, {b}" for p, (n, b) in sorted(worse.items())
    )


if __name__ == "__main__":  # python tests/test_style.py: lower the baseline to today's counts (never raise it)
    now, old = _mypy_errors(), _baseline()
    assert all(n <= old.get(p, 0) for p, n in now.items()), "new mypy errors: fix them instead"
    header = (
        "# mypy errors per file that predate the type checker (tests/test_style.py: a file may not go above its line)\n"
    )
    BASELINE.write_text(header + "".join(f"{p} {n}\n" for p, n in sorted(now.items())))
    print(f"{sum(now.values())} errors in {len(now)} files")
