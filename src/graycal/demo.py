"""``graycal demo``: simulate the reference scenario and calibrate it, no input needed.

The start is perturbed the way a datasheet / CAD guess would be (3 deg, 25 mm, 15 ms, 4 %
focal, 0.03 distortion, no rolling shutter, neutral IMU intrinsics), and the noise densities
are identified starting from values 3x off the truth.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from rich.console import Console

DEG = np.pi / 180.0


def perturbed_guess(truth, seed: int, camera: str = "cam0"):
    """A starting guess for ``camera`` off by about one prior sigma in each block
    (deterministic per seed)."""
    from graycal.geometry import make_transform, so3
    from graycal.models.params import Calibration, ImuCalibration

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


def run_demo(out: Path, seed: int, console: Console) -> None:
    from graycal.data.asl_folder import write_asl_folder
    from graycal.data.calibration_json import write_calibration
    from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
    from graycal.report.summary import print_summary
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate

    t0 = time.perf_counter()
    rec, truth = simulate(REFERENCE, seed=seed)
    dataset = out / "dataset"
    write_asl_folder(rec, dataset, truth, overwrite=True)
    guess = perturbed_guess(truth, seed)
    write_calibration(out / "initial.json", guess)
    console.print(f"simulated the reference scenario (60 s, seed {seed}) into {dataset} in {time.perf_counter() - t0:.1f} s")
    console.print("calibrating from a perturbed start; identifying the IMU noise densities from a start 3x off")
    from dataclasses import replace

    from graycal.cli import _with_progress

    start = replace(truth.noise, accel_noise_density=truth.noise.accel_noise_density / 3, gyro_noise_density=truth.noise.gyro_noise_density * 3)
    opts = CalibrateOptions(noise=start, identify_noise=True)
    cal, _ = _with_progress(lambda progress: calibrate_from_initial(rec, guess, opts, progress), "identifying noise")
    from graycal.data.kalibr_yaml import write_camchain, write_imu_yaml

    write_calibration(out / "calibration.json", cal)
    write_camchain(out / "camchain-imucam.yaml", cal.cameras)
    write_imu_yaml(out / "imu.yaml", cal.noise, rec.imu.rate_hz)
    print_summary(console, cal, truth)
    console.print(f"wrote {out / 'calibration.json'} (truth in {dataset / 'truth.json'}); total {time.perf_counter() - t0:.1f} s")
