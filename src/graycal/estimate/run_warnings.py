"""Plain-words warnings about a run, for the diagnostics and the report: a ``--initial`` guess
the data disagree with, a filter run's outliers and noise, residuals correlated in time, a
corner-detector bias that was reported but not failed."""

from __future__ import annotations

import numpy as np

from graycal.estimate.corner_bias import CornerBias
from graycal.estimate.diagnostics import NoiseIdDiagnostics, SigmaInflation
from graycal.estimate.filter.calib_filter import FilterResult
from graycal.models.params import CameraCalibration

__all__ = ["corner_bias_notes", "inflation_warnings", "initial_guess_warnings", "result_warnings"]


def initial_guess_warnings(given: CameraCalibration, data: CameraCalibration, init) -> list[str]:
    """Plain-words disagreements of a ``--initial`` guess with the data: its rotation more than
    10 deg from the data's, or its time delay
    explaining the gyro clearly worse (gyro-model residual 1.5x the best candidate's) than the
    data's delay. A correct guess draws no warning even where the data's own estimate is poor."""
    from graycal.geometry import so3

    out = []
    ang = float(np.rad2deg(np.linalg.norm(so3.boxminus(given.R_C_I, data.R_C_I))))
    if ang > 10.0:
        out.append(
            f"--initial rotation differs from the data's by {ang:.0f} deg; the data suggest the rotation vector "
            f"{np.round(np.rad2deg(so3.log(data.R_C_I)), 1).tolist()} deg"
        )
    best = init.delay_candidates[0].residual if init.delay_candidates else float("nan")
    at_given = init.delay_residual_at(given.timeshift_cam_imu_s)
    ddt = abs(given.timeshift_cam_imu_s - data.timeshift_cam_imu_s)
    if ddt > 0.05 and at_given > 1.5 * best:
        out.append(
            f"--initial time delay {given.timeshift_cam_imu_s * 1e3:.1f} ms explains the gyro worse than the data's "
            f"{data.timeshift_cam_imu_s * 1e3:.1f} ms (residual {at_given:.3g} vs {best:.3g})"
        )
    return out


def result_warnings(
    result: FilterResult, noise: NoiseIdDiagnostics | None, pixel_noise_px: float, nis_warning: bool = True
) -> list[str]:
    """Plain-words warnings about a filter run: many outliers, a noise density at its bound,
    corners much more or less precise than the assumed pixel noise (``nis_warning``; not when
    the refinement identified the corner noise, whose 1-sigma values are then the final ones)."""
    out = []
    n_all = result.n_corners_used + result.n_corners_gated
    if n_all and result.n_corners_gated > 0.02 * n_all:
        out.append(
            f"{100.0 * result.n_corners_gated / n_all:.1f} % of the corners were rejected as outliers; check the detections and the target file"
        )
    at_bound = [] if noise is None else list(noise.noise_at_bound)
    for name in at_bound:
        out.append(
            f"the noise criterion's minimum is at the search bound for {name}: that density is not identified by this recording"
        )
    for name in [] if noise is None else noise.noise_without_sigma:
        if name not in at_bound:
            out.append(
                f"the noise criterion's curvature at the optimum is not positive definite: no 1-sigma for {name} (the search may have stopped early)"
            )
    ratio = result.nis_mean_per_dof
    if nis_warning and np.isfinite(ratio) and not (0.3 < ratio < 3.0):
        est = pixel_noise_px * float(np.sqrt(ratio))
        out.append(
            f"camera NIS per degree of freedom is {ratio:.2f}: the corners look {'more' if ratio < 1 else 'less'} precise than "
            f"--pixel-noise {pixel_noise_px:g} px (about {est:.2g} px); the 1-sigma values are {'pessimistic' if ratio < 1 else 'optimistic'}"
        )
    return out


def inflation_warnings(record: SigmaInflation | None, limit: float = 3.0) -> list[str]:
    """A note when the residuals' correlation over time inflated some 1-sigma by more than
    ``limit`` (``refine_sigma_inflation``): the data carry errors the white-noise model does not
    describe, and the reported 1-sigma already cover them."""
    if record is None or not record.factors:
        return []
    name, worst = max(record.factors.items(), key=lambda kv: kv[1])
    if worst <= limit:
        return []
    return [
        f"the refinement's residuals are correlated over time: the 1-sigma values include it, up to {worst:.1f}x the "
        f"white-noise value ({name}); the data carry errors the noise model does not describe (docs/method.md §3b)"
    ]


def corner_bias_notes(bias: CornerBias | None) -> list[str]:
    """Warnings for a corner bias that is flagged but moved the calibration too little to fail."""
    return [] if bias is None else bias.notes()
