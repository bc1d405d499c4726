"""The corner-bias diagnostic: structure a biased corner detector leaves in the residuals,
found by the cameras-only calibration and the camera-IMU refinement and failing the self-check."""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from graycal.data.recording import CornerObservations, Recording
from graycal.estimate.cameras_only import calibrate_cameras
from graycal.estimate.corner_bias import CornerBias, corner_bias
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate

APRILGRID = REFERENCE.replace(
    camera=dc.replace(REFERENCE.camera, line_delay_s=0.0),
    target=dc.replace(REFERENCE.target, kind="aprilgrid", rows=6, cols=6, spacing_m=0.088, tag_spacing=0.3),
)


def _tag_squares(n_tags=400, side=25.0, rng=None):
    """Corners of ``n_tags`` axis-aligned tags of ``side`` px spread over a 1280x960 image."""
    centre = rng.uniform([100, 100], [1180, 860], (n_tags, 1, 2))
    k = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side / 2
    uv = (centre + k).reshape(-1, 2)
    tag = np.repeat(np.arange(n_tags), 4)
    return uv, tag, (uv - np.repeat(centre[:, 0], 4, axis=0)) / (side / np.sqrt(2))


def test_a_tag_scale_bias_is_found_with_its_sign_and_noise_alone_is_not():
    rng = np.random.default_rng(0)
    uv, tag, out = _tag_squares(rng=rng)
    noise = rng.normal(0.0, 0.05, uv.shape)
    frame = np.zeros(tag.size, int)
    clean = corner_bias(noise, uv, frame, tag, np.array([640.0, 480.0]))
    assert not clean.flagged and clean.tag_scale[0].count == 400
    big = corner_bias(noise + 0.05 * out, uv, frame, tag, np.array([640.0, 480.0]))
    (b,) = [b for b in big.tag_scale if b.count]
    assert big.flagged and abs(b.mean_px - 0.05) < 0.005 and "larger" in big.reasons()[0]
    small = corner_bias(noise - 0.01 * out, uv, frame, tag, np.array([640.0, 480.0]))
    assert not small.flagged  # 0.01 px: certainly there, but too small to matter
    assert CornerBias.from_json(big.to_json()) == big


def test_a_radial_bias_is_found_without_tags():
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [1280, 960], (4000, 2))
    rel = uv - [640.0, 480.0]
    r = np.linalg.norm(rel, axis=1, keepdims=True)
    e = rng.normal(0.0, 0.05, uv.shape) + 0.06 * (r / 600.0) * rel / r
    bias = corner_bias(e, uv, np.zeros(4000, int), None, np.array([640.0, 480.0]))
    assert bias.tag_scale == () and bias.flagged
    assert any("outside" in s for s in bias.reasons()) and not bias.radial[0].flagged


def _with_tag_scale_bias(rec: Recording, camera: str, bias_px: float) -> Recording:
    """``rec`` whose corners of ``camera`` are moved ``bias_px`` outward from their tag's centre
    (every tag looks larger by that much, as the edge-line corners did on real images)."""
    cam = rec.cameras[camera]
    o = cam.corners
    uv = o.uv_px.copy()
    key = o.frame_index() * 1000 + o.corner_id // 4
    for k in np.unique(key):
        m = key == k
        if m.sum() == 4:
            d = uv[m] - uv[m].mean(axis=0)
            uv[m] += bias_px * d / np.linalg.norm(d, axis=1, keepdims=True)
    c = CornerObservations.from_frame_index(o.n_frames, o.frame_index(), o.corner_id, uv, o.p_W_m)
    return dc.replace(rec, cameras={**rec.cameras, camera: dc.replace(cam, corners=c)})


def test_cameras_only_reports_a_tag_scale_bias_by_what_it_did_to_the_calibration():
    """With the target's points held nominal: every tag 0.07 px too large is flagged and its
    first-order effect on the focal length matches a refit's (1.05 against 0.97 sigma): a
    warning. 0.5 px moves it by 7 sigma: the self-check fails. Unbiased corners are not flagged.
    By default the target is not released where its corners show such a bias; released anyway,
    the points take up most of the 0.5 px (the focal length moves by 2.3 sigma instead of 7), in
    a way no diagnostic sees any more."""
    from graycal.estimate.cameras_only import CamerasOnlyOptions
    from graycal.estimate.released_target import TargetReleaseOptions

    rec, _ = simulate(APRILGRID.replace(duration_s=20.0), seed=2)
    models = {"cam0": "pinhole-radial"}
    held = CamerasOnlyOptions(target=TargetReleaseOptions(mode="nominal"))
    fair = calibrate_cameras({"cam0": rec.cameras["cam0"]}, models, held, corners_per_tag=4)
    assert fair.calibration.diagnostics.self_check is None
    assert not fair.per_camera["cam0"].corner_bias.flagged
    f0, s0 = fair.calibration.cameras["cam0"].intrinsics[0], fair.calibration.camera_std["cam0"].intrinsics[0]
    moved = {}
    for bias_px, fails in ((0.07, False), (0.5, True)):
        biased = {"cam0": _with_tag_scale_bias(rec, "cam0", bias_px).cameras["cam0"]}
        res = calibrate_cameras(biased, models, held, corners_per_tag=4)
        record, d = res.per_camera["cam0"].corner_bias, res.diagnostics
        moved[bias_px] = abs(res.calibration.cameras["cam0"].intrinsics[0] - f0) / s0
        assert record.flagged and abs(record.shift_sigma - moved[bias_px]) < 0.15 * moved[bias_px] + 0.2, (
            record,
            moved,
        )
        if fails:
            assert not d.self_check.passed and "moved the calibration" in d.self_check.reasons[0]
        else:
            assert d.self_check is None and any("reported, not failed" in w for w in d.warnings)
    res = calibrate_cameras(biased, models, corners_per_tag=4)  # by default: not released
    points = res.diagnostics.target_points
    assert not points.released and "detector bias" in points.held_for
    assert res.calibration.cameras["cam0"].intrinsics[0] == f0 + moved[0.5] * s0 * np.sign(
        res.calibration.cameras["cam0"].intrinsics[0] - f0
    )
    released = calibrate_cameras(
        biased, models, CamerasOnlyOptions(target=TargetReleaseOptions(mode="released")), corners_per_tag=4
    )
    assert abs(released.calibration.cameras["cam0"].intrinsics[0] - f0) / s0 < 0.5 * moved[0.5]


def test_the_camera_imu_refinement_reports_the_bias_and_the_self_check_fails_on_it():
    """A 15-s AprilGrid recording calibrated against the IMU from the data alone: the
    refinement's ``refine_corner_bias`` is clean on the simulated corners; with every tag 0.5 px
    too large it is flagged, moves the calibration beyond 3 sigma and fails the self-check."""
    from graycal.estimate.pipeline import CalibrateOptions, calibrate

    opts = CalibrateOptions(jobs=1)
    sc = APRILGRID.replace(duration_s=15.0, camera=dc.replace(APRILGRID.camera, line_delay_s=41.8e-6))
    rec, _ = simulate(sc, seed=5)
    for bias_px in (0.0, 0.5):
        cal, _ = calibrate(_with_tag_scale_bias(rec, "cam0", bias_px) if bias_px else rec, opts)
        d = cal.diagnostics
        record = d.refinement.refine_corner_bias
        reasons = [r for r in d.self_check.reasons if "corner detector bias" in r]
        assert record.tag_scale and record.radial
        if bias_px:
            assert record.flagged and record.shift_sigma > 3, record
            assert reasons and not d.self_check.passed, d.self_check
        else:
            assert not record.flagged and not reasons, record
