"""Joint calibration of multi-camera rigs (one trajectory, one refinement) on simulated rigs."""

from dataclasses import replace

import numpy as np
import pytest

from graycal.data.calibration_json import calibration_from_dict, calibration_to_dict
from graycal.data.kalibr_yaml import camchain_dict
from graycal.estimate.joint import calibrate_rig
from graycal.estimate.pipeline import CalibrateOptions, calibrate
from graycal.evaluate.errors import calibration_errors
from graycal.geometry import so3
from graycal.sim.scenario import REFERENCE, CameraScenario, StereoScenario
from graycal.sim.simulate import simulate
from graycal.workflow import CameraRun, merge
from tests.golden import file_diagnostics

OPTIONS = CalibrateOptions(jobs=1)
# cameras 1 and 2 of the three-camera rig: a global-shutter pinhole-radtan VGA-wide camera at 20 Hz and a
# global-shutter fisheye (pinhole-equi) at 30 Hz, 8 ms later than camera 0 (the reference camera, 25 Hz)
RIG3 = (
    StereoScenario(
        rotation_euler_xyz_deg=(1.0, 4.0, -0.5),
        translation_m=(0.08, 0.01, 0.0),
        camera=CameraScenario(
            "pinhole-radtan", (752, 480), (458.0, 457.0, 370.0, 245.0), (-0.28, 0.07, 2e-4, 1e-4), 0.0
        ),
        rate_hz=20.0,
    ),
    StereoScenario(
        rotation_euler_xyz_deg=(-3.0, -6.0, 2.0),
        translation_m=(-0.06, 0.03, 0.01),
        camera=CameraScenario(
            "pinhole-equi", (640, 512), (300.0, 301.0, 322.0, 254.0), (0.01, -0.02, 0.004, -0.001), 0.0
        ),
        rate_hz=30.0,
        timeshift_offset_s=0.008,
    ),
)


def _worst(cal, truth, cam):
    """The largest |error| / sigma over a camera's and the IMU's parameters."""
    z = {k: abs(e - tr) / sd for k, (tr, e, sd) in calibration_errors(cal, truth, cam).items() if sd > 0}
    k = max(z, key=z.get)
    return k, z[k]


def _link_error(T, truth, cam, prev):
    """Rotation (right-perturbation vector) and translation error of ``T_cn_cnm1``."""
    T_true = truth.cameras[cam].T_C_I @ np.linalg.inv(truth.cameras[prev].T_C_I)
    return so3.log(T_true[:3, :3].T @ T[:3, :3]), T[:3, 3] - T_true[:3, 3]


@pytest.fixture(scope="module")
def stereo():
    """The reference scenario with its second camera, 20 s; the principal points estimated
    (camera 1's is 4 px off the image centre, where pinhole-radial would hold it by default)."""
    rec, truth = simulate(REFERENCE.replace(duration_s=20.0), seed=3, stereo=True)
    opts = CalibrateOptions(jobs=1, fixed=())
    return rec, truth, opts, calibrate_rig(rec, ["cam0", "cam1"], opts)


def test_cameras_side_by_side_give_the_serial_result(stereo):
    """``jobs=2`` runs camera 1's filters in a forked worker (``camera_pool``): the same numbers."""
    rec, truth, opts, runs = stereo
    par = calibrate_rig(rec, ["cam0", "cam1"], replace(opts, jobs=2))
    for (cam, cal), (cam_p, cal_p) in (
        ((a.camera, a.calibration), (b.camera, b.calibration)) for a, b in zip(runs, par)
    ):
        assert cam == cam_p
        np.testing.assert_array_equal(cal_p.cameras[cam].T_C_I, cal.cameras[cam].T_C_I)
        np.testing.assert_array_equal(cal_p.cameras[cam].intrinsics, cal.cameras[cam].intrinsics)
        assert cal_p.cameras[cam].timeshift_cam_imu_s == cal.cameras[cam].timeshift_cam_imu_s
        np.testing.assert_array_equal(cal_p.camera_std[cam].rotation_rad, cal.camera_std[cam].rotation_rad)
        assert file_diagnostics(cal_p)["self_check"] == file_diagnostics(cal)["self_check"]
    assert file_diagnostics(par[0].calibration)["rig"]["links"] == file_diagnostics(runs[0].calibration)["rig"]["links"]


