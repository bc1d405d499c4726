"""The folder Kalibr's ``kalibr_bagcreater --folder`` turns into a bag, read as it is:

    FOLDER/imu0.csv          timestamp [ns], omega_x, omega_y, omega_z [rad/s],
                             alpha_x, alpha_y, alpha_z [m/s^2]; one header line (Kalibr skips it)
    FOLDER/cam0/<ns>.png     one image per frame, named by its timestamp (.png, .jpg or .jpeg)
    FOLDER/cam1/...

The target is ``--target`` or ``FOLDER/target.yaml``; the resolution comes from the first image
(``readers.with_image_resolution``); the corners are detected like any other images.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from graycal.data.csv_table import check_imu_values, check_strictly_increasing
from graycal.data.images import ImageFiles
from graycal.data.recording import CameraStream, ImuSamples, Recording, seconds_since
from graycal.data.target_yaml import read_target_yaml
from graycal.errors import DatasetError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _frames(cam_dir: Path) -> list[Path]:
    return sorted(
        (p for p in cam_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.stem.isdigit()),
        key=lambda p: int(p.stem),
    )


def _camera_dirs(root: Path) -> list[Path]:
    dirs = [p for p in root.iterdir() if p.is_dir() and re.fullmatch(r"cam\d+", p.name)]
    return sorted(dirs, key=lambda p: int(p.name[3:]))


def is_kalibr_folder(root: Path) -> bool:
    """``imu0.csv`` beside ``camN/`` folders holding images named by their timestamps."""
    return (root / "imu0.csv").is_file() and any(_frames(d) for d in _camera_dirs(root))


def read_imu0_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t_ns``, gyro, accel of a bag-creator ``imu0.csv`` (its header line skipped, as Kalibr
    does), checked: 7 numeric columns, increasing stamps, plausible values."""
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(path, f"cannot read ({getattr(e, 'strerror', None) or e})") from None
    rows = lines[1:] if lines and not lines[0].split(",")[0].strip().isdigit() else lines
    if len(rows) < 2:
        raise DatasetError(path, f"needs at least 2 IMU samples, has {len(rows)}")
    t_ns = np.empty(len(rows), dtype=np.int64)
    vals = np.empty((len(rows), 6))
    for n, ln in enumerate(rows):
        f = [x.strip() for x in ln.split(",")]
        if len(f) != 7:
            raise DatasetError(path, f"line {n + 1 + (len(lines) - len(rows))}: expected 7 fields, got {len(f)}")
        try:
            t_ns[n], vals[n] = int(f[0]), [float(x) for x in f[1:]]
        except ValueError:
            raise DatasetError(
                path, f"line {n + 1 + (len(lines) - len(rows))}: not a number in {ln.strip()!r}"
            ) from None
    if not np.all(np.isfinite(vals)):
        raise DatasetError(path, "NaN or infinite IMU value")
    check_strictly_increasing(path, t_ns)
    check_imu_values(path, t_ns, vals[:, :3], vals[:, 3:])
    return t_ns, vals[:, :3], vals[:, 3:]


def read_kalibr_folder(root: str | Path, target_file: str | Path | None = None) -> Recording:
    root = Path(root)
    t_ns, gyro, accel = read_imu0_csv(root / "imu0.csv")
    t0 = int(t_ns[0])
    imu = ImuSamples(seconds_since(t_ns, t0), gyro, accel)
    cameras = {}
    for d in _camera_dirs(root):
        files = _frames(d)
        if not files:
            continue
        stamps = np.array([int(p.stem) for p in files], dtype=np.int64)
        check_strictly_increasing(d, stamps, "frame timestamps (file names)")
        t_s = seconds_since(stamps, t0)
        if t_s[-1] < imu.t_s[0] - 1.0 or t_s[0] > imu.t_s[-1] + 1.0:
            raise DatasetError(d, "frame times (file names, ns) do not overlap imu0.csv's time range")
        cameras[d.name] = CameraStream(d.name, t_s, ImageFiles([str(p) for p in files]), None, None, None, str(d))
    tfile = Path(target_file) if target_file is not None else root / "target.yaml"
    target = read_target_yaml(tfile) if target_file is not None or tfile.exists() else None
    return Recording(t0_ns=t0, imu=imu, cameras=cameras, target=target, source=str(root))
