"""``graycal demo``: simulate the reference scenario and calibrate it, no input needed.

The start is perturbed the way a datasheet / CAD guess would be (3 deg, 25 mm, 15 ms, 4 %
focal, 0.03 distortion, no rolling shutter, neutral IMU intrinsics); the filter runs with noise
densities 3x the truth (a conservative start) and the batch refinement re-estimates them from
its residuals (variance components), as ``graycal calibrate`` does by default.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from rich.console import Console

from graycal.models.params import Calibration

DEG = np.pi / 180.0


def run_demo(out: Path, seed: int, console: Console, progress_factory=None) -> Calibration:
    """Simulate, calibrate from the perturbed guess with the default noise handling (variance
    components in the refinement, the filter started from densities 3x off), write
    calibration.json, the Kalibr files and report.html, and print the summary. Returns the
    calibration (its ``diagnostics.self_check`` decides the exit code)."""
    from dataclasses import replace

    from graycal.data.asl_folder import write_asl_folder
    from graycal.data.calibration_json import write_calibration
    from graycal.estimate.options import NoiseOptions
    from graycal.estimate.pipeline import CalibrateOptions, calibrate_camera_from_initial
    from graycal.report.summary import print_self_check, print_summary
    from graycal.sim.perturb import perturbed_guess
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate
    from graycal.workflow import CameraRun, write_outputs

    t0 = time.perf_counter()
    rec, truth = simulate(REFERENCE, seed=seed)
    dataset = out / "dataset"
    write_asl_folder(rec, dataset, truth, overwrite=True)
    guess = perturbed_guess(truth, seed)
    write_calibration(out / "initial.json", guess)
    console.print(
        f"simulated the reference scenario (60 s, seed {seed}) into {dataset} in {time.perf_counter() - t0:.1f} s"
    )
    console.print(
        "calibrating from a perturbed start; the filter starts from noise densities 3x off, the refinement re-estimates them"
    )
    start = replace(
        truth.noise,
        accel_noise_density=truth.noise.accel_noise_density * 3,
        gyro_noise_density=truth.noise.gyro_noise_density * 3,
    )
    opts = CalibrateOptions(noise=NoiseOptions(start=start))
    if progress_factory is None:
        run = calibrate_camera_from_initial(rec, guess, opts)
    else:
        with progress_factory() as progress:
            run = calibrate_camera_from_initial(rec, guess, opts, progress("filtering"))
    cal = run.calibration
    written = write_outputs(out, cal, [CameraRun("cam0", cal, run.filter, "given", run.residuals)], rec, truth)
    print_self_check(console, cal)
    print_summary(console, cal, truth)
    console.print(
        f"wrote {', '.join(written)} to {out} (truth in {dataset / 'truth.json'}); total {time.perf_counter() - t0:.1f} s"
    )
    return cal
