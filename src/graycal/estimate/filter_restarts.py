"""A calibration filter run that restarts where it diverges: the same start with its priors and
its motion prior widened (``filter_stage.filter_stage``'s run; docs/method.md, "Motion-model
densities")."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from graycal.errors import FilterDiverged
from graycal.estimate.filter.calib_filter import FilterOptions, MotionPrior, run_calibration_filter

MAX_RESTART_MOTION_DENSITY = 1e4  # a restart never loosens the motion prior beyond this
RESTART_FACTORS = (3.0, 10.0)  # the start's priors widened by these, one restart each, on a divergence
_WIDEN_CAPS = {  # a prior never widened beyond this (what a start from the data can be off by)
    "focal_rel": 0.5,
    "principal_point_px": 100.0,
    "distortion": 0.5,
    "rotation_rad": np.pi / 4,
    "translation_m": 1.0,
    "timeshift_s": 0.1,
    "gravity_rad": np.pi / 6,
    "gyro_bias_rad_s": 1.0,
    "accel_bias_m_s2": 2.0,
    "position_m": 0.3,
    "velocity_m_s": 3.0,
    "acceleration_m_s2": 30.0,
    "attitude_rad": 0.2,
    "jerk_m_s3": 300.0,
    "rate_rad_s": 5.0,
    "angular_accel_rad_s2": 50.0,
    "angular_jerk_rad_s3": 500.0,
}


def widened_priors(priors, factor: float):
    """``priors`` with the intrinsics', extrinsics', IMU biases', gravity's and first-frame
    motion's 1-sigma times ``factor`` (each at most its cap in ``_WIDEN_CAPS``, never narrowed):
    intrinsics from a short recording with the target often out of view can be off by far more
    than the 1-sigma their own fit claims."""
    return replace(
        priors, **{k: max(getattr(priors, k), min(factor * getattr(priors, k), cap)) for k, cap in _WIDEN_CAPS.items()}
    )


def widened_start(fopts: FilterOptions, factor: float) -> FilterOptions:
    """``fopts`` with :func:`widened_priors` and the motion prior's densities times ``factor``
    (at most :data:`MAX_RESTART_MOTION_DENSITY`, never lowered): a filter that diverges on
    motion beyond its prior's smoothness follows it with a looser one."""
    m = fopts.motion
    loose = MotionPrior(
        *(max(q, min(factor * q, MAX_RESTART_MOTION_DENSITY)) for q in (m.snap_density, m.angular_snap_density))
    )
    return replace(fopts, priors=widened_priors(fopts.priors, factor), motion=loose)


def filter_with_restarts(rec, options, cam0, imu0, fopts: FilterOptions, progress):
    """The calibration filter; where it diverges (a start further off than its priors say, or
    motion beyond what they cover at the first frame) it starts again from the same guess with
    the priors and the motion prior widened by each of :data:`RESTART_FACTORS` in turn
    (:func:`widened_start`). Returns the result, the
    options of the run that held and one note per restart; the last divergence is raised."""
    notes: list[str] = []
    for factor in (1.0, *RESTART_FACTORS):
        run = fopts if factor == 1.0 else widened_start(fopts, factor)
        try:
            return (
                run_calibration_filter(rec, options.camera, cam0, imu0, options.noise.start, run, progress),
                run,
                notes,
            )
        except FilterDiverged as e:
            if factor == RESTART_FACTORS[-1]:
                raise FilterDiverged(f"{e}, also with the start's priors widened {factor:g}x") from None
            notes.append(f"{e} from the data's start; restarted with its priors and motion prior widened")
    raise AssertionError("unreachable")
