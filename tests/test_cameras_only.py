"""Cameras-only calibration (no IMU): simulated synchronised rigs and OpenCV's real chessboard stills."""

import dataclasses as dc
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from graycal.data.calibration_json import read_calibration
from graycal.errors import InsufficientDataError
from graycal.estimate.cameras_only import calibrate_cameras
from graycal.estimate.filter.motion_init import pnp_pose
from graycal.estimate.joint import calibrate_rig
from graycal.estimate.pipeline import CalibrateOptions
from graycal.evaluate.errors import calibration_errors
from graycal.geometry import so3
from graycal.models.camera import make_camera
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
from graycal.targets import Checkerboard
from graycal.targets.detect import detect_corners
from tests.golden import file_diagnostics

# a synchronised global-shutter pair: the reference camera and a pinhole-radtan camera 11 cm beside it
GLOBAL = REFERENCE.replace(camera=dc.replace(REFERENCE.camera, line_delay_s=0.0))
PAIR = (
    dc.replace(
        REFERENCE.stereo,
        camera=dc.replace(
            REFERENCE.stereo.camera,
            line_delay_s=0.0,
            camera_model="pinhole-radtan",
            intrinsics=(705.0, 703.0, 636.0, 484.0),
            distortion=(0.09, -0.08, 1e-4, -2e-4),
        ),
    ),
)


def _z(res, truth) -> np.ndarray:
    """Errors / 1-sigma of every estimated intrinsic and of the link's rotation and translation."""
    z = []
    for c, cam in res.calibration.cameras.items():
        t, s = truth.cameras[c], res.calibration.camera_std[c]
        e = np.r_[cam.intrinsics - t.intrinsics, cam.distortion - t.distortion] / np.r_[s.intrinsics, s.distortion]
        z += list(e[np.isfinite(e)])
    (link,) = res.links
    T = truth.cameras["cam1"].T_C_I @ np.linalg.inv(truth.cameras["cam0"].T_C_I)
    z += list(so3.log(T[:3, :3].T @ link.T[:3, :3]) / link.rotation_std_rad)
    z += list((link.T[:3, 3] - T[:3, 3]) / link.translation_std_m)
    return np.array(z)


def test_simulated_pair_intrinsics_and_link_are_consistent_over_seeds():
    """Four 10-s recordings: every intrinsic and the link within 3.5 sigma, and the normalised
    squared errors average about 1 (17 per seed; measured 1.03 over 12 seeds of 20 s)."""
    Z = []
    for seed in range(4):
        rec, truth = simulate(GLOBAL.replace(duration_s=10.0), seed=seed, rig=PAIR)
        res = calibrate_cameras(rec.cameras, {c: rec.cameras[c].camera_model for c in rec.cameras})
        assert res.per_camera["cam1"].frames > 200 and 0.9 < res.per_camera["cam1"].pixel_noise_px < 1.1
        factors = file_diagnostics(res.calibration)["sigma_inflation"]["factors"]
        assert max(max(v.values()) for v in factors.values()) < 1.5  # white errors: (almost) no inflation
        Z.append(_z(res, truth))
    Z = np.array(Z)
    assert np.abs(Z).max() < 3.5, np.abs(Z).max(axis=0)
    assert 0.5 < np.mean(Z**2) < 1.6, np.mean(Z**2)


def test_any_lens_block_can_be_held_and_nothing_else():
    """The cameras-only calibration holds the lens blocks of the block table (here the focal
    length: no 1-sigma, the principal point and distortion estimated within 3.5 sigma), and a
    block it does not estimate is an input error naming ``fixed``."""
    from graycal.errors import InputError
    from graycal.estimate.cameras_only import CamerasOnlyOptions

    rec, truth = simulate(GLOBAL.replace(duration_s=6.0), seed=1)
    cams, models = {"cam0": rec.cameras["cam0"]}, {"cam0": "pinhole-radial"}
    res = calibrate_cameras(cams, models, CamerasOnlyOptions(fixed=("focal",)))
    cam, s, t = res.calibration.cameras["cam0"], res.calibration.camera_std["cam0"], truth.cameras["cam0"]
    k = len(cam.intrinsics) - 2
    assert np.all(np.isnan(s.intrinsics[:k])) and np.all(np.isfinite(s.intrinsics[k:])), s.intrinsics
    assert np.all(np.abs(cam.intrinsics[k:] - t.intrinsics[k:]) < 3.5 * s.intrinsics[k:])
    for bad in (("t_C_I",), ("focl",)):
        with pytest.raises(InputError, match="fixed"):
            calibrate_cameras(cams, models, CamerasOnlyOptions(fixed=bad))


def test_unsynchronised_cameras_are_an_error_naming_the_camera():
    rec, _ = simulate(GLOBAL.replace(duration_s=4.0), seed=0, rig=PAIR)
    streams = dict(rec.cameras)
    streams["cam1"] = dc.replace(streams["cam1"], t_s=streams["cam1"].t_s + 0.013)  # free-running, 13 ms apart
    with pytest.raises(InsufficientDataError, match="cam1.*synchronised"):
        calibrate_cameras(streams, {c: streams[c].camera_model for c in streams})


