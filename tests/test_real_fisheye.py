"""Real images of a 195-deg fisheye filming a printed Kalibr AprilGrid (40 frames of TUM VI's
``calib-imu1`` camera 1, ``tests/data/tumvi-cam1-40``): a cameras-only calibration from an ASL
folder with no IMU agrees with Kalibr's on these images and with the official calibration."""

from __future__ import annotations

import filecmp
import shutil
import subprocess
import sys
from pathlib import Path

from graycal.data.calibration_json import read_calibration
from graycal.evaluate.model_difference import model_difference_px
from tests.golden import assert_matches_golden, file_diagnostics

DATA = Path(__file__).resolve().parent / "data" / "tumvi-cam1-40"
RES = (512, 512)
# pinhole-equi [fx, fy, cx, cy], [k1..k4]
OFFICIAL = ("pinhole-equi", [190.4424, 190.4344, 252.5995, 254.9172], [0.003400, 0.001766, -0.002663, 0.000330])
KALIBR_HERE = ("pinhole-equi", [190.8178, 190.8211, 252.3754, 254.7561], [-0.000262, 0.007068, -0.005457, 0.000935])
KALIBR_STEREO_FX = 190.6097


def test_the_metric_reproduces_the_published_model_differences():
    assert abs(model_difference_px(KALIBR_HERE, OFFICIAL, RES) - 0.334) < 0.001
    assert abs(model_difference_px(KALIBR_HERE, OFFICIAL, RES, 90.0) - 0.58) < 0.005
    assert model_difference_px(OFFICIAL, OFFICIAL, RES) < 1e-9


def _calibrate(tmp_path, *options: str):
    ds = tmp_path / "tumvi"
    if not ds.exists():
        shutil.copytree(DATA, ds)
    assert not (ds / "mav0" / "imu0").exists()
    out = tmp_path / ("out" + "".join(options))
    cmd = [sys.executable, "-m", "graycal.cli", "calibrate-cameras", str(ds), "--camera-model", "pinhole-equi"]
    r = subprocess.run(cmd + [*options, "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return ds, out, " ".join((r.stdout + r.stderr).split())  # the console's lines, unwrapped


def test_real_fisheye_cameras_only_agrees_with_the_official_calibration(tmp_path):
    """By default the printed target's corners are released: their offsets from the
    specification (tenths of a millimetre in the plane, up to 1.6 mm out of it) are what held
    the lens away from the official calibration, which other recordings of the rig gave."""
    ds, out, console = _calibrate(tmp_path)
    assert "target corners released (144)" in console
    cal = read_calibration(out / "calibration.json")
    points = file_diagnostics(cal)["target_points"]
    assert points["released"] and len(points["points"]["points_m"]) == 144
    assert 0.1 < points["points"]["rms_in_plane_mm"] < 0.5 and 0.2 < points["points"]["rms_normal_mm"] < 1.0
    c = cal.cameras["cam1"]
    ours = (c.camera_model, c.intrinsics, c.distortion)
    # measured: fx 190.15, 0.142 px from the official model (Kalibr's on all 1038 frames: 0.334;
    # ours with the nominal target 0.442)
    assert abs(c.intrinsics[0] - OFFICIAL[1][0]) < 0.4, c.intrinsics
    assert model_difference_px(ours, OFFICIAL, RES) < 0.2
    # the lens is not symmetric about its principal point (measured on all 1038 frames: p1 6.8e-4,
    # p2 3.0e-4, 0.12 px rms; the rendered twin of the same views: 0.002 px, not flagged)
    symmetry = file_diagnostics(cal)["per_camera"]["cam1"]["lens_symmetry"]
    assert symmetry["flagged"] and 4e-4 < symmetry["p1"] < 1e-3 and 1e-4 < symmetry["p2"] < 5e-4, symmetry
    assert "not radially symmetric about its principal point" in console
    assert_matches_golden(out / "calibration.json", "tumvi-cam1-40-cameras-only.json")
    assert not filecmp.dircmp(DATA / "mav0" / "cam1" / "data", ds / "mav0" / "cam1" / "data").diff_files
    files = lambda root: sorted(str(p.relative_to(root)) for p in root.rglob("*"))  # noqa: E731
    assert files(ds) == files(DATA)  # nothing written into the user's dataset (no corner cache there)


def test_real_fisheye_with_the_nominal_target_agrees_with_kalibr(tmp_path):
    """With the target's points held as specified (what Kalibr assumes) the lens is Kalibr's on
    these images."""
    _, out, console = _calibrate(tmp_path, "--target-points", "nominal")
    assert "target corners held as specified" in console
    cal = read_calibration(out / "calibration.json")
    assert not file_diagnostics(cal)["target_points"]["released"]
    c = cal.cameras["cam1"]
    ours = (c.camera_model, c.intrinsics, c.distortion)
    # measured: fx 190.82 (Kalibr 190.61-190.82), 0.116 px from Kalibr's model of these images,
    # 0.442 px from the official one (Kalibr's: 0.334)
    kalibr_mean_fx = 0.5 * (KALIBR_HERE[1][0] + KALIBR_STEREO_FX)
    assert abs(c.intrinsics[0] - kalibr_mean_fx) < 0.3, c.intrinsics
    assert model_difference_px(ours, KALIBR_HERE, RES) < 0.2
    assert model_difference_px(ours, OFFICIAL, RES) < 0.5
