"""Estimate-minus-truth per scalar parameter, in display units, with the reported 1-sigma."""

from __future__ import annotations

import numpy as np

from graycal.geometry import so3

RAD_TO_DEG = 180.0 / np.pi


def calibration_errors(cal, truth, camera: str = "cam0") -> dict[str, tuple[float, float, float]]:
    """``name -> (truth, estimate, sigma)``; rotation as the components of the error vector
    ``Log(R_true^T R_est)`` [deg] (truth 0), sigma NaN where a parameter was held fixed."""
    c, t = cal.cameras[camera], truth.cameras[camera]
    s = cal.camera_std.get(camera)
    out: dict[str, tuple[float, float, float]] = {}

    def put(name, tr, est, sd, scale=1.0):
        tr, est = np.atleast_1d(tr), np.atleast_1d(est)
        sd = np.full(est.shape, np.nan) if sd is None else np.atleast_1d(np.asarray(sd, float))
        for i in range(est.size):
            suffix = f"[{i}]" if est.size > 1 else ""
            out[name + suffix] = (float(tr[i]) * scale, float(est[i]) * scale, float(sd[i]) * scale)

    rot_err = so3.log(t.R_C_I.T @ c.R_C_I)
    put("rotation_deg", np.zeros(3), rot_err, None if s is None else s.rotation_rad, RAD_TO_DEG)
    put("translation_mm", t.t_C_I, c.t_C_I, None if s is None else s.translation_m, 1e3)
    put("timeshift_ms", t.timeshift_cam_imu_s, c.timeshift_cam_imu_s, None if s is None else s.timeshift_cam_imu_s, 1e3)
    put("intrinsics_px", t.intrinsics, c.intrinsics, None if s is None else s.intrinsics)
    put("distortion", t.distortion, c.distortion, None if s is None else s.distortion)
    put("line_delay_us", t.line_delay_s, c.line_delay_s, None if s is None else s.line_delay_s, 1e6)
    for sensor, short in (("gyroscope", "gyro"), ("accelerometer", "accel")):
        for part in ("scale", "misalignment", "bias"):
            sd = None if cal.imu_std is None else getattr(getattr(cal.imu_std, sensor), part)
            put(
                f"{short}_{part}",
                getattr(getattr(truth.imu, sensor), part),
                getattr(getattr(cal.imu, sensor), part),
                sd,
            )
    if cal.noise is not None and truth.noise is not None:
        for k in ("accel_noise_density", "gyro_noise_density"):
            sd = cal.noise_std.get(k)
            put(k, getattr(truth.noise, k), getattr(cal.noise, k), np.nan if sd is None else sd)
    return out


HEADLINE_KEYS = ("rotation_deg", "translation_mm", "timeshift_ms", "focal_px")


def headline_errors(cal, truth, camera: str = "cam0") -> dict[str, float]:
    """The comparison the noise study reports: |rotation| [deg], |translation| [mm],
    |time delay| [ms], |focal| [px]."""
    c, t = cal.cameras[camera], truth.cameras[camera]
    return {
        "rotation_deg": float(np.linalg.norm(so3.log(t.R_C_I.T @ c.R_C_I)) * RAD_TO_DEG),
        "translation_mm": float(np.linalg.norm(c.t_C_I - t.t_C_I) * 1e3),
        "timeshift_ms": float(abs(c.timeshift_cam_imu_s - t.timeshift_cam_imu_s) * 1e3),
        "focal_px": float(abs(c.intrinsics[0] - t.intrinsics[0])),
    }
