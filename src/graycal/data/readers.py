"""Pick the reader for a dataset path."""

from __future__ import annotations

from pathlib import Path

from graycal.data.recording import Recording
from graycal.errors import DatasetError


def read_dataset(path: str | Path, target_file: str | Path | None = None) -> Recording:
    """ASL/EuRoC folder (``mav0/``) or per-frame corner files (``imu0.csv`` + ``camN/<ts>.csv``)."""
    from graycal.data.asl_folder import read_asl_folder
    from graycal.data.corner_files import is_corner_folder, read_corner_folder

    p = Path(path)
    if not p.is_dir():
        raise DatasetError(p, "dataset folder not found")
    if (p / "mav0").is_dir():
        return read_asl_folder(p, target_file)
    if is_corner_folder(p):
        return read_corner_folder(p)
    raise DatasetError(p, "not a dataset folder: expected mav0/ (ASL/EuRoC) or imu0.csv with cam0/<ts>.csv corner files")
