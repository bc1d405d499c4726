"""The ASL/EuRoC dataset folder of docs/conventions.md: reader and writer.

```
DATASET/
  target.yaml               Kalibr target file (optional for corners-only recordings)
  mav0/imu0/data.csv        #timestamp [ns],w_RS_S_x [rad s^-1],...,a_RS_S_z [m s^-2]
  mav0/camN/data.csv        #timestamp [ns],filename      (images under mav0/camN/data/)
  mav0/camN/corners.csv     timestamp_ns,corner_id,u_px,v_px,x_m,y_m,z_m   (optional)
  mav0/camN/sensor.yaml     resolution, camera_model      (optional)
  truth.json                simulator only
```
When ``corners.csv`` is present the images named in ``data.csv`` may be absent.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import yaml

from graycal.data.calibration_json import write_calibration
from graycal.data.csv_table import (
    atomic_output_dir,
    check_imu_values,
    check_strictly_increasing,
    read_csv_columns,
    write_csv,
)
from graycal.data.images import ImageFiles
from graycal.data.kalibr_yaml import model_from_kalibr
from graycal.data.recording import CameraStream, CornerObservations, ImuSamples, Recording, seconds_since
from graycal.data.target_yaml import read_target_yaml, write_target_yaml
from graycal.errors import DatasetError
from graycal.models.params import Calibration

IMU_HEADER = (
    "timestamp [ns]",
    "w_RS_S_x [rad s^-1]",
    "w_RS_S_y [rad s^-1]",
    "w_RS_S_z [rad s^-1]",
    "a_RS_S_x [m s^-2]",
    "a_RS_S_y [m s^-2]",
    "a_RS_S_z [m s^-2]",
)
CAM_HEADER = ("timestamp [ns]", "filename")
CORNERS_HEADER = ("timestamp_ns", "corner_id", "u_px", "v_px", "x_m", "y_m", "z_m")


def read_imu_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t_ns, gyro_rad_s (N,3), accel_m_s2 (N,3)`` from an EuRoC IMU CSV, checked."""
    cols = read_csv_columns(path, IMU_HEADER, "iffffff")
    t_ns = cols[0]
    if t_ns.size < 2:
        raise DatasetError(path, f"needs at least 2 IMU samples, has {t_ns.size}")
    check_strictly_increasing(path, t_ns)
    gyro, accel = np.stack(cols[1:4], -1), np.stack(cols[4:7], -1)
    check_imu_values(path, t_ns, gyro, accel)
    return t_ns, gyro, accel