def test_joint_stereo_is_within_its_sigma_and_its_link_beats_the_separate_pair(stereo):
    rec, truth, opts, runs = stereo
    for cam, cal in ((o.camera, o.calibration) for o in runs):
        d = file_diagnostics(cal)
        assert d["stages"] == ["filter", "joint refinement"]
        assert d["self_check"]["passed"], d["self_check"]
        name, z = _worst(cal, truth, cam)
        assert z < 3.5, (cam, name, z)
        assert set(d["refine_groups"]) == {f"corners/{cam}", "gyro", "accel"}
        assert 0.9 < cal.noise.pixel_noise_std_px < 1.1  # each camera's own corner noise (simulated: 1 px)
    # one IMU for all cameras
    np.testing.assert_array_equal(runs[0].calibration.imu.gyroscope.scale, runs[1].calibration.imu.gyroscope.scale)
    (link,) = file_diagnostics(runs[0].calibration)["rig"]["links"]
    assert (link["camera"], link["previous"]) == ("cam1", "cam0")
    d_rot, d_t = _link_error(np.array(link["T_cn_cnm1"]), truth, "cam1", "cam0")
    assert np.all(np.abs(d_rot) < 3.5 * np.array(link["rotation_std_rad"])), (d_rot, link)
    assert np.all(np.abs(d_t) < 3.5 * np.array(link["translation_std_m"])), (d_t, link)
    # the link's 1-sigma is the joint covariance's, far below the two camera-IMU transforms' own
    s1 = runs[1].calibration.camera_std["cam1"]
    assert np.all(np.array(link["translation_std_m"]) < 0.5 * s1.translation_m)
    np.testing.assert_allclose(s1.T_cn_cnm1_translation_m, link["translation_std_m"])
    # calibrated separately, each camera's T_C_I error enters the pair's in full
    sep = {cam: calibrate(rec, replace(opts, camera=cam))[0] for cam in ("cam0", "cam1")}
    T_sep = sep["cam1"].cameras["cam1"].T_C_I @ np.linalg.inv(sep["cam0"].cameras["cam0"].T_C_I)
    s_rot, s_t = _link_error(T_sep, truth, "cam1", "cam0")
    assert np.linalg.norm(d_t) <= np.linalg.norm(s_t) and np.linalg.norm(d_rot) <= np.linalg.norm(s_rot), (
        d_t,
        s_t,
        d_rot,
        s_rot,
    )


def test_the_link_and_its_sigma_reach_calibration_json_and_the_camchain(stereo):
    _, _, _, runs = stereo
    merged = merge([CameraRun(o.camera, o.calibration, o.filter, "given") for o in runs])
    back = calibration_from_dict(calibration_to_dict(merged))
    (link,) = file_diagnostics(merged)["rig"]["links"]
    np.testing.assert_allclose(back.camera_std["cam1"].T_cn_cnm1_rotation_rad, link["rotation_std_rad"])
    assert back.camera_std["cam0"].T_cn_cnm1_rotation_rad is None
    chain = camchain_dict(back.cameras)
    np.testing.assert_allclose(np.array(chain["cam1"]["T_cn_cnm1"]), np.array(link["T_cn_cnm1"]), atol=1e-12)


