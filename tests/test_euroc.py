"""Real data: the EuRoC imu_april corners, cam0-IMU and cam1-IMU calibrated separately with the
default pipeline (no noise values, no motion prior, no robust loss given), the loop closed with
the published stereo transform (the reference text's loop-closing metric)."""

import numpy as np
import pytest
import yaml

from graycal.data.calibration_json import write_calibration
from graycal.data.corner_files import read_corner_folder
from graycal.estimate.pipeline import CalibrateOptions, calibrate
from graycal.geometry import so3
from tests.golden import assert_matches_golden, file_diagnostics

# EuRoC's published camera-IMU calibration (sensor.yaml T_BS of cam0 / cam1 = T_imu_cam); their
# composition reproduces config.yaml's T_cam0_cam1 to 1e-9
T_IMU_CAM = {
    "cam0": [
        0.0148655429818,
        -0.999880929698,
        0.00414029679422,
        -0.0216401454975,
        0.999557249008,
        0.0149672133247,
        0.025715529948,
        -0.064676986768,
        -0.0257744366974,
        0.00375618835797,
        0.999660727178,
        0.00981073058949,
        0,
        0,
        0,
        1,
    ],
    "cam1": [
        0.0125552670891,
        -0.999755099723,
        0.0182237714554,
        -0.0198435579556,
        0.999598781151,
        0.0130119051815,
        0.0251588363115,
        0.0453689425024,
        -0.0253898008918,
        0.0179005838253,
        0.999517347078,
        0.00786212447038,
        0,
        0,
        0,
        1,
    ],
}


def _rot_trans(E):
    return np.rad2deg(np.linalg.norm(so3.log(E[:3, :3]))), np.linalg.norm(E[:3, 3]) * 1e3


@pytest.mark.slow
def test_default_pipeline_closes_the_loop_on_the_real_stereo_rig(shared_data, tmp_path):
    root = shared_data / "euroc-imu-april"
    rec = read_corner_folder(root)
    T01 = np.array(yaml.safe_load((root / "config.yaml").read_text())["T_cam0_cam1"]["data"]).reshape(4, 4)
    T_pub = {k: np.array(v, float).reshape(4, 4) for k, v in T_IMU_CAM.items()}
    np.testing.assert_allclose(np.linalg.inv(T_pub["cam0"]) @ T_pub["cam1"], T01, atol=1e-8)
    T = {}
    for cam in ("cam0", "cam1"):
        cal, _ = calibrate(
            rec,
            CalibrateOptions(camera=cam, fixed=("line_delay_s",)),
            camera_model="pinhole-radtan",
        )
        c, d = cal.cameras[cam], file_diagnostics(cal)
        T[cam] = c.T_C_I
        write_calibration(tmp_path / f"{cam}.json", cal)
        assert_matches_golden(tmp_path / f"{cam}.json", f"euroc-{cam}.json")
        assert d["self_check"]["passed"], d["self_check"]
        assert abs(c.timeshift_cam_imu_s) < 0.5e-3  # hardware-synchronised
        assert abs(c.intrinsics[0] / 458.0 - 1) < 0.01
        for name, g in d["refine_groups"].items():  # the weights fit the refined residuals
            assert 0.95 < g["chi2"] < 1.05, (name, g)
        # identified from the data alone: gyro 1.9e-4 (datasheet-derived 1.7e-4), corners 0.3 px
        assert 1.5e-4 < cal.noise.gyro_noise_density < 2.5e-4 and 1.5e-3 < cal.noise.accel_noise_density < 5e-3
        assert 0.2 < cal.noise.pixel_noise_std_px < 0.45
        assert d["refine_corners_rejected"] < 0.02 * d["refine_corners"]
        # the residuals are correlated over seconds: the 1-sigma include it (docs/method.md §3b)
        inflation = d["refine_sigma_inflation"]
        assert inflation["clusters"] >= 60
        assert min(inflation["factors"][k] for k in ("R_C_I", "t_C_I", "focal", "gyro_scale")) > 3.0, inflation
        assert any("correlated over time" in w for w in d["warnings"])
        # against EuRoC's own calibration: both cameras share an offset that follows our principal
        # point (6 px from the published one; held at the published intrinsics it is 0.19-0.26
        # deg, docs/results/euroc-default-pipeline.md) - bounded so that a regression shows
        rot, trans = _rot_trans(np.linalg.inv(T_pub[cam]) @ np.linalg.inv(c.T_C_I))
        assert rot < 0.8 and trans < 15.0, (cam, rot, trans)
    rot, trans = _rot_trans(np.linalg.inv(T["cam0"]) @ T01 @ T["cam1"])
    assert rot < 0.1 and trans < 3.0, (
        rot,
        trans,
    )  # measured 0.043 deg, 2.6 mm (the goal is 2 mm: docs/results/euroc-default-pipeline.md)