@pytest.mark.slow
def test_cameras_only_result_starts_the_joint_camera_imu_calibration():
    rec, truth = simulate(GLOBAL.replace(duration_s=15.0), seed=2, rig=PAIR)
    res = calibrate_cameras(rec.cameras, {c: rec.cameras[c].camera_model for c in rec.cameras})
    opts = CalibrateOptions(jobs=1, fixed=("line_delay_s",))
    runs = calibrate_rig(rec, ["cam0", "cam1"], opts, initial=res.calibration)
    for cam, cal in ((o.camera, o.calibration) for o in runs):
        d = file_diagnostics(cal)
        assert d["initialisation"]["from"] == "--initial" and d["self_check"]["passed"], d["self_check"]
        z = {k: abs(e - t) / s for k, (t, e, s) in calibration_errors(cal, truth, cam).items() if s > 0}
        assert max(z.values()) < 3.5, (cam, max(z, key=z.get), max(z.values()))


def test_chessboard_stills_agree_with_opencvs_reference(shared_data, tmp_path):
    """13 real stills: graycal calibrate-cameras writes the camchain; its intrinsics are within
    1 % (focal) and 3 px (principal point) of OpenCV's reference file, which explains the same
    corners to its own reprojection noise - so the two lenses agree as far as these images tell."""
    folder = shared_data / "opencv-chessboard"
    target = tmp_path / "target.yaml"
    target.write_text(
        "target_type: checkerboard\ntargetCols: 9\ntargetRows: 6\nrowSpacingMeters: 0.025\ncolSpacingMeters: 0.025\n"
    )
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "graycal.cli",
        "calibrate-cameras",
        str(folder),
        "--target",
        str(target),
        "--out",
        str(out),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert {p.name for p in out.iterdir()} >= {"camchain.yaml", "calibration.json"}
    assert "T_cam_imu" not in (out / "camchain.yaml").read_text()
    cal = read_calibration(out / "calibration.json")
    c = cal.cameras["cam0"]
    ref = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K, D = ref.getNode("camera_matrix").mat(), ref.getNode("distortion_coefficients").mat()
    noise = ref.getNode("avg_reprojection_error").real()
    assert abs(c.intrinsics[0] / K[0, 0] - 1) < 0.01 and abs(c.intrinsics[1] / K[1, 1] - 1) < 0.01
    assert np.all(np.abs(c.intrinsics[2:] - [K[0, 2], K[1, 2]]) < 3.0)
    per = file_diagnostics(cal)["per_camera"]["cam0"]
    assert per["frames"] >= 12 and per["reprojection_rms_px"] < noise
    # the reference intrinsics on the same corners (a PnP pose per view), and ours
    board = Checkerboard(6, 9, 0.025, 0.025)
    _, p_W = board.points_W()
    ours = make_camera(c.camera_model, c.intrinsics, c.distortion)
    r_ref, r_our = [], []
    for f in sorted(folder.glob("left*.jpg")):
        ids, uv = detect_corners(board, cv2.imread(str(f), cv2.IMREAD_GRAYSCALE))
        if ids.size:
            _, rv, tv = cv2.solvePnP(p_W[ids], uv, K, D)
            r_ref.append(cv2.projectPoints(p_W[ids], rv, tv, K, D)[0].reshape(-1, 2) - uv)
            R, t, _ = pnp_pose(ours, p_W[ids], uv)
            r_our.append(ours.project(p_W[ids] @ R.T + t)[0] - uv)
    rms_ref, rms_our = (float(np.sqrt(np.mean(np.concatenate(r) ** 2))) for r in (r_ref, r_our))
    assert rms_ref < noise and rms_our < noise and abs(rms_ref - rms_our) < 0.05, (rms_ref, rms_our)


def test_calibrate_cameras_bad_input_is_one_line_and_exit_2(shared_data, tmp_path):
    def run(*args):
        r = subprocess.run(
            [sys.executable, "-m", "graycal.cli", "calibrate-cameras", *map(str, args)], capture_output=True, text=True
        )
        return r.returncode, r.stderr.strip().splitlines()

    stills = shared_data / "opencv-chessboard"
    for args, word in (
        ((tmp_path / "nothing", "--out", tmp_path / "o1"), "not found"),
        ((stills, "--out", tmp_path / "o2"), "--target"),
        ((stills, "--max-epochs", "1", "--out", tmp_path / "o3"), "--max-epochs"),
        ((stills, "--fix", "t_C_I", "--out", tmp_path / "o4"), "--fix"),
        ((stills, "--fix", "focl", "--out", tmp_path / "o5"), "--fix"),
        ((stills, "--target-points", "relased", "--out", tmp_path / "o6"), "--target-points"),
    ):
        code, lines = run(*args)
        assert code == 2 and len(lines) == 1 and word in lines[0], (args, code, lines)
        assert not Path(args[-1]).exists()


def test_three_cameras_at_different_rates_share_the_epochs_they_have_in_common():
    """The three-camera rig (25, 20, 30 Hz: one frame in five of camera 0 is shared with camera 1):
    the epochs seen by several cameras are kept first when subsampling, every intrinsic is within
    3.5 sigma - camera 0's too, although its rolling shutter is not modelled (measured up to 2.5)."""
    from tests.test_joint import RIG3

    rec, truth = simulate(REFERENCE.replace(duration_s=20.0), seed=0, rig=RIG3)
    res = calibrate_cameras(rec.cameras, {c: rec.cameras[c].camera_model for c in rec.cameras})
    assert [(k.camera, k.previous) for k in res.links] == [("cam1", "cam0"), ("cam2", "cam1")]
    for c, cam in res.calibration.cameras.items():
        t, s = truth.cameras[c], res.calibration.camera_std[c]
        e = np.r_[cam.intrinsics - t.intrinsics, cam.distortion - t.distortion] / np.r_[s.intrinsics, s.distortion]
        assert np.nanmax(np.abs(e)) < 3.5, (c, e)
