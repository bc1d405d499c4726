"""Shared fixtures. ``shared_data`` is the real data the tests use, carried in the repository
(``tests/data/``, see its README): the EuRoC corners are one compressed archive, unpacked once
per test session into a temporary folder, so the suite passes on a bare clone."""

from __future__ import annotations

import os
import shutil
import tarfile
import tempfile
from pathlib import Path

import pytest

# detections the tests cache go to a folder of the session (inherited by the CLI runs), not ~/.cache
os.environ.setdefault("GRAYCAL_CACHE_DIR", tempfile.mkdtemp(prefix="graycal-test-cache-"))

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "data"


@pytest.fixture(scope="session")
def shared_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("real-data")
    with tarfile.open(FIXTURES / "euroc-imu-april.tar.xz") as tar:
        tar.extractall(root, filter="data")
    shutil.copytree(FIXTURES / "opencv-chessboard", root / "opencv-chessboard")
    return root
