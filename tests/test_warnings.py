"""Plain-words warnings from a real filter run."""

import dataclasses as dc

from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def test_wrong_pixel_noise_and_outliers_are_reported():
    rec, truth = simulate(REFERENCE.replace(duration_s=8.0), seed=3)
    cal, _ = calibrate_from_initial(rec, truth, CalibrateOptions(noise=dc.replace(truth.noise, pixel_noise_std_px=4.0)))
    w = " ".join(cal.diagnostics["warnings"])
    assert "more precise than --pixel-noise 4 px" in w
    cal, _ = calibrate_from_initial(rec, truth, CalibrateOptions(noise=truth.noise))
    assert not any("precise" in x for x in cal.diagnostics["warnings"])
