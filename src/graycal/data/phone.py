"""A phone or action-camera recording: one video file plus an IMU log, or the IMU track
inside the video itself (``data.telemetry``: GoPro, Insta360, DJI, Sony, ... via
telemetry-parser) when no log is given.

- **Frames**: decoded with OpenCV (FFmpeg inside the wheel). Frame times come from the
  container (``CAP_PROP_POS_MSEC`` of each frame) or from a frame-timestamp CSV
  (``timestamp_ns`` per line in frame order, optional header). Stamps are taken to refer to the
  first image row (docs/conventions.md); a stamp at the middle or last row shifts the estimated time
  delay by ``rows/2`` or ``rows`` times the line delay, which the calibration then absorbs.
- **IMU**: gyroflow's GCSV (``GYROFLOW IMU LOG``, ``key,value`` header lines with ``tscale``
  [s per tick], ``gscale`` [rad/s per unit], ``ascale`` [g per unit], then ``t,gx,gy,gz,ax,ay,az``)
  or a plain CSV ``t,gx,gy,gz,ax,ay,az`` in the units stated by the caller. The axes are the
  sensor's own (GCSV's ``orientation`` remap is not applied: the calibration's ``R_C_I`` absorbs
  any axis order, and the IMU frame stays the sensor's).

Both clocks must be the same (as in gyroflow logs, which start with the video); the time delay
between them is estimated.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from graycal.data.csv_table import check_imu_values
from graycal.data.images import ImageSource, to_gray8
from graycal.data.recording import CameraStream, ImuSamples, Recording, seconds_since
from graycal.data.target_yaml import read_target_yaml
from graycal.errors import DatasetError

G = 9.80665
TIME_UNITS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0}
GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0}
ACCEL_UNITS = {"m/s2": 1.0, "g": G}


class VideoImages(ImageSource):
    """Frames of a video file, decoded in order (seeks only when read out of order)."""

    def __init__(self, path: Path, n_frames: int):
        self.path, self.n = Path(path), int(n_frames)
        self._cap, self._next = None, 0

    def __len__(self) -> int:
        return self.n

    def __getstate__(self):
        return {"path": self.path, "n": self.n}

    def __setstate__(self, d):
        self.__init__(d["path"], d["n"])

    def read(self, k: int) -> np.ndarray:
        if self._cap is None or k != self._next:
            self._cap = cv2.VideoCapture(str(self.path))
            if k:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, k)
            self._next = k
        ok, frame = self._cap.read()
        if not ok:
            raise DatasetError(self.path, f"cannot decode frame {k} (truncated video?)")
        self._next += 1
        return to_gray8(frame, f"{self.path}[{k}]")

    def name(self, k: int) -> str:
        return f"{self.path}[{k}]"

    def fingerprint(self) -> str:
        st = self.path.stat()
        return hashlib.sha1(f"{self.path.name}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()


def video_frame_times_ns(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """Container time of every frame (ns) and the resolution, from one pass of ``grab``."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DatasetError(path, "cannot open the video (unknown format or damaged file)")
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
    times = []
    while cap.grab():
        ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        times.append(ms if ms > 0 or not times else (len(times) / fps * 1e3 if fps > 0 else np.nan))
    if not times:
        raise DatasetError(path, "the video has no frames")
    t = np.asarray(times, float)
    if not np.all(np.isfinite(t)) and fps > 0:
        t = np.arange(t.size) / fps * 1e3
    return np.round(t * 1e6).astype(np.int64), size


def _numeric_rows(path: Path, lines: list[str], first_line_no: int, ncols: int) -> np.ndarray:
    rows = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        parts = line.replace(";", ",").split(",")
        if len(parts) < ncols:
            raise DatasetError(path, f"line {first_line_no + i}: expected {ncols} values, got {len(parts)}")
        try:
            rows.append([float(x) for x in parts[:ncols]])
        except ValueError:
            raise DatasetError(path, f"line {first_line_no + i}: not a number in {line.strip()!r}") from None
    a = np.asarray(rows, float).reshape(-1, ncols)
    if not np.all(np.isfinite(a)):
        i = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise DatasetError(path, f"data row {i + 1}: NaN or infinite value")
    return a


