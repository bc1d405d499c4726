"""Real data: the EuRoC imu_april corners, cam0-IMU and cam1-IMU calibrated separately with the
default pipeline (no noise values, no motion prior, no robust loss given), the loop closed with
the published stereo transform (the reference text's loop-closing metric)."""

import numpy as np
import pytest
import yaml

from graycal.data.corner_files import read_corner_folder
from graycal.estimate.batch.refine import VCE_GROUPS
from graycal.estimate.pipeline import CalibrateOptions, calibrate
from graycal.geometry import so3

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
def test_default_pipeline_closes_the_loop_on_the_real_stereo_rig(shared_data):
    root = shared_data / "euroc-imu-april"
    rec = read_corner_folder(root)
    T01 = np.array(yaml.safe_load((root / "config.yaml").read_text())["T_cam0_cam1"]["data"]).reshape(4, 4)
    T_pub = {k: np.array(v, float).reshape(4, 4) for k, v in T_IMU_CAM.items()}
    np.testing.assert_allclose(np.linalg.inv(T_pub["cam0"]) @ T_pub["cam1"], T01, atol=1e-8)
    T = {}
    for cam in ("cam0", "cam1"):
        cal, _ = calibrate(
            rec,
            CalibrateOptions(camera=cam, fixed=("line_delay_s",), variance_components=VCE_GROUPS),
            camera_model="pinhole-radtan",
        )
        c, d = cal.cameras[cam], cal.diagnostics
        T[cam] = c.T_C_I
        assert d["self_check"]["passed"], d["self_check"]
        assert abs(c.timeshift_cam_imu_s) < 0.5e-3  # hardware-synchronised
        assert abs(c.intrinsics[0] / 458.0 - 1) < 0.01
        for name, g in d["refine_groups"].items():  # the weights fit the refined residuals
            assert 0.95 < g["chi2"] < 1.05, (name, g)
        # identified from the data alone: gyro 1.9e-4 (datasheet-derived 1.7e-4), corners 0.3 px
        assert 1.5e-4 < cal.noise.gyro_noise_density < 2.5e-4 and 1.5e-3 < cal.noise.accel_noise_density < 5e-3
        assert 0.2 < cal.noise.pixel_noise_std_px < 0.45
        assert d["refine_corners_rejected"] < 0.02 * d["refine_corners"]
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
def test_both_cameras_in_one_refinement_on_the_real_rig(shared_data):
    """The real stereo rig calibrated jointly (one trajectory, one refinement): both cameras pass
    their self-check, the rig's T_cn_cnm1 is within 0.1 deg / 3 mm of the dataset's T_cam0_cam1
    (measured 0.062 deg / 1.58 mm; the cameras-only calibration of the same corners is 0.065 deg /
    1.44 mm from it: docs/results/euroc-joint.md) and its reported 1-sigma is in calibration
    units (sub-mm), the time delays are those of a hardware-synchronised rig."""
    from graycal.estimate.joint import calibrate_rig

    root = shared_data / "euroc-imu-april"
    rec = read_corner_folder(root)
    T01 = np.array(yaml.safe_load((root / "config.yaml").read_text())["T_cam0_cam1"]["data"]).reshape(4, 4)
    opts = CalibrateOptions(fixed=("line_delay_s",), variance_components=VCE_GROUPS)
    runs = calibrate_rig(rec, ["cam0", "cam1"], opts, camera_model="pinhole-radtan")
    for cam, cal, _ in runs:
        d = cal.diagnostics
        assert d["self_check"]["passed"], (cam, d["self_check"])
        assert abs(cal.cameras[cam].timeshift_cam_imu_s) < 0.5e-3
        assert 0.2 < cal.noise.pixel_noise_std_px < 0.45
        (fixed,) = d["fixed_block_checks"]  # --fix line_delay_s: tested, negligible
        assert fixed["block"] == "line_delay_s" and fixed["shift"]["translation_mm"] < 0.5
    (link,) = runs[0][1].diagnostics["rig"]["links"]
    rot, trans = _rot_trans(np.array(link["T_cn_cnm1"]) @ T01)
    assert rot < 0.1 and trans < 3.0, (rot, trans)
    assert 0 < max(link["translation_std_m"]) < 1e-3
