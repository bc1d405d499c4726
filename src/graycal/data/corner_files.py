"""Per-frame corner files (the layout of ``shared/data/euroc-imu-april``):

```
DATASET/imu0.csv         #ts,wx,wy,wz,ax,ay,az          (int64 ns, rad/s, m/s^2)
DATASET/camN/<ts>.csv    ts,tag_rows,tag_cols,tag_size,tag_spacing,kp_x,kp_y,p_x,p_y,p_z,tag_id,corner_idx
DATASET/config.yaml      optional: calib_target, camN.resolution (yac's settings file)
```
A frame file with no rows (header only, or empty) is a frame without detections, kept as such.
Corner ids follow Kalibr's AprilGrid numbering ``4 * tag_id + corner_idx``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import yaml

from graycal.data.csv_table import check_imu_values, check_strictly_increasing, read_csv_columns
from graycal.data.recording import CameraStream, CornerObservations, ImuSamples, Recording, seconds_since
from graycal.errors import DatasetError
from graycal.models.target import AprilGrid

IMU_HEADER = ("ts", "wx", "wy", "wz", "ax", "ay", "az")
CORNER_HEADER = (
    "ts",
    "tag_rows",
    "tag_cols",
    "tag_size",
    "tag_spacing",
    "kp_x",
    "kp_y",
    "p_x",
    "p_y",
    "p_z",
    "tag_id",
    "corner_idx",
)


def is_corner_folder(path: Path) -> bool:
    return (path / "imu0.csv").is_file() and any(p.is_dir() and re.fullmatch(r"cam\d+", p.name) for p in path.iterdir())


def _read_frame(path: Path):
    if path.is_dir():
        raise DatasetError(path, "is a folder, expected a per-frame corner CSV file")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise DatasetError(path, "not a text file (expected a per-frame corner CSV)") from None
    except OSError as e:
        raise DatasetError(path, f"cannot read ({e.strerror})") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        return None
    if lines[0].lstrip("#").split(",")[0].strip() != "ts":
        raise DatasetError(path, f"unexpected header {lines[0]!r}, expected {','.join(CORNER_HEADER)!r}")
    if len(lines) == 1:
        return None
    return read_csv_columns(path, CORNER_HEADER, "iiifffffffii")


def _config_aprilgrid(path: Path, ct: dict) -> AprilGrid:
    """The AprilGrid of a yac-style ``calib_target`` block (tag_rows, tag_cols, tag_size, tag_spacing)."""
    from graycal.models.target import target_from_dict

    keys = ("tag_rows", "tag_cols", "tag_size", "tag_spacing")
    missing = [k for k in keys if k not in ct]
    if missing:
        raise DatasetError(path, f"calib_target is missing {', '.join(missing)}")
    d = {
        "target_type": "aprilgrid",
        "tagRows": ct["tag_rows"],
        "tagCols": ct["tag_cols"],
        "tagSize": ct["tag_size"],
        "tagSpacing": ct["tag_spacing"],
    }
    return target_from_dict(d, f"{path} (calib_target)")


def read_corner_folder(dataset: str | Path) -> Recording:
    root = Path(dataset)
    if not root.is_dir():
        raise DatasetError(root, "dataset folder not found")
    imu_csv = root / "imu0.csv"
    t_ns, *imu_cols = read_csv_columns(imu_csv, IMU_HEADER, "iffffff")
    if t_ns.size < 2:
        raise DatasetError(imu_csv, "needs at least 2 IMU samples")
    check_strictly_increasing(imu_csv, t_ns)
    gyro, accel = np.stack(imu_cols[:3], -1), np.stack(imu_cols[3:], -1)
    check_imu_values(imu_csv, t_ns, gyro, accel)
    t0 = int(t_ns[0])
    imu = ImuSamples(seconds_since(t_ns, t0), gyro, accel)
    config = {}
    if (root / "config.yaml").exists():
        try:
            config = yaml.safe_load((root / "config.yaml").read_text()) or {}
        except yaml.YAMLError as e:
            raise DatasetError(root / "config.yaml", f"not valid YAML ({str(e).splitlines()[0]})") from None
    target = None
    ct = config.get("calib_target") if isinstance(config, dict) else None
    if isinstance(ct, dict) and ct.get("target_type") == "aprilgrid":
        target = _config_aprilgrid(root / "config.yaml", ct)
    cameras = {}
    cam_dirs = sorted(
        (p for p in root.iterdir() if p.is_dir() and re.fullmatch(r"cam\d+", p.name)), key=lambda p: int(p.name[3:])
    )
    for d in cam_dirs:
        files = sorted(d.glob("*.csv"), key=lambda p: int(p.stem) if p.stem.isdigit() else -1)
        bad = [p for p in files if not p.stem.isdigit()]
        if bad:
            raise DatasetError(bad[0], "frame files must be named <timestamp_ns>.csv")
        stamps = np.array([int(p.stem) for p in files], dtype=np.int64)
        check_strictly_increasing(d, stamps, "frame timestamps")
        fi, cid, uv, pw = [], [], [], []
        for k, f in enumerate(files):
            cols = _read_frame(f)
            if cols is None:
                continue
            ts, _, _, _, _, kx, ky, px, py, pz, tag, corner = cols
            if np.any(ts != stamps[k]):
                raise DatasetError(f, "the ts column differs from the file name")
            fi.append(np.full(ts.size, k))
            cid.append(4 * tag + corner)
            uv.append(np.stack([kx, ky], -1))
            pw.append(np.stack([px, py, pz], -1))
        cat = lambda a, shape: np.concatenate(a) if a else np.zeros(shape)  # noqa: E731
        corners = CornerObservations.from_frame_index(
            stamps.size, cat(fi, (0,)).astype(int), cat(cid, (0,)).astype(int), cat(uv, (0, 2)), cat(pw, (0, 3))
        )
        res = None
        cfg = config.get(d.name) if isinstance(config, dict) else None
        if isinstance(cfg, dict) and "resolution" in cfg:
            res = _resolution(root / "config.yaml", d.name, cfg["resolution"])
        cameras[d.name] = CameraStream(d.name, seconds_since(stamps, t0), None, corners, res, None)
    if not cameras:
        raise DatasetError(root, "no camera folders (cam0, ...)")
    return Recording(t0, imu, cameras, target, str(root))


def _resolution(path: Path, camera: str, value) -> tuple[int, int]:
    """``[width, height]`` of ``camera`` in the corner files' ``config.yaml``: two positive whole
    numbers, else a DatasetError naming the file, the camera and the value."""
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer() and v > 0 for v in value
        )
    )
    if not ok:
        raise DatasetError(
            path, f"{camera}: resolution must be [width, height] in pixels (two positive integers), got {value!r}"
        )
    return int(value[0]), int(value[1])