@pytest.mark.slow
def test_both_cameras_in_one_refinement_on_the_real_rig(shared_data, tmp_path):
    """The real stereo rig calibrated jointly (one trajectory, one refinement): both cameras pass
    their self-check, the rig's T_cn_cnm1 is within 0.1 deg / 3 mm of the dataset's T_cam0_cam1
    (measured 0.062 deg / 1.58 mm; the cameras-only calibration of the same corners is 0.032 deg /
    1.64 mm from it: docs/results/euroc-joint.md) and agrees with that cameras-only calibration
    within their 1-sigma; the time delays are those of a hardware-synchronised rig."""
    from graycal.estimate.joint import calibrate_rig

    root = shared_data / "euroc-imu-april"
    rec = read_corner_folder(root)
    T01 = np.array(yaml.safe_load((root / "config.yaml").read_text())["T_cam0_cam1"]["data"]).reshape(4, 4)
    opts = CalibrateOptions(fixed=("line_delay_s",))
    runs = calibrate_rig(rec, ["cam0", "cam1"], opts, camera_model="pinhole-radtan")
    for o in runs:
        write_calibration(tmp_path / f"rig-{o.camera}.json", o.calibration)
        assert_matches_golden(tmp_path / f"rig-{o.camera}.json", f"euroc-rig-{o.camera}.json")
    for cam, cal in ((o.camera, o.calibration) for o in runs):
        d = file_diagnostics(cal)
        assert d["self_check"]["passed"], (cam, d["self_check"])
        assert abs(cal.cameras[cam].timeshift_cam_imu_s) < 0.5e-3
        assert 0.2 < cal.noise.pixel_noise_std_px < 0.45
        (fixed,) = d["fixed_block_checks"]  # --fix line_delay_s: tested, negligible
        assert fixed["block"] == "line_delay_s" and fixed["shift"]["translation_mm"] < 0.5
    (link,) = file_diagnostics(runs[0].calibration)["rig"]["links"]
    rot, trans = _rot_trans(np.array(link["T_cn_cnm1"]) @ T01)
    assert rot < 0.1 and trans < 3.0, (rot, trans)
    assert 0 < max(link["translation_std_m"]) < 2e-3
    # the cameras-only calibration of the same corners agrees within the two 1-sigma combined:
    # the link per axis and every intrinsic (both include the residuals' correlation over time;
    # with white-noise 1-sigma cx alone was 10-20 sigma apart, docs/method.md §3b)
    from graycal.estimate.cameras_only import calibrate_cameras

    cams = calibrate_cameras(rec.cameras, {c: "pinhole-radtan" for c in rec.cameras}, corners_per_tag=4)
    assert "detector bias" in cams.diagnostics.target_points.held_for  # tags 0.16-0.30 px small: not released
    (alone,) = cams.links
    T = np.array(link["T_cn_cnm1"])
    z_rot = so3.log(alone.T[:3, :3].T @ T[:3, :3]) / np.hypot(link["rotation_std_rad"], alone.rotation_std_rad)
    z_t = (T[:3, 3] - alone.T[:3, 3]) / np.hypot(link["translation_std_m"], alone.translation_std_m)
    assert np.all(np.abs(z_rot) < 3.0) and np.all(np.abs(z_t) < 3.0), (z_rot, z_t)
    for cam, cal in ((o.camera, o.calibration) for o in runs):
        s_joint, s_alone = cal.camera_std[cam].intrinsics, cams.calibration.camera_std[cam].intrinsics
        z = (cal.cameras[cam].intrinsics - cams.calibration.cameras[cam].intrinsics) / np.hypot(s_joint, s_alone)
        assert np.all(np.abs(z) < 3.0), (cam, z)