@pytest.mark.slow
def test_three_camera_rig_with_different_models_rates_and_one_rolling_shutter():
    """Camera 0: the reference rolling-shutter pinhole-radial camera (25 Hz); camera 1: a global-
    shutter pinhole-radtan VGA-wide camera at 20 Hz; camera 2: a global-shutter fisheye
    (pinhole-equi) at 30 Hz, 8 ms later than camera 0. Default options."""
    rec, truth = simulate(REFERENCE.replace(duration_s=20.0), seed=6, rig=RIG3)
    assert [rec.cameras[c].t_s.size for c in ("cam0", "cam1", "cam2")][1:] == [
        pytest.approx(20 * 20, abs=3),
        pytest.approx(30 * 20, abs=3),
    ]
    runs = calibrate_rig(rec, ["cam0", "cam1", "cam2"], OPTIONS)
    for cam, cal in ((o.camera, o.calibration) for o in runs):
        assert file_diagnostics(cal)["self_check"]["passed"], (cam, file_diagnostics(cal)["self_check"])
        name, z = _worst(cal, truth, cam)
        assert z < 3.5, (cam, name, z)
    assert (
        abs(
            runs[2].calibration.cameras["cam2"].timeshift_cam_imu_s
            - runs[0].calibration.cameras["cam0"].timeshift_cam_imu_s
            - 0.008
        )
        < 1e-3
    )
    links = file_diagnostics(runs[0].calibration)["rig"]["links"]
    assert [(k["camera"], k["previous"]) for k in links] == [("cam1", "cam0"), ("cam2", "cam1")]
    for k in links:
        d_rot, d_t = _link_error(np.array(k["T_cn_cnm1"]), truth, k["camera"], k["previous"])
        assert np.all(np.abs(d_rot) < 3.5 * np.array(k["rotation_std_rad"])), (k["camera"], d_rot)
        assert np.all(np.abs(d_t) < 3.5 * np.array(k["translation_std_m"])), (k["camera"], d_t)


@pytest.mark.slow
def test_cli_calibrates_a_stereo_recording_jointly_and_flags_a_wrongly_fixed_principal_point(tmp_path):
    """``graycal simulate --stereo`` then ``graycal calibrate``: camera 1's principal point is 4 px
    off the centre where pinhole-radial holds it by default - exit 3 naming the block; with
    ``--fix none`` the joint result passes and carries the link's 1-sigma in every output;
    ``--separate`` calibrates the cameras one by one (no rig)."""
    import json
    import subprocess
    import sys

    import yaml

    def run(*args):
        return subprocess.run([sys.executable, "-m", "graycal.cli", *map(str, args)], capture_output=True, text=True)

    sc = tmp_path / "short.yaml"
    sc.write_text("name: stereo-15s\nduration_s: 15.0\n")
    data = tmp_path / "data"
    assert run("simulate", "--out", data, "--scenario", sc, "--stereo", "--seed", "2").returncode == 0
    r = run("calibrate", data, "--out", tmp_path / "default")
    assert r.returncode == 3 and "cam1: the data contradict the fixed principal_point" in r.stdout + r.stderr, r.stdout
    r = run("calibrate", data, "--out", tmp_path / "joint", "--fix", "none")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "rig cam0 -> cam1" in r.stdout + r.stderr
    d = json.loads((tmp_path / "joint" / "calibration.json").read_text())
    assert d["cameras"]["cam1"]["std"]["T_cn_cnm1"]["translation_m"][0] > 0
    assert d["diagnostics"]["rig"]["links"][0]["camera"] == "cam1"
    chain = yaml.safe_load((tmp_path / "joint" / "camchain-imucam.yaml").read_text())
    assert np.allclose(chain["cam1"]["T_cn_cnm1"], d["diagnostics"]["rig"]["links"][0]["T_cn_cnm1"])
    assert "<h2>Rig (joint calibration, 2 cameras)</h2>" in (tmp_path / "joint" / "report.html").read_text()
    r = run("calibrate", data, "--out", tmp_path / "separate", "--fix", "none", "--separate")
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads((tmp_path / "separate" / "calibration.json").read_text())
    assert "rig" not in d["diagnostics"] and d["diagnostics"]["per_camera"]["cam1"]["stages"][-1] == "refinement"
