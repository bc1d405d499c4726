"""Real data: the EuRoC imu_april corners, cam0-IMU and cam1-IMU calibrated separately, the
loop closed with the published stereo transform (the reference text's loop-closing metric)."""

import numpy as np
import pytest
import yaml

from graycal.data.corner_files import read_corner_folder
from graycal.estimate.calib_filter import MotionPrior
from graycal.estimate.pipeline import CalibrateOptions, calibrate
from graycal.geometry import so3
from graycal.models.params import NoiseParams


@pytest.mark.slow
def test_loop_closes_on_the_real_stereo_rig(shared_data):
    root = shared_data / "euroc-imu-april"
    rec = read_corner_folder(root)
    # datasheet-level noise (the config's sigma_a_c, sigma_g_c), a loose hand-held motion prior
    opts = dict(fixed=("line_delay_s",), noise=NoiseParams(0.002, 1.7e-4), motion=MotionPrior(1000.0, 1000.0))
    T, T_filter = {}, {}
    for cam in ("cam0", "cam1"):
        cal, _ = calibrate(rec, CalibrateOptions(camera=cam, **opts), camera_model="pinhole-radtan")
        c, d = cal.cameras[cam], cal.diagnostics
        T[cam] = c.T_C_I
        T_filter[cam] = np.array(d["filter_estimate"]["cameras"][cam]["T_cam_imu"])
        assert d["stages"] == ["filter", "refinement"]
        assert abs(c.timeshift_cam_imu_s) < 1e-3  # hardware-synchronised
        assert abs(c.intrinsics[0] / 458.0 - 1) < 0.01
        assert d["reprojection_rms_px"] < 0.6
        assert d["corners_gated"] < 0.01 * d["corners_used"]  # the filter keeps the target through the 1.2-s gap at 56 s
        assert d["refine_knots_per_second"] == 100.0  # half the 200-Hz IMU rate
        assert 0.4 < d["refine_gyro_chi2_per_axis"] < 1.5 and 0.4 < d["refine_accel_chi2_per_axis"] < 1.5  # the spline follows the IMU
    T01 = np.array(yaml.safe_load((root / "config.yaml").read_text())["T_cam0_cam1"]["data"]).reshape(4, 4)

    def loop(T):
        E = np.linalg.inv(T["cam0"]) @ T01 @ T["cam1"]
        return np.rad2deg(np.linalg.norm(so3.log(E[:3, :3]))), np.linalg.norm(E[:3, 3]) * 1e3

    rot_f, trans_f = loop(T_filter)
    assert rot_f < 0.1 and trans_f < 3.5, (rot_f, trans_f)  # measured 0.05 deg, 2.8 mm
    # the refinement closes the loop less well on this recording (measured 0.31 deg, 3.2 mm; see
    # docs/method.md section 3, "On EuRoC the refinement is worse"): bounded so a regression shows
    rot_r, trans_r = loop(T)
    assert rot_r < 0.4 and trans_r < 4.5, (rot_r, trans_r)
