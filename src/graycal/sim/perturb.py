"""Starting guesses a known amount off the truth, for studies, the demo and the prediction check."""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from graycal.geometry import make_transform, so3
from graycal.models.params import Calibration, ImuCalibration

DEG = np.pi / 180.0


def perturbed_guess(truth, seed: int, camera: str = "cam0"):
    """A starting guess for ``camera`` off by about one prior sigma in each block
    (deterministic per seed)."""
    rng = np.random.default_rng(1000 + seed)
    c = truth.cameras[camera]
    cam = c.replace(
        intrinsics=c.intrinsics * np.r_[1.04, np.ones(c.intrinsics.size - 1)],
        distortion=c.distortion + rng.normal(0, 0.03, c.distortion.size),
        T_C_I=make_transform(c.R_C_I @ so3.exp(rng.normal(0, 1, 3) * 3 * DEG), c.t_C_I + rng.normal(0, 0.025, 3)),
        timeshift_cam_imu_s=c.timeshift_cam_imu_s + 0.015,
        line_delay_s=0.0,
    )
    return Calibration({camera: cam}, ImuCalibration())


def perturbed_extrinsics(
    cal: Calibration, camera: str, rot_deg: float = 0.5, trans_m: float = 0.005, dt_s: float = 0.002, seed: int = 0
) -> Calibration:
    """The calibration with its extrinsics off by about ``rot_deg``, ``trans_m`` and ``dt_s``."""
    rng = np.random.default_rng(seed)
    c = cal.cameras[camera]
    d = rng.normal(0, 1, 3)
    c2 = c.replace(
        T_C_I=make_transform(
            c.R_C_I @ so3.exp(d / np.linalg.norm(d) * np.deg2rad(rot_deg)),
            c.t_C_I + rng.normal(0, trans_m / np.sqrt(3), 3),
        ),
        timeshift_cam_imu_s=c.timeshift_cam_imu_s + dt_s,
    )
    return dc.replace(cal, cameras={**cal.cameras, camera: c2})
