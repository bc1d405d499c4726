"""The target's corners released (``estimate/released_target.py``): where the printed target is
not the specified one, the cameras-only calibration estimates its points and recovers the lens;
a target as specified keeps its nominal points and the calibration is unchanged."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

import graycal.sim.simulate as sim
from graycal.data.recording import CornerObservations
from graycal.estimate.cameras_only import CamerasOnlyOptions, calibrate_cameras
from graycal.estimate.released_target import TargetReleaseOptions, release_columns, similarity_to
from graycal.estimate.run_record import run_of
from graycal.geometry import so3
from graycal.sim.scenario import REFERENCE
from tests.golden import file_diagnostics

APRILGRID = REFERENCE.replace(
    duration_s=24.0,
    camera=dc.replace(REFERENCE.camera, line_delay_s=0.0, pixel_noise_std_px=0.05),
    target=dc.replace(REFERENCE.target, kind="aprilgrid", rows=6, cols=6, spacing_m=0.088, tag_spacing=0.3),
)


def deformation_m(p_W: np.ndarray) -> np.ndarray:
    """A warped print on a twisted board: 1.2 mm of twist, a 0.5-mm bowl and the print stretched
    by 0.05 % along x (offsets of each nominal point, metres)."""
    c = 0.5 * (p_W.min(axis=0) + p_W.max(axis=0))
    half = 0.5 * np.ptp(p_W[:, :2], axis=0)
    x, y = ((p_W[:, :2] - c[:2]) / half).T
    d = np.zeros_like(p_W)
    d[:, 0] = 5e-4 * (p_W[:, 0] - c[0])
    d[:, 2] = 1.2e-3 * x * y + 0.5e-3 * (x**2 + y**2)
    return d


def simulated(monkeypatch, deformed: bool, seed: int = 4):
    """A recording whose corners are projected from the deformed target (``deformed``) and
    labelled with the nominal points, as a detector labels them."""
    original = sim.simulate_corners

    def corners(traj, cam, t, ids, p_W, noise, rng):
        o = original(traj, cam, t, ids, p_W + (deformation_m(p_W) if deformed else 0.0), noise, rng)
        nominal = p_W[np.searchsorted(ids, o.corner_id)]
        return CornerObservations.from_frame_index(o.n_frames, o.frame_index(), o.corner_id, o.uv_px, nominal)

    monkeypatch.setattr(sim, "simulate_corners", corners)
    return sim.simulate(APRILGRID, seed=seed)


def calibrate(rec, mode: str):
    opts = CamerasOnlyOptions(target=TargetReleaseOptions(mode=mode))
    return calibrate_cameras({"cam0": rec.cameras["cam0"]}, {"cam0": "pinhole-radial"}, opts, corners_per_tag=4)


def focal_error_sigma(res, truth) -> float:
    c, s = res.calibration.cameras["cam0"], res.calibration.camera_std["cam0"]
    return float(np.nanmax(np.abs(c.intrinsics[:2] - truth.cameras["cam0"].intrinsics[:2]) / s.intrinsics[:2]))


def test_similarity_to_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(30, 3))
    R = so3.exp(np.array([0.3, -0.2, 0.9]))
    q = 1.002 * p @ R.T + [0.1, -0.4, 2.0]
    s, R_est, t = similarity_to(p, q)
    assert abs(s - 1.002) < 1e-12 and np.allclose(R_est, R, atol=1e-12) and np.allclose(t, [0.1, -0.4, 2.0])


def test_the_gauge_holds_seven_coordinates_and_rare_corners_stay_nominal():
    ids = np.arange(12)
    p = np.c_[np.arange(12) % 4 * 0.1, np.arange(12) // 4 * 0.1, np.zeros(12)]
    frames = np.repeat(np.arange(30), 12)
    corner_id, p_W = np.tile(ids, 30), np.tile(p, (30, 1))
    seen = (corner_id != 5) | (frames < 10)  # corner 5 only in 10 frames
    rel = release_columns(corner_id[seen], p_W[seen], frames[seen], 100, 20)
    assert rel.size == 3 * 11 - 7 and np.all(rel.columns[5] < 0)
    assert sorted(rel.columns[rel.columns >= 0]) == list(range(100, 100 + rel.size))
    assert release_columns(corner_id, p_W, frames, 0, 31) is None


@pytest.mark.slow
def test_a_deformed_target_is_released_and_recovers_the_lens(monkeypatch):
    """With the nominal points the focal length is several sigma off; released (the default
    finds the deformation significant) it is within 2 sigma, and the estimated points match the
    deformation (in the nominal gauge) to a small part of its size."""
    rec, truth = simulated(monkeypatch, deformed=True)
    nominal, released = calibrate(rec, "nominal"), calibrate(rec, "auto")
    assert focal_error_sigma(nominal, truth) > 4.0
    tp = released.diagnostics.target_points
    assert tp.released and tp.statistic > 10 * tp.threshold
    assert focal_error_sigma(released, truth) < 2.0
    pts = tp.points
    true = pts.nominal_m + deformation_m(pts.nominal_m)
    s, R, t = similarity_to(true, pts.nominal_m)  # the truth in the same gauge
    err = pts.points_m - (true @ (s * R).T + t)
    size = deformation_m(pts.nominal_m)
    assert np.sqrt(np.mean(err**2)) < 0.1 * np.sqrt(np.mean(size**2)), np.abs(err).max()


@pytest.mark.slow
def test_a_target_as_specified_keeps_its_nominal_points(monkeypatch):
    rec, truth = simulated(monkeypatch, deformed=False)
    auto, nominal = calibrate(rec, "auto"), calibrate(rec, "nominal")
    tp = auto.diagnostics.target_points
    assert not tp.released and tp.statistic < tp.threshold and tp.dof == 3 * 144 - 7
    assert np.array_equal(auto.calibration.cameras["cam0"].intrinsics, nominal.calibration.cameras["cam0"].intrinsics)
    assert focal_error_sigma(auto, truth) < 3.0


@pytest.mark.slow
def test_the_camera_imu_calibration_uses_a_cameras_only_initials_released_target(monkeypatch, tmp_path):
    """The cameras-only calibration.json as ``--initial``: its released points replace the
    recording's nominal ones, and the camera-IMU calibration's focal length, several sigma off
    with the nominal points, is within 2 sigma of the truth."""
    from graycal.data.calibration_json import read_calibration, write_calibration
    from graycal.estimate.pipeline import CalibrateOptions
    from graycal.workflow import calibrate as calibrate_imu

    rec, truth = simulated(monkeypatch, deformed=True)
    write_calibration(tmp_path / "cameras.json", calibrate(rec, "auto").calibration)
    initial = read_calibration(tmp_path / "cameras.json")
    opts = CalibrateOptions(camera="cam0", fixed=("line_delay_s",))
    nominal = calibrate_imu(rec, opts, camera_model="pinhole-radial")
    released = calibrate_imu(rec, opts, initial=initial, camera_model="pinhole-radial")
    assert run_of(nominal).target_points is None and run_of(released).target_points.ids.size == 144
    assert file_diagnostics(released)["target_points"]["rms_normal_mm"] > 0.2

    def focal_sigma(cal):
        f, s = cal.cameras["cam0"].intrinsics[0], cal.camera_std["cam0"].intrinsics[0]
        return abs(f - truth.cameras["cam0"].intrinsics[0]) / s

    assert focal_sigma(nominal) > 4.0 and focal_sigma(released) < 2.0, (focal_sigma(nominal), focal_sigma(released))


def test_released_points_of_another_target_are_refused(monkeypatch):
    from graycal.errors import InputError
    from graycal.estimate.released_target import ReleasedPoints, with_target_points

    rec, _ = sim.simulate(APRILGRID.replace(duration_s=3.0), seed=1)
    o = rec.cameras["cam0"].corners
    ids, first = np.unique(o.corner_id, return_index=True)
    near = ReleasedPoints(ids, o.p_W_m[first] + [0.0, 0.0, 1e-3], np.full((ids.size, 3), np.nan), 1.0)
    moved, used = with_target_points(rec, ["cam0"], near)
    assert np.allclose(moved.cameras["cam0"].corners.p_W_m[:, 2], 1e-3) and np.allclose(used.nominal_m, o.p_W_m[first])
    assert np.array_equal(rec.cameras["cam0"].corners.p_W_m[:, 2], np.zeros(len(o.corner_id)))  # the input unchanged
    far = ReleasedPoints(ids, 2.0 * o.p_W_m[first], np.full((ids.size, 3), np.nan), 1.0)
    with pytest.raises(InputError, match="another target"):
        with_target_points(rec, ["cam0"], far)
