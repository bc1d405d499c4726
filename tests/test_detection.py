"""Target detection on rendered images with known corners, and on OpenCV's real chessboards."""

from __future__ import annotations

import dataclasses as dc

import cv2
import numpy as np
import pytest

from graycal.geometry import so3
from graycal.models.camera import make_camera
from graycal.sim.render import RenderOptions, RollingShutterRenderer, plane_hits
from graycal.targets import AprilGrid, Charuco, Checkerboard
from graycal.targets.detect import detect_corners
from graycal.targets.texture import target_texture

CAM = make_camera("pinhole-radial", (700.0, 640.0, 480.0), (0.1, -0.1))
RES = (1280, 960)


def _views(target, n, seed, roll_sigma=0.7, cam=CAM, res=RES, distance_m=(0.6, 1.0)):
    """Static renders of ``target`` from random poses in front of its face, with true corners."""
    rng = np.random.default_rng(seed)
    renderer = RollingShutterRenderer(cam, res, target_texture(target, 0.0004), RenderOptions())
    ids, p_W = target.points_W()
    w, h = target.size_m()
    R0 = np.eye(3) if target.face_z_sign < 0 else np.diag([1.0, -1.0, -1.0])
    for _ in range(n):
        R = R0 @ so3.exp(rng.normal(0.0, 1.0, 3) * np.array([0.35, 0.35, roll_sigma]))
        c = np.array([w / 2, h / 2, 0.0]) + R @ np.array(
            [rng.normal(0, 0.1), rng.normal(0, 0.1), -rng.uniform(*distance_m)]
        )
        img = renderer.render(
            lambda t: (np.repeat(R[None], t.size, 0), np.repeat(c[None], t.size, 0)), 0.0, 0.0, 0.0, rng
        )
        uv, valid = cam.project((p_W - c) @ R)
        inside = valid & (uv[:, 0] > 3) & (uv[:, 0] < res[0] - 4) & (uv[:, 1] > 3) & (uv[:, 1] < res[1] - 4)
        yield img, uv, inside


def _errors(target, views):
    errs, found, visible = [], 0, 0
    for img, uv, inside in views:
        ids, pix = detect_corners(target, img)
        assert np.unique(ids).size == ids.size
        errs.append(np.linalg.norm(pix - uv[ids], axis=1))
        found += ids.size
        visible += int(inside.sum())
    return np.concatenate(errs), found, visible


def test_aprilgrid_rendered_corners_ids_and_subpixel_accuracy():
    t = AprilGrid(6, 6, 0.088, 0.3)
    e, found, visible = _errors(t, _views(t, 4, seed=3))
    assert found >= 0.95 * visible
    # measured: median 0.011 px, 95th percentile 0.044 px (straight edge lines in the distorted
    # image: 0.027 / 0.077); one corner is 1.0 px off with either (view 0, id 126); a wrong id
    # would be >= 10 px off
    assert np.median(e) < 0.02 and np.percentile(e, 95) < 0.06 and e.max() < 1.5, (np.median(e), np.percentile(e, 95))


def test_aprilgrid_corners_under_a_fisheye_lens_are_not_pushed_outward():
    """An equidistant 190-px fisheye bends the tags' sides; straight edge lines put the corners
    0.03-0.23 px outside the true ones (radially, growing toward the border), which moved a
    fisheye calibration's focal length by 23 sigma. The frame's plumb-line map straightens the
    sides first: the radial error averages to zero and the median stays at the pinhole's."""
    cam = make_camera("pinhole-equi", (190.0, 190.0, 254.9, 256.9), (0.0034, 0.0007, -0.0021, 0.0002))
    t = AprilGrid(6, 6, 0.088, 0.3)
    radial, errs, found, visible = [], [], 0, 0
    for img, uv, inside in _views(t, 6, seed=11, cam=cam, res=(512, 512), distance_m=(0.35, 0.6)):
        ids, pix = detect_corners(t, img)
        d, r = pix - uv[ids], uv[ids] - np.array([254.9, 256.9])
        far = np.linalg.norm(r, axis=1) > 60.0
        radial.append(((d * r).sum(axis=1) / np.linalg.norm(r, axis=1))[far])
        errs.append(np.linalg.norm(d, axis=1))
        found, visible = found + ids.size, visible + int(inside.sum())
    radial, errs = np.concatenate(radial), np.concatenate(errs)
    assert found >= 0.85 * visible and radial.size > 300  # the border's most distorted tags are missed
    # measured: -0.006 px and 0.014 px; straight edge lines gave +0.12 px and 0.10 px
    assert abs(radial.mean()) < 0.015 and np.median(errs) < 0.03, (radial.mean(), np.median(errs))


