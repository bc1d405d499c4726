"""The filter stage of one camera's calibration: the filter-likelihood noise identification
(when the options ask for it) or the calibration filter at the starting noise, restarted with
wider priors where it diverges, and the record the later stages need (:class:`FilterStage`).
Pure: reads nothing, writes nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from graycal.data.recording import Recording
from graycal.errors import InputError
from graycal.estimate.diagnostics import NoiseIdDiagnostics
from graycal.estimate.filter.calib_filter import FilterOptions, FilterResult
from graycal.estimate.filter_restarts import filter_with_restarts
from graycal.estimate.init.motion_density import MotionDensities, motion_prior_from_imu
from graycal.estimate.noise_id import MOTION, NoiseIdOptions, identify_noise
from graycal.estimate.options import CalibrateOptions
from graycal.estimate.state.calibration_blocks import DEFAULT_FIXED, check_fixed_names
from graycal.models.params import Calibration, CameraCalibration


def select_initial_camera(initial: Calibration, camera: str, source: str = "initial") -> CameraCalibration:
    """The starting guess for ``camera``: its own entry, or the only one there is."""
    if camera in initial.cameras:
        return initial.cameras[camera]
    if len(initial.cameras) == 1:
        return next(iter(initial.cameras.values()))
    raise InputError(source, f"has no entry for camera {camera!r} (has {', '.join(initial.cameras)})")


def fixed_blocks(camera_model: str, fixed: tuple[str, ...] | None) -> tuple[str, ...]:
    if fixed is None:
        return DEFAULT_FIXED.get(camera_model, ())
    check_fixed_names(fixed)
    return tuple(fixed)


@dataclass(frozen=True, eq=False)
class FilterStage:
    """One camera's filter run (after noise identification when asked) and what the later
    stages need: the camera's starting record, the filter options, the options with the
    identified motion prior, the identified densities' 1-sigma, the noise identification's
    record, the filter's restarts, the motion prior from the IMU, timings and the start time."""

    result: FilterResult
    template: CameraCalibration
    fopts: FilterOptions
    options: CalibrateOptions
    noise_std: dict
    noise_identification: NoiseIdDiagnostics | None
    restarts: tuple[str, ...]
    motion_prior_from_imu: MotionDensities | None
    timings: dict
    t0: float


def filter_stage(
    rec: Recording, initial: Calibration, options: CalibrateOptions, progress: Callable[[int, int], None] | None
) -> FilterStage:
    """Noise identification (``options.filter_likelihood``) or the filter at ``options.noise.start``."""
    cam0 = select_initial_camera(initial, options.camera)
    stream = rec.camera(options.camera)
    if stream.resolution is not None and tuple(stream.resolution) != tuple(cam0.resolution):
        raise InputError(
            "initial", f"resolution {list(cam0.resolution)} differs from the recording's {list(stream.resolution)}"
        )
    fixed = fixed_blocks(cam0.camera_model, options.fixed)
    motion_record: MotionDensities | None = None
    motion = options.motion
    if motion is None:  # the motion prior from the recording's own IMU samples
        motion_record = motion_prior_from_imu(rec.imu)
        motion = motion_record.prior
        options = replace(options, motion=motion)
    fopts = replace(options.filter, fixed=fixed, motion=motion)
    timings: dict[str, float] = {}
    noise_std: dict = {}
    nid, restarts = None, ()
    t0 = time.perf_counter()
    if options.filter_likelihood:
        result, noise_std, options, nid, timings["noise_identification_s"] = _identify_noise_stage(
            rec, options, cam0, initial, fopts, progress
        )
    else:
        result, fopts, found = filter_with_restarts(rec, options, cam0, initial.imu, fopts, progress)
        if found:  # the refinement's prior and its filter re-runs follow the run that held
            options = replace(options.with_priors(fopts.priors), motion=fopts.motion)
            restarts = tuple(found)
    timings["filter_s"] = result.runtime_s
    return FilterStage(result, cam0, fopts, options, noise_std, nid, restarts, motion_record, timings, t0)


def _identify_noise_stage(
    rec: Recording, options: CalibrateOptions, cam0, initial: Calibration, fopts: FilterOptions, progress
):
    """The filter-likelihood noise identification (``options.filter_likelihood``): the filter run at the
    identified densities, their 1-sigma, the options with the identified motion prior, its
    record and the runtime."""
    nid = identify_noise(
        rec,
        options.camera,
        cam0,
        initial.imu,
        options.noise.start,
        fopts,
        NoiseIdOptions(parameters=options.noise.filter_parameters(), jobs=options.jobs),
        progress,
    )
    result = nid.filter_result
    noise_std = {k: v for k, v in nid.std.items() if k not in MOTION and np.isfinite(v)}
    options = replace(options, motion=nid.motion)
    extra = NoiseIdDiagnostics(
        noise_criterion=nid.criterion,
        noise_iterations=nid.iterations,
        noise_converged=nid.converged,
        noise_at_bound=list(nid.at_bound),
        noise_without_sigma=[k for k, v in nid.std.items() if k not in MOTION and not np.isfinite(v)],
        noise_evaluations=[dict(theta, criterion=J) for theta, J in nid.evaluations],
        motion_prior_identified={
            "snap_density": nid.motion.snap_density,
            "angular_snap_density": nid.motion.angular_snap_density,
        }
        if options.noise.identify_motion
        else None,
    )
    return result, noise_std, options, extra, nid.runtime_s