def read_imu_log(
    path: str | Path, time_unit: str = "s", gyro_unit: str = "rad/s", accel_unit: str = "m/s2"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t_ns, gyro_rad_s, accel_m_s2`` from a GCSV or a plain ``t,gx,gy,gz,ax,ay,az`` CSV."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise DatasetError(path, "IMU file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(path, f"cannot read the IMU file ({e})") from None
    if not lines:
        raise DatasetError(path, "empty IMU file")
    if lines[0].strip().upper().startswith("GYROFLOW IMU LOG"):
        meta, i = {}, 1
        while i < len(lines) and not lines[i].lower().startswith("t,"):
            k, _, v = lines[i].partition(",")
            meta[k.strip()] = v.strip()
            i += 1
        if i == len(lines):
            raise DatasetError(path, "GCSV has no 't,gx,gy,gz,...' column header")
        try:
            tscale, gscale, ascale = (
                float(meta.get(k, d)) for k, d in (("tscale", 1.0), ("gscale", 1.0), ("ascale", 1.0))
            )
        except ValueError:
            raise DatasetError(path, "tscale, gscale and ascale must be numbers") from None
        a = _numeric_rows(path, lines[i + 1 :], i + 2, 7)
        t_ns = np.round(a[:, 0] * tscale * 1e9).astype(np.int64)
        gyro, accel = a[:, 1:4] * gscale, a[:, 4:7] * ascale * G
    else:
        for name, val, table in (
            ("time unit", time_unit, TIME_UNITS),
            ("gyro unit", gyro_unit, GYRO_UNITS),
            ("accel unit", accel_unit, ACCEL_UNITS),
        ):
            if val not in table:
                raise DatasetError(path, f"{name} must be one of {', '.join(table)}, got {val!r}")
        has_header = not lines[0].strip()[:1].lstrip("-").replace(".", "").isdigit()
        a = _numeric_rows(path, lines[1:] if has_header else lines, 2 if has_header else 1, 7)
        t_ns = np.round(a[:, 0] * TIME_UNITS[time_unit]).astype(np.int64)
        gyro, accel = a[:, 1:4] * GYRO_UNITS[gyro_unit], a[:, 4:7] * ACCEL_UNITS[accel_unit]
    if t_ns.size < 2:
        raise DatasetError(path, f"needs at least 2 IMU samples, has {t_ns.size}")
    d = np.diff(t_ns)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0])
        raise DatasetError(
            path, f"timestamps not strictly increasing at sample {i + 2} ({'duplicate' if d[i] == 0 else 'going back'})"
        )
    return t_ns, gyro, accel


def read_frame_times(path: Path, n_frames: int) -> np.ndarray:
    try:
        lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip()]
    except FileNotFoundError:
        raise DatasetError(path, "frame-timestamp file not found") from None
    if lines and not lines[0].strip()[:1].isdigit():
        lines = lines[1:]
    t = _numeric_rows(Path(path), [ln.split(",")[-1] for ln in lines], 2, 1)[:, 0].astype(np.int64)
    if t.size != n_frames:
        raise DatasetError(path, f"has {t.size} frame times but the video has {n_frames} frames")
    if np.any(np.diff(t) <= 0):
        raise DatasetError(path, "frame times not strictly increasing")
    return t


def read_phone_recording(
    video: str | Path,
    imu_file: str | Path | None,
    target_file: str | Path | None = None,
    frame_times: str | Path | None = None,
    time_unit: str = "s",
    gyro_unit: str = "rad/s",
    accel_unit: str = "m/s2",
) -> Recording:
    video = Path(video)
    if not video.is_file():
        raise DatasetError(video, "video file not found")
    t_ns_video, size = video_frame_times_ns(video)
    t_frames = read_frame_times(Path(frame_times), t_ns_video.size) if frame_times is not None else t_ns_video
    if imu_file is None:  # the camera's own IMU track inside the file
        from graycal.data.telemetry import read_embedded_imu

        imu_source = video
        t_imu, gyro, accel = read_embedded_imu(video)
    else:
        imu_source = imu_file
        t_imu, gyro, accel = read_imu_log(imu_file, time_unit, gyro_unit, accel_unit)
        check_imu_values(imu_file, t_imu, gyro, accel)
    if t_frames[-1] < t_imu[0] or t_frames[0] > t_imu[-1]:
        raise DatasetError(imu_source, "IMU and video time ranges do not overlap (same clock expected)")
    t0 = int(t_imu[0])
    imu = ImuSamples(seconds_since(t_imu, t0), gyro, accel)
    cam = CameraStream("cam0", seconds_since(t_frames, t0), VideoImages(video, t_frames.size), None, size)
    tfile = Path(target_file) if target_file is not None else video.parent / "target.yaml"
    target = read_target_yaml(tfile) if (target_file is not None or tfile.exists()) else None
    return Recording(t0, imu, {"cam0": cam}, target, str(video))