def test_the_batched_homography_check_predicts_what_findhomography_does():
    """The grid check's neighbour homographies, all tags in one batched solve, against one
    ``cv2.findHomography`` per tag on the same refined corners (3 views of the distorted pinhole)."""
    from graycal.targets import aprilgrid as ag

    t = AprilGrid(6, 6, 0.088, 0.3)
    n_checked = 0
    for img, _, _ in _views(t, 3, seed=3):
        det = ag._FrameDetector(t, img, ag.AprilGridDetectOptions())
        seen = {}
        check = det.check
        det.check = lambda found: check(seen.setdefault("found", {k: v.copy() for k, v in found.items()}))
        det.run()
        good = {k: q for k, q in seen["found"].items() if np.isfinite(q).all()}
        tags = list(seen["found"])
        nbs = det.neighbours(tags, good, 1)
        pred = ag._neighbour_predictions(t, tags, nbs, good)
        for i, k in enumerate(tags):
            if len(nbs[i]) < 2:
                assert np.isnan(pred[i]).all()
                continue
            src = np.concatenate([ag._tag_points_W(t, j) for j in nbs[i]])
            H, _ = cv2.findHomography(src, np.concatenate([good[j] for j in nbs[i]]), 0)
            own = cv2.perspectiveTransform(ag._tag_points_W(t, k).reshape(-1, 1, 2), H).reshape(-1, 2)
            np.testing.assert_allclose(pred[i], own, atol=1e-3)
            n_checked += 1
    assert n_checked > 60


def test_checkerboard_rendered_orientation_under_any_roll():
    t = Checkerboard(4, 5, 0.15, 0.15)
    e, found, visible = _errors(t, _views(t, 6, seed=5, roll_sigma=2.0))  # rolls well past 90 deg
    assert found >= 60  # SB needs the whole board; most of the 6 views show it
    assert np.median(e) < 0.1 and e.max() < 0.2


def test_charuco_rendered_corners():
    t = Charuco(7, 5, 0.1, 0.075)
    e, found, visible = _errors(t, _views(t, 3, seed=7))
    assert found >= 0.9 * visible
    assert np.median(e) < 0.1 and e.max() < 0.2


