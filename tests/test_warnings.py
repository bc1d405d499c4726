"""Plain-words warnings from a real filter run."""

import dataclasses as dc

from graycal.estimate.options import NoiseMode, NoiseOptions
from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def test_wrong_pixel_noise_and_outliers_are_reported():
    rec, truth = simulate(REFERENCE.replace(duration_s=8.0), seed=3)
    cal, _ = calibrate_from_initial(
        rec,
        truth,
        CalibrateOptions(noise=NoiseOptions.fixed(dc.replace(truth.noise, pixel_noise_std_px=4.0)), refine=None),
    )
    w = " ".join(cal.diagnostics.warnings)
    assert "more precise than --pixel-noise 4 px" in w
    cal, _ = calibrate_from_initial(rec, truth, CalibrateOptions(noise=NoiseOptions.fixed(truth.noise), refine=None))
    assert not any("precise" in x for x in cal.diagnostics.warnings)


def test_pixel_noise_identified_with_the_imu_densities():
    sc = REFERENCE.replace(duration_s=10.0, camera=dc.replace(REFERENCE.camera, pixel_noise_std_px=0.3))
    rec, truth = simulate(sc, seed=4)
    start = dc.replace(truth.noise, pixel_noise_std_px=1.0)
    cal, _ = calibrate_from_initial(
        rec, truth, CalibrateOptions(noise=NoiseOptions(NoiseMode.FILTER_LIKELIHOOD, start), jobs=2, refine=None)
    )
    assert abs(cal.noise.pixel_noise_std_px / 0.3 - 1) < 0.1, cal.noise
    assert cal.noise_std["pixel_noise_std_px"] > 0
    assert not any("precise" in w for w in cal.diagnostics.warnings)


def test_an_inflated_1_sigma_is_named_with_its_block():
    """``inflation_warnings``: silent up to 3x; above, the largest factor and its block."""
    from graycal.estimate.diagnostics import SigmaInflation
    from graycal.estimate.run_warnings import inflation_warnings

    assert inflation_warnings(None) == []
    assert inflation_warnings(SigmaInflation(2.0, 36, 64, {"R_C_I": 1.2, "focal": 2.9})) == []
    (w,) = inflation_warnings(SigmaInflation(2.0, 36, 64, {"R_C_I": 10.4, "focal": 16.4, "gyro_bias": 3.5}))
    assert "16.4x" in w and "(focal)" in w and "correlated over time" in w
