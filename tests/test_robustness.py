"""A few percent of wrong corners - mislabelled frames, wild pixels - never derail the
calibration: the initialisation leaves the frames out, the filter gates them, the refinement
drops them, and the result is right and passes its self-check."""

import dataclasses as dc

import numpy as np
import pytest

from graycal.data.recording import CornerObservations
from graycal.estimate.pipeline import CalibrateOptions, calibrate
from graycal.evaluate.errors import calibration_errors
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
from tests.golden import file_diagnostics


def _with_corners(rec, corners: CornerObservations):
    cams = dict(rec.cameras)
    cams["cam0"] = dc.replace(cams["cam0"], corners=corners)
    return dc.replace(rec, cameras=cams)


def _half_turned(obs: CornerObservations, frames) -> CornerObservations:
    """The corner order of ``frames`` reversed (ids -> N - 1 - id on the 4x5 board): each such frame
    is a consistent board seen half-turned, the mislabelling a symmetric board invites."""
    uv = obs.uv_px.copy()
    for k in frames:
        a, b = obs.offsets[k], obs.offsets[k + 1]
        uv[a:b] = uv[a:b][::-1]
    return CornerObservations(obs.offsets, obs.corner_id, uv, obs.p_W_m)


@pytest.mark.slow
def test_mislabelled_frames_and_wild_pixels_do_not_derail_the_calibration():
    rec, truth = simulate(REFERENCE.replace(duration_s=25.0), seed=21)
    obs = rec.cameras["cam0"].corners
    rng = np.random.default_rng(0)
    full = np.flatnonzero(obs.counts() == 20)
    bad = rng.choice(full, 12, replace=False)  # 2 % of the frames half-turned
    obs = _half_turned(obs, bad)
    uv = obs.uv_px.copy()
    wild = rng.choice(uv.shape[0], 40, replace=False)
    uv[wild] = rng.uniform(-5000, 5000, (40, 2))  # far outside the 1280 x 960 image
    rec = _with_corners(rec, CornerObservations(obs.offsets, obs.corner_id, uv, obs.p_W_m))
    cal, _ = calibrate(rec, CalibrateOptions(), None, "pinhole-radial")
    d = file_diagnostics(cal)
    assert any("outside the 1280x960 image" in w for w in d["warnings"])
    assert any("jumps against both neighbours" in w for w in d["warnings"])
    assert d["self_check"]["passed"], d["self_check"]
    for name, (t, e, s) in calibration_errors(cal, truth).items():
        if np.isfinite(s) and s > 0 and not name.endswith("noise_density"):
            assert abs(e - t) < 4 * s, (name, t, e, s)
    assert d["refine_corners_rejected"] >= 12 * 20  # every half-turned corner dropped
    assert abs(cal.noise.pixel_noise_std_px / truth.noise.pixel_noise_std_px - 1) < 0.05
