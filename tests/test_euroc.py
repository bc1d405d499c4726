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
    T = {}
    for cam in ("cam0", "cam1"):
        cal, _ = calibrate(rec, CalibrateOptions(camera=cam, **opts), camera_model="pinhole-radtan")
        c = cal.cameras[cam]
        T[cam] = c.T_C_I
        assert abs(c.timeshift_cam_imu_s) < 1e-3  # hardware-synchronised
        assert abs(c.intrinsics[0] / 458.0 - 1) < 0.01
        assert cal.diagnostics["reprojection_rms_px"] < 0.6
    T01 = np.array(yaml.safe_load((root / "config.yaml").read_text())["T_cam0_cam1"]["data"]).reshape(4, 4)
    E = np.linalg.inv(T["cam0"]) @ T01 @ T["cam1"]
    rot_deg = np.rad2deg(np.linalg.norm(so3.log(E[:3, :3])))
    trans_mm = np.linalg.norm(E[:3, 3]) * 1e3
    assert rot_deg < 0.1 and trans_mm < 3.0, (rot_deg, trans_mm)