def test_numba_and_numpy_plane_hits_agree():
    from graycal.sim import render

    if not render.HAVE_NUMBA:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(0)
    tex = target_texture(Checkerboard(3, 3, 0.1, 0.1), 0.002)
    rays = rng.normal(size=(7, 9, 3)).astype(np.float32)
    rays[..., 2] = np.abs(rays[..., 2]) + 0.5
    R = so3.exp(rng.normal(0, 0.2, (7, 3)))
    c = np.tile([0.1, 0.1, -0.8], (7, 1)) + rng.normal(0, 0.01, (7, 3))
    col = np.empty((7, 9), np.float32)
    row = np.empty_like(col)
    render._plane_hits_numba(R, c, rays, tex.x0_m, tex.y0_m, tex.m_per_px, col, row)
    col2, row2 = plane_hits(R, c, rays, tex)
    np.testing.assert_allclose(col, col2, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(row, row2, rtol=1e-5, atol=1e-3)


def test_opencv_chessboards_calibrate_to_the_reference_intrinsics(shared_data):
    folder = shared_data / "opencv-chessboard"
    ref = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K_ref = ref.getNode("camera_matrix").mat()
    t = Checkerboard(6, 9, 0.025, 0.025)
    ids_all, p_W = t.points_W()
    obj, img_pts, size = [], [], None
    for f in sorted(folder.glob("left*.jpg")):
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        size = gray.shape[::-1]
        ids, uv = detect_corners(t, gray)
        if ids.size:
            obj.append(p_W[ids].astype(np.float32))
            img_pts.append(uv.astype(np.float32))
    assert len(obj) >= 12
    rms, K, *_ = cv2.calibrateCamera(obj, img_pts, size, None, None, flags=cv2.CALIB_FIX_ASPECT_RATIO)
    assert abs(K[0, 0] / K_ref[0, 0] - 1) < 0.01
    assert rms < 0.5


def test_rendered_rolling_shutter_sequence_detected_and_cached(tmp_path, monkeypatch):
    """simulate --render -> images on disk -> detection (2 processes) recovers the simulated
    corners; a second run reads the cache (in graycal's cache folder: nothing is written into
    the dataset); touching an image invalidates it."""
    monkeypatch.setenv("GRAYCAL_CACHE_DIR", str(tmp_path / "cache"))
    from graycal.data.asl_folder import write_asl_folder
    from graycal.data.readers import read_dataset
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import render_recording, simulate
    from graycal.targets.corner_cache import ensure_corners

    sc = REFERENCE.replace(
        duration_s=1.2,
        target=dc.replace(REFERENCE.target, kind="aprilgrid", rows=6, cols=6, spacing_m=0.088),
        camera=dc.replace(REFERENCE.camera, pixel_noise_std_px=0.0),
        render=dc.replace(REFERENCE.render, supersample=2),
    )
    rec, truth = simulate(sc, seed=1)
    write_asl_folder(render_recording(sc, rec, truth, seed=1), tmp_path / "ds", truth)
    assert not (tmp_path / "ds" / "mav0" / "cam0" / "corners.csv").exists()
    on_disk = read_dataset(tmp_path / "ds")
    got, how, _ = ensure_corners(on_disk, "cam0", on_disk.target, jobs=2)
    assert how == "detected"
    a, b = rec.cameras["cam0"].corners, got.cameras["cam0"].corners
    errs, n_true = [], 0
    for k in range(a.n_frames):
        ia, ua, _ = a.frame(k)
        ib, ub, pb = b.frame(k)
        truth_uv = dict(zip(ia.tolist(), ua))
        assert set(ib.tolist()) <= set(truth_uv)
        errs += [np.linalg.norm(u - truth_uv[int(i)]) for i, u in zip(ib, ub)]
        n_true += ia.size
        np.testing.assert_allclose(pb, rec.target.points_W()[1][ib])
    errs = np.array(errs)
    assert errs.size >= 0.9 * n_true
    assert np.median(errs) < 0.1 and np.percentile(errs, 95) < 0.3
    assert not (tmp_path / "ds" / "mav0" / "cam0" / "corners.csv").exists()
    assert len(list((tmp_path / "cache").glob("*.csv"))) == 1
    again, how, _ = ensure_corners(read_dataset(tmp_path / "ds"), "cam0", on_disk.target)
    assert how == "cached"
    np.testing.assert_array_equal(again.cameras["cam0"].corners.corner_id, b.corner_id)
    first = sorted((tmp_path / "ds" / "mav0" / "cam0" / "data").glob("*.png"))[0]
    cv2.imwrite(str(first), np.full((RES[1], RES[0]), 128, np.uint8))
    _, how, _ = ensure_corners(read_dataset(tmp_path / "ds"), "cam0", on_disk.target)
    assert how == "detected"


def test_on_the_chessboard_corners_opencv_and_we_agree_on_the_focal_length_agrees_to_0p2_percent(shared_data):
    """OpenCV's reference intrinsics of the 13 stills (fx 535.9) come from its own corners
    (findChessboardCorners + cornerSubPix 11x11), 17 of which lie 0.3-6.3 px from ours - where
    its own fit leaves residuals of up to 4.8 px (left02). On the corners both detectors agree on
    (within 0.3 px), OpenCV's pipeline and ours give the same focal length to 0.2 %, and ours
    fits all its corners at half OpenCV's rms (docs/results/opencv-chessboard-reference.md)."""
    folder = shared_data / "opencv-chessboard"
    t = Checkerboard(6, 9, 0.025, 0.025)
    _, p_W = t.points_W()
    grid = np.zeros((54, 3), np.float32)
    grid[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.025
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    sets = {"ours, all": ([], []), "OpenCV's, agreed": ([], []), "ours, agreed": ([], [])}
    n_disputed = 0
    for f in sorted(folder.glob("left*.jpg")):
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(gray, (9, 6))
        ids, uv = detect_corners(t, gray)
        assert ok and ids.size == 54
        cv_uv = cv2.cornerSubPix(gray, c, (11, 11), (-1, -1), criteria).reshape(-1, 2)
        j = np.linalg.norm(uv[:, None] - cv_uv[None], axis=2).argmin(axis=1)  # OpenCV's corner at each of ours
        agree = np.linalg.norm(uv - cv_uv[j], axis=1) <= 0.3
        n_disputed += int(np.sum(~agree))
        for name, obj, img in (
            ("ours, all", p_W[ids], uv),
            ("OpenCV's, agreed", grid[j][agree], cv_uv[j][agree]),
            ("ours, agreed", p_W[ids][agree], uv[agree]),
        ):
            sets[name][0].append(np.asarray(obj, np.float32))
            sets[name][1].append(np.asarray(img, np.float32))

    def fx(obj_img):
        rms, K, *_ = cv2.calibrateCamera(*obj_img, (640, 480), np.eye(3), None, flags=cv2.CALIB_FIX_ASPECT_RATIO)
        return K[0, 0], rms

    (f_all, rms_all), (f_cv, rms_cv), (f_ours, _) = (fx(sets[k]) for k in sets)
    assert 5 <= n_disputed <= 40, n_disputed
    assert abs(f_ours / f_cv - 1) < 0.002 and abs(f_all / f_cv - 1) < 0.002, (f_all, f_ours, f_cv)
    assert rms_all < 0.25 and rms_cv < 0.25, (rms_all, rms_cv)
