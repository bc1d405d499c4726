"""Batch refinement on simulated data with known truth."""

import numpy as np
import pytest

from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
from graycal.estimate.refine import RefineOptions
from graycal.geometry import so3
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
from tests.test_calib_filter import perturbed_start


@pytest.fixture(scope="module")
def refined():
    rec, truth = simulate(REFERENCE.replace(duration_s=20.0), seed=3)
    start = perturbed_start(truth, np.random.default_rng(2))
    cal, filt = calibrate_from_initial(rec, start, CalibrateOptions(noise=truth.noise, refine=True, refine_options=RefineOptions(max_nfev=15)))
    return truth, cal, filt


@pytest.mark.slow
def test_refinement_is_statistically_consistent_and_accurate(refined):
    truth, cal, filt = refined
    d = cal.diagnostics
    assert d["stages"] == ["filter", "refinement"]
    # whitened residuals: chi2 per degree of freedom near 1 when the model and noise are right
    assert 0.9 < d["refine_chi2_per_dof"] < 1.1
    assert d["reprojection_rms_px"] < 1.1
    c, t, s = cal.cameras["cam0"], truth.cameras["cam0"], cal.camera_std["cam0"]
    assert np.all(np.abs(so3.boxminus(c.R_C_I, t.R_C_I)) < 3 * s.rotation_rad)
    assert abs(c.timeshift_cam_imu_s - t.timeshift_cam_imu_s) < 3 * s.timeshift_cam_imu_s
    assert abs(c.intrinsics[0] - t.intrinsics[0]) < 3 * s.intrinsics[0]
    assert abs(c.line_delay_s - t.line_delay_s) < 3 * s.line_delay_s
    assert np.all(np.abs(c.t_C_I - t.t_C_I) < 4 * s.translation_m)
    for sensor in ("gyroscope", "accelerometer"):
        for part in ("scale", "misalignment", "bias"):
            err = getattr(getattr(cal.imu, sensor), part) - getattr(getattr(truth.imu, sensor), part)
            assert np.all(np.abs(err) < 4 * getattr(getattr(cal.imu_std, sensor), part)), (sensor, part, err)
    # its 1-sigma come from the Gauss-Newton information and are of the filter's size
    ratio = s.translation_m / filt.calibration.camera_std["cam0"].translation_m
    assert np.all((0.5 < ratio) & (ratio < 2.0))
    assert np.isnan(s.intrinsics[1]) and np.isnan(s.intrinsics[2])  # principal point held fixed