_BLOCK_OF = {
    "rotation_deg": "R_C_I",
    "translation_mm": "t_C_I",
    "timeshift_ms": "timeshift_cam_imu_s",
    "distortion": "distortion",
}


def _block(name: str) -> str:
    """The calibration block of a ``calibration_errors`` name (pinhole: fx, fy, cx, cy)."""
    base, _, index = name.partition("[")
    if base == "intrinsics_px":
        return "focal" if int(index.rstrip("]")) < 2 else "principal_point"
    return _BLOCK_OF.get(base, base)


def halves(rec, camera: str, window_s: float | None = None) -> list:
    """The recording's two halves calibrated with the default pipeline (``window_s``: the
    refinement's ``correlation_window_s``, None for the default)."""
    from dataclasses import replace

    t0, t1 = float(rec.imu.t_s[0]), float(rec.imu.t_s[-1])
    opts = CalibrateOptions(camera=camera, fixed=("line_delay_s",))
    if window_s is not None:
        opts = replace(opts, refine=replace(opts.refine, correlation_window_s=window_s))
    cuts = [(t0, 0.5 * (t0 + t1)), (0.5 * (t0 + t1), t1)]
    return [calibrate(rec.window(a, b), opts, camera_model="pinhole-radtan")[0] for a, b in cuts]


def halves_z(cals: list, camera: str, white: bool = False) -> dict[str, float]:
    """``name -> (v_2 - v_1) / √(σ_1² + σ_2²)`` over the calibration parameters (noise densities
    left out); ``white``: each 1-sigma divided by its block's largest inflation factor (at least
    the white-noise 1-sigma)."""
    from graycal.evaluate.errors import calibration_errors

    factors = [file_diagnostics(c)["refine_sigma_inflation"]["factors"] if white else None for c in cals]
    first = calibration_errors(cals[0], cals[0], camera)
    out = {}
    for name, (v1, v2, s2) in calibration_errors(cals[1], cals[0], camera).items():
        s1 = first[name][2]
        if "noise_density" in name or not (np.isfinite(s1) and np.isfinite(s2)):
            continue
        if white:
            s1, s2 = s1 / factors[0][_block(name)], s2 / factors[1][_block(name)]
        out[name] = (v2 - v1) / np.hypot(s1, s2)
    return out


@pytest.mark.slow
def test_the_two_halves_agree_within_the_reported_1_sigma(shared_data):
    """The recording cut in two halves, each calibrated with the default pipeline: their
    difference over the two 1-sigma combined has an rms near 1 when the 1-sigma are honest.
    With the white-noise 1-sigma it is 21 (measured with ``correlation_window_s=0``); with the
    reported ones 2.4 (docs/results/euroc-sigma-honesty.md)."""
    cals = halves(read_corner_folder(shared_data / "euroc-imu-april"), "cam0")
    z_reported, z_white = (np.array(list(halves_z(cals, "cam0", white).values())) for white in (False, True))
    assert z_reported.size >= 30
    assert np.sqrt(np.mean(z_white**2)) > 10.0
    assert np.sqrt(np.mean(z_reported**2)) < 3.5, z_reported
