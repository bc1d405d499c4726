"""The decentering test (``estimate/lens_symmetry.py``): a lens that is not radially symmetric
about its principal point is flagged, with its decentering estimated; a symmetric one is not."""

from __future__ import annotations

import numpy as np
import pytest

import graycal.sim.simulate as sim
from graycal.data.recording import CornerObservations
from graycal.estimate.cameras_only import CamerasOnlyOptions, calibrate_cameras
from graycal.estimate.lens_symmetry import decentering_columns
from graycal.estimate.released_target import TargetReleaseOptions
from tests.test_released_target import APRILGRID

DECENTERING = (3e-4, -2e-4)  # p1, p2


def displacement_px(uv: np.ndarray, focal: np.ndarray, centre: np.ndarray, p1: float, p2: float) -> np.ndarray:
    """What a decentering (p1, p2) adds to the corners ``uv`` of a symmetric lens [px]."""
    x, y = ((uv - centre) / focal).T
    r2 = x * x + y * y
    return focal * np.stack([2 * p1 * x * y + p2 * (r2 + 2 * x * x), p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], -1)


def test_decentering_columns_are_the_derivative_of_the_displacement():
    rng = np.random.default_rng(3)
    uv, focal, centre = rng.uniform(0, 1200, (50, 2)), np.array([610.0, 600.0]), np.array([640.0, 470.0])
    D = decentering_columns(uv, focal, centre)
    for j, p in enumerate(np.eye(2) * 1e-6):
        numeric = (displacement_px(uv, focal, centre, *p) - displacement_px(uv, focal, centre, *-p)) / 2e-6
        assert np.allclose(D[:, :, j], numeric, rtol=1e-8, atol=1e-9)


def simulated(monkeypatch, decentering: tuple[float, float], seed: int = 2):
    """A cameras-only recording of the pinhole-radial reference camera whose lens carries
    ``decentering`` on top of its symmetric model."""
    original = sim.simulate_corners

    def corners(traj, cam, t, ids, p_W, noise, rng):
        o = original(traj, cam, t, ids, p_W, noise, rng)
        k = len(cam.intrinsics)
        uv = o.uv_px + displacement_px(o.uv_px, cam.intrinsics[: k - 2], cam.intrinsics[k - 2 : k], *decentering)
        return CornerObservations.from_frame_index(o.n_frames, o.frame_index(), o.corner_id, uv, o.p_W_m)

    monkeypatch.setattr(sim, "simulate_corners", corners)
    rec, _ = sim.simulate(APRILGRID, seed=seed)
    opts = CamerasOnlyOptions(target=TargetReleaseOptions(mode="nominal"))
    res = calibrate_cameras({"cam0": rec.cameras["cam0"]}, {"cam0": "pinhole-radial"}, opts, corners_per_tag=4)
    return res.per_camera["cam0"].lens_symmetry, res.calibration.diagnostics.warnings


@pytest.mark.slow
def test_a_decentred_lens_is_flagged_and_its_decentering_estimated(monkeypatch):
    test, warnings = simulated(monkeypatch, DECENTERING)
    assert test.flagged and test.statistic > 10 * test.threshold, test
    assert abs(test.p1 - DECENTERING[0]) < 0.15 * abs(DECENTERING[0]), test
    assert abs(test.p2 - DECENTERING[1]) < 0.15 * abs(DECENTERING[1]), test
    assert any("not radially symmetric" in w for w in warnings)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 5])
def test_a_symmetric_lens_is_not_flagged(monkeypatch, seed):
    test, warnings = simulated(monkeypatch, (0.0, 0.0), seed)
    assert not test.flagged and test.statistic < test.threshold, test
    assert abs(test.p1) < 4 * test.p1_std and abs(test.p2) < 4 * test.p2_std, test
    assert not any("not radially symmetric" in w for w in warnings)
