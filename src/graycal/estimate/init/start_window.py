"""The short filter run over the recording's first seconds that refines the linear starting
guess (``initialize``, step 0 of docs/method.md), and the rule that keeps a block it moved too far."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from graycal.data.recording import Recording
from graycal.estimate.init.options import InitOptions
from graycal.estimate.state.calibration_blocks import DEFAULT_FIXED, PriorSigmas
from graycal.geometry import make_transform, so3
from graycal.models.params import Calibration


def refine_on_window(
    rec: Recording, camera: str, cal: Calibration, priors: PriorSigmas, options: InitOptions, warnings: list[str]
) -> Calibration:
    """Run the calibration filter over the first seconds from the linear guess and keep its
    estimate as the starting point (the main run starts again with the wide priors).

    The angular-speed correlation aligns the camera's *mid-exposure* times with the gyro; the
    starting line delay (``init.line_delay``) splits them roughly, and the filter separates dt
    from the line delay ℓ within seconds. If that short
    run fails (too few frames in the window, divergence) the linear guess stays, with a warning.
    A block that the short run moved by more than 3 of its prior's sigma from the linear guess
    (rotation, lever arm, time delay, gravity direction) keeps the linear guess, with a warning:
    under wild rolling-shutter motion 15 s of a loosely tuned filter can drift the lever arm and
    gravity far beyond the linear guess's own error (docs/results/README.md), and
    the main run's priors, centred on the linear guess, would not hold it."""
    from graycal.estimate.filter.calib_filter import FilterOptions, MotionPrior, run_calibration_filter
    from graycal.models.params import NoiseParams

    stream = rec.cameras[camera]
    t0 = float(stream.t_s[0])
    sub = rec.window(min(t0, float(rec.imu.t_s[0])), t0 + options.refine_window_s)
    cam = cal.cameras[camera]
    noise = NoiseParams(options.refine_accel_noise_density, options.refine_gyro_noise_density)
    try:
        fopts = FilterOptions(
            fixed=DEFAULT_FIXED.get(cam.camera_model, ()) + options.fixed,
            priors=priors,
            keep_S=False,
            motion=MotionPrior(options.refine_snap_density, options.refine_snap_density),
        )
        res = run_calibration_filter(sub, camera, cam, cal.imu, noise, fopts)
    except Exception as e:  # noqa: BLE001 - any failure of the short run: the linear guess is still a start (warned)
        warnings.append(
            f"the short filter run on the first {options.refine_window_s:g} s failed ({e}); starting from the linear guess"
        )
        return cal
    return _consistent_with(cal, res.calibration, camera, priors, warnings)


def _consistent_with(
    linear: Calibration, short: Calibration, camera: str, priors: PriorSigmas, warnings
) -> Calibration:
    """``short`` with each block that moved beyond 3 prior sigma from ``linear`` put back
    (:func:`refine_on_window`)."""
    a, b = linear.cameras[camera], short.cameras[camera]
    moved = {
        "rotation": (float(np.linalg.norm(so3.boxminus(b.R_C_I, a.R_C_I))), priors.rotation_rad),
        "lever arm": (float(np.linalg.norm(b.t_C_I - a.t_C_I)), priors.translation_m),
        "time delay": (abs(b.timeshift_cam_imu_s - a.timeshift_cam_imu_s), priors.timeshift_s),
        "gravity": (
            float(np.arccos(np.clip(_unit(linear.imu.gravity_in_target) @ _unit(short.imu.gravity_in_target), -1, 1))),
            priors.gravity_rad,
        ),
    }
    back = [name for name, (d, sigma) in moved.items() if d > 3.0 * sigma]
    if not back:
        return Calibration(short.cameras, short.imu)
    warnings.append(
        f"the short filter run on the first seconds moved the {', '.join(back)} beyond 3 sigma of the linear guess; "
        "kept the linear guess for them"
    )
    R = a.R_C_I if "rotation" in back else b.R_C_I
    t = a.t_C_I if "lever arm" in back else b.t_C_I
    cam = replace(
        b,
        T_C_I=make_transform(R, t),
        timeshift_cam_imu_s=a.timeshift_cam_imu_s if "time delay" in back else b.timeshift_cam_imu_s,
    )
    imu = replace(short.imu, gravity_in_target=linear.imu.gravity_in_target) if "gravity" in back else short.imu
    return Calibration({**short.cameras, camera: cam}, imu)


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, float) / np.linalg.norm(v)