def _read_sensor_yaml(path: Path) -> tuple[tuple[int, int] | None, str | None]:
    if not path.exists():
        return None, None
    try:
        d = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise DatasetError(path, f"not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise DatasetError(path, "must be a YAML mapping")
    res = d.get("resolution")
    if res is not None:
        if not (isinstance(res, list) and len(res) == 2 and all(isinstance(x, int) and x > 0 for x in res)):
            raise DatasetError(path, f"resolution must be [width, height] in pixels, got {res!r}")
        res = (res[0], res[1])
    model = d.get("camera_model")
    if model is not None:
        model = model_from_kalibr(model, d.get("distortion_model")) or model
        from graycal.models.camera import CAMERA_MODELS

        if model not in CAMERA_MODELS:
            raise DatasetError(
                path,
                f"camera_model {model!r} is not one graycal knows ({', '.join(CAMERA_MODELS)}); "
                "fix it or remove the key",
            )
    return res, model


def read_corners_csv(corners_csv: Path, t_ns: np.ndarray, frames_name: str = "data.csv") -> CornerObservations:
    """Corners of ``corners.csv`` assigned to the frames stamped ``t_ns`` (exact stamps)."""
    c_ts, cid, u, v, x, y, z = read_csv_columns(corners_csv, CORNERS_HEADER, "iifffff")
    if c_ts.size and t_ns.size == 0:
        raise DatasetError(corners_csv, f"has corners but {frames_name} lists no frames")
    k_clip = np.minimum(np.searchsorted(t_ns, c_ts), max(t_ns.size - 1, 0))
    unknown = t_ns[k_clip] != c_ts if c_ts.size else np.zeros(0, bool)
    if np.any(unknown):
        i = int(np.flatnonzero(unknown)[0])
        raise DatasetError(corners_csv, f"line {i + 2}: timestamp {c_ts[i]} is not a frame in {frames_name}")
    corners = CornerObservations.from_frame_index(t_ns.size, k_clip, cid, np.stack([u, v], -1), np.stack([x, y, z], -1))
    key = corners.frame_index() * (int(cid.max()) + 1 if cid.size else 1) + corners.corner_id
    if np.unique(key).size != key.size:
        raise DatasetError(corners_csv, "a corner id appears twice in one frame")
    return corners


def write_corners_csv(path: Path, t_ns: np.ndarray, c: CornerObservations) -> None:
    """``corners.csv`` for frames stamped ``t_ns`` (int64 ns)."""
    stamps = t_ns[c.frame_index()]
    write_csv(
        path,
        ",".join(CORNERS_HEADER),
        (
            [int(t), int(i), *map(float, uv), *map(float, p)]
            for t, i, uv, p in zip(stamps, c.corner_id, c.uv_px, c.p_W_m)
        ),
    )


def _read_camera(cam_dir: Path, t0_ns: int) -> CameraStream:
    data_csv = cam_dir / "data.csv"
    t_ns, files = read_csv_columns(data_csv, CAM_HEADER, "is")
    check_strictly_increasing(data_csv, t_ns, "frame timestamps")
    corners = None
    corners_csv = cam_dir / "corners.csv"
    if corners_csv.exists():
        corners = read_corners_csv(corners_csv, t_ns, data_csv.name)
    else:
        present = [(cam_dir / "data" / f).exists() for f in files]
        if files and not any(present):
            raise DatasetError(cam_dir, "no corners.csv and none of the images named in data.csv exist")
    resolution, model = _read_sensor_yaml(cam_dir / "sensor.yaml")
    return CameraStream(
        name=cam_dir.name,
        t_s=seconds_since(t_ns, t0_ns),
        images=ImageFiles([str(cam_dir / "data" / f) for f in files]),
        corners=corners,
        resolution=resolution,
        camera_model=model,
        folder=str(cam_dir),
    )


def read_asl_folder(dataset: str | Path, target_file: str | Path | None = None, require_imu: bool = True) -> Recording:
    """Read a dataset folder into a :class:`Recording` (DatasetError on any problem). With
    ``require_imu=False`` (a cameras-only calibration) a folder without ``mav0/imu0`` is read
    with no IMU samples, its time origin the first camera frame."""
    root = Path(dataset)
    if not root.is_dir():
        raise DatasetError(root, "dataset folder not found")
    mav0 = root / "mav0"
    if not mav0.is_dir():
        raise DatasetError(root, "not an ASL/EuRoC dataset folder (no mav0/ inside)")
    imu_csv = mav0 / "imu0" / "data.csv"
    has_imu = require_imu or imu_csv.exists()
    if has_imu:
        t_ns, gyro, accel = read_imu_csv(imu_csv)
        t0 = int(t_ns[0])
        imu = ImuSamples(seconds_since(t_ns, t0), gyro, accel)
    else:
        t0 = _first_frame_ns(mav0)
        imu = ImuSamples(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    cam_dirs = sorted(
        (p for p in mav0.iterdir() if p.is_dir() and re.fullmatch(r"cam\d+", p.name)), key=lambda p: int(p.name[3:])
    )
    if not cam_dirs:
        raise DatasetError(mav0, "no camera folders (mav0/cam0, ...)")
    cameras = {}
    for d in cam_dirs:
        cam = _read_camera(d, t0)
        if has_imu and cam.n_frames and (cam.t_s[-1] < imu.t_s[0] - 1.0 or cam.t_s[0] > imu.t_s[-1] + 1.0):
            raise DatasetError(d / "data.csv", "frame times do not overlap the IMU's time range")
        cameras[d.name] = cam
    target = None
    tfile = Path(target_file) if target_file is not None else root / "target.yaml"
    if target_file is not None or tfile.exists():
        target = read_target_yaml(tfile)
    return Recording(t0_ns=t0, imu=imu, cameras=cameras, target=target, source=str(root))


def _first_frame_ns(mav0: Path) -> int:
    """The earliest frame stamp of any ``camN/data.csv`` (the time origin without an IMU)."""
    stamps = []
    for d in mav0.iterdir():
        if d.is_dir() and re.fullmatch(r"cam\d+", d.name) and (d / "data.csv").exists():
            t_ns, _ = read_csv_columns(d / "data.csv", CAM_HEADER, "is")
            stamps += [int(t_ns[0])] if t_ns.size else []
    if not stamps:
        raise DatasetError(mav0, "no camera folder with frames (mav0/cam0/data.csv, ...)")
    return min(stamps)


def write_asl_folder(
    rec: Recording, out_dir: str | Path, truth: Calibration | None = None, overwrite: bool = False, progress=None
) -> Path:
    """Write ``rec`` (and ``truth.json``) atomically as a dataset folder; returns the folder."""
    with atomic_output_dir(out_dir, overwrite) as tmp:
        imu_dir = tmp / "mav0" / "imu0"
        imu_dir.mkdir(parents=True)
        t_imu = rec.to_ns(rec.imu.t_s)
        write_csv(
            imu_dir / "data.csv",
            "#" + ",".join(IMU_HEADER),
            (
                [int(t), *map(float, g), *map(float, a)]
                for t, g, a in zip(t_imu, rec.imu.gyro_rad_s, rec.imu.accel_m_s2)
            ),
        )
        (imu_dir / "sensor.yaml").write_text(
            yaml.safe_dump({"sensor_type": "imu", "rate_hz": round(rec.imu.rate_hz, 6)})
        )
        for name, cam in rec.cameras.items():
            cdir = tmp / "mav0" / name
            (cdir / "data").mkdir(parents=True)
            t_cam = rec.to_ns(cam.t_s)
            names = (
                [Path(cam.images.name(k)).name for k in range(cam.n_frames)]
                if isinstance(cam.images, ImageFiles)
                else [f"{t}.png" for t in t_cam]
            )
            write_csv(cdir / "data.csv", "#" + ",".join(CAM_HEADER), ([int(t), f] for t, f in zip(t_cam, names)))
            if cam.images is not None and not isinstance(cam.images, ImageFiles):
                for k, f in enumerate(names):
                    if progress:
                        progress(k, cam.n_frames)
                    if not cv2.imwrite(str(cdir / "data" / f), cam.images.read(k)):
                        raise DatasetError(cdir / "data" / f, "cannot write the image")
            if cam.corners is not None:
                write_corners_csv(cdir / "corners.csv", t_cam, cam.corners)
            sensor = {"sensor_type": "camera"}
            if cam.n_frames > 1:
                sensor["rate_hz"] = round(float(1.0 / np.median(np.diff(cam.t_s))), 6)
            if cam.resolution is not None:
                sensor["resolution"] = list(cam.resolution)
            if cam.camera_model is not None:
                sensor["camera_model"] = cam.camera_model
            (cdir / "sensor.yaml").write_text(yaml.safe_dump(sensor, sort_keys=False))
        if rec.target is not None:
            write_target_yaml(tmp / "target.yaml", rec.target)
        if truth is not None:
            write_calibration(tmp / "truth.json", truth)
    return Path(out_dir)
