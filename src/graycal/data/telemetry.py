"""The IMU that action cameras and phones record inside their video files, read with
``telemetry-parser`` (the reader gyroflow uses: GoPro GPMF, Insta360, DJI, Sony, Blackmagic,
phone apps' own tracks).

``Parser(video).normalized_imu()`` gives, per sample, ``timestamp_ms`` from the start of the
video, ``gyro`` [deg/s] and ``accl`` [m/s²] in the parser's normalised axes (the camera's own
IMU orientation applied; the calibration's ``R_C_I`` takes whatever rotation is left). The
two sensors may run at different rates (a GoPro's accelerometer at half its gyro's): the
samples are the gyro's, inside the accelerometer's time range, with the accelerometer
interpolated linearly onto them; repeated stamps keep their first sample. The clock is the video's, so the frames' container times and these stamps share
it; the time delay between them is estimated as for any recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graycal.data.csv_table import check_imu_values
from graycal.errors import DatasetError

MIN_SAMPLES = 100


def read_embedded_imu(video: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``t_ns`` (from the video's start), gyro [rad/s] and accelerometer [m/s²] of the IMU
    track inside ``video``; a video without one is a :class:`DatasetError` naming it."""
    video = Path(video)
    try:
        import telemetry_parser
    except ImportError:  # pragma: no cover - a dependency of the package
        raise DatasetError(video, "reading a video's own IMU needs telemetry-parser (pip install telemetry-parser)")
    try:
        samples = telemetry_parser.Parser(str(video)).normalized_imu() or []
    except Exception:  # noqa: BLE001 - the parser raises plain exceptions for files it does not know
        samples = []

    def series(key: str) -> tuple[np.ndarray, np.ndarray]:
        rows = [(s["timestamp_ms"], s[key]) for s in samples if s.get(key) is not None]
        t = np.array([r[0] for r in rows], dtype=float) * 1e-3
        v = np.array([r[1] for r in rows], dtype=float).reshape(-1, 3)
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        first = np.r_[True, np.diff(t) > 0] if t.size else np.zeros(0, bool)
        return t[first], v[first]

    t_g, gyro_dps = series("gyro")
    t_a, accel_all = series("accl")
    inside = (t_g >= t_a[0]) & (t_g <= t_a[-1]) if t_a.size else np.zeros(t_g.size, bool)
    if int(np.sum(inside)) < MIN_SAMPLES:
        raise DatasetError(
            video,
            f"no IMU telemetry inside the video ({int(np.sum(inside))} samples that telemetry-parser reads): "
            "pass the IMU log with --imu FILE (gyroflow GCSV or t,gx,gy,gz,ax,ay,az CSV)",
        )
    t_s = t_g[inside]
    gyro = np.deg2rad(gyro_dps[inside])
    accel = np.stack([np.interp(t_s, t_a, accel_all[:, i]) for i in range(3)], axis=-1)
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(accel))):
        raise DatasetError(video, "the video's IMU track has NaN or infinite values")
    check_imu_values(video, t_ns, gyro, accel)
    return t_ns, gyro, accel
