"""The files for other tools load in those tools' readers, and the calibration they carry
corrects a raw sample as ours does: OpenVINS (OpenCV FileStorage, its rpng IMU model),
Kalibr (yaml), Basalt (json, its lower-triangular accelerometer and full gyro matrices)."""

import json

import cv2
import numpy as np
import pytest
import yaml

from graycal.data.kalibr_yaml import camera_overlaps, read_camchain, write_camchain
from graycal.data.vio_exports import basalt_unsupported, write_basalt_calibration, write_openvins_imu_chain
from graycal.geometry import make_transform, so3
from graycal.models.imu import TriadIntrinsics, correct_triad
from graycal.models.params import CameraCalibration, ImuCalibration, NoiseParams
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate

IMU = ImuCalibration(
    TriadIntrinsics(np.array([1.02, 0.97, 1.01]), np.array([0.012, -0.02, 0.008]), np.array([0.1, -0.2, 0.05])),
    TriadIntrinsics(np.array([0.99, 1.03, 1.005]), np.array([-0.01, 0.015, 0.02]), np.array([0.01, 0.02, -0.03])),
)
NOISE = NoiseParams(0.02, 2e-4, accel_random_walk=3e-3, gyro_random_walk=2e-5)


def _fisheye(name_seed: int) -> CameraCalibration:
    rng = np.random.default_rng(name_seed)
    return CameraCalibration(
        "pinhole-equi",
        (512, 512),
        np.array([190.7, 190.6, 252.3, 254.7]),
        np.array([0.003, 0.0018, -0.0027, 0.0003]),
        make_transform(so3.exp(rng.normal(size=3)), rng.normal(0, 0.05, 3)),
        0.0012 * name_seed,
        0.0,
    )


def _cv_matrix(node) -> np.ndarray:
    return np.array([[node.at(r).at(c).real() for c in range(node.at(r).size())] for r in range(node.size())])


def test_openvins_reads_the_imu_chain_and_corrects_a_raw_sample_as_we_do(tmp_path):
    path = tmp_path / "kalibr_imu_chain.yaml"
    write_openvins_imu_chain(path, IMU, NOISE, 200.0)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    imu0 = fs.getNode("imu0")
    assert imu0.getNode("model").string() == "rpng"
    assert imu0.getNode("accelerometer_random_walk").real() > 0 and imu0.getNode("gyroscope_random_walk").real() > 0
    assert imu0.getNode("update_rate").real() == 200.0
    Ta, Tw, Tg = (_cv_matrix(imu0.getNode(k)) for k in ("Ta", "Tw", "Tg"))
    R_acc, R_gyr = (_cv_matrix(imu0.getNode(k)).T for k in ("R_IMUtoACC", "R_IMUtoGYRO"))

    def rpng_D(T):  # OpenVINS: D = T⁻¹, of which its rpng model keeps the upper triangle
        return np.triu(np.linalg.inv(T))

    rng = np.random.default_rng(0)
    a_m, w_m = rng.normal(0, 5, 3), rng.normal(0, 1, 3)
    acc, gyr = IMU.accelerometer, IMU.gyroscope
    a_hat = R_acc @ rpng_D(Ta) @ (a_m - acc.bias)
    w_hat = R_gyr @ rpng_D(Tw) @ (w_m - gyr.bias - Tg @ a_hat)
    np.testing.assert_allclose(a_hat, correct_triad(a_m, acc.scale, acc.misalignment, acc.bias), atol=1e-12)
    np.testing.assert_allclose(w_hat, correct_triad(w_m, gyr.scale, gyr.misalignment, gyr.bias), atol=1e-12)
    assert "imu0" in yaml.safe_load(path.read_text())  # Kalibr's reader: plain YAML


def test_the_camchain_loads_in_opencv_and_in_kalibrs_yaml_with_overlaps_and_the_rig_link(tmp_path):
    cams = {"cam0": _fisheye(1), "cam1": _fisheye(2)}
    path = tmp_path / "camchain-imucam.yaml"
    write_camchain(path, cams, overlaps={"cam0": [1], "cam1": [0]})
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    T = _cv_matrix(fs.getNode("cam1").getNode("T_cam_imu"))
    np.testing.assert_allclose(T, cams["cam1"].T_C_I, atol=1e-12)
    link = _cv_matrix(fs.getNode("cam1").getNode("T_cn_cnm1"))
    np.testing.assert_allclose(link @ cams["cam0"].T_C_I, cams["cam1"].T_C_I, atol=1e-12)
    assert fs.getNode("cam0").getNode("cam_overlaps").at(0).real() == 1.0
    assert fs.getNode("cam1").getNode("distortion_model").string() == "equidistant"
    chain = yaml.safe_load(path.read_text())
    assert chain["cam0"]["cam_overlaps"] == [1] and chain["cam1"]["cam_overlaps"] == [0]
    back = read_camchain(path)
    np.testing.assert_allclose(back["cam1"].intrinsics, cams["cam1"].intrinsics)


def test_overlaps_come_from_common_moments_with_the_target_in_view():
    from graycal.sim.scenario import StereoScenario

    rec, _ = simulate(REFERENCE.replace(duration_s=8.0, stereo=StereoScenario(rate_hz=0.0)), seed=0, stereo=True)
    assert camera_overlaps({c: rec.cameras[c] for c in ("cam0", "cam1")}) == {"cam0": [1], "cam1": [0]}
    assert camera_overlaps({"cam0": rec.cameras["cam0"]}) == {"cam0": []}


def test_basalt_reads_its_calibration_and_corrects_a_raw_sample_as_we_do(tmp_path):
    """Basalt's IMU frame is ours turned by the QL rotation of the accelerometer's correction:
    recovered here from the two files' camera poses alone, it maps Basalt's corrected samples
    onto ours."""
    cams = {"cam0": _fisheye(1), "cam1": _fisheye(2)}
    path = tmp_path / "basalt_calib.json"
    write_basalt_calibration(path, cams, IMU, NOISE, 200.0)
    calib = json.loads(path.read_text())["value0"]
    assert [i["camera_type"] for i in calib["intrinsics"]] == ["kb4", "kb4"]
    assert calib["resolution"] == [[512, 512], [512, 512]] and calib["imu_update_rate"] == 200.0
    assert calib["cam_time_offset_ns"] == 1_200_000 and min(calib["accel_bias_std"] + calib["gyro_bias_std"]) > 0
    pose = calib["T_imu_cam"][0]
    from scipy.spatial.transform import Rotation

    R_Ib_C = Rotation.from_quat([pose[k] for k in ("qx", "qy", "qz", "qw")]).as_matrix()
    Q = np.linalg.inv(cams["cam0"].T_C_I)[:3, :3] @ R_Ib_C.T  # Basalt's IMU frame -> ours
    assert np.degrees(np.linalg.norm(so3.log(Q))) < 3.0  # a turn within the misalignment angles
    ab, gb = np.array(calib["calib_accel_bias"]), np.array(calib["calib_gyro_bias"])
    A_a = np.zeros((3, 3))
    A_a[:, 0], A_a[1, 1], A_a[2, 1], A_a[2, 2] = ab[3:6], ab[6], ab[7], ab[8]
    A_g = gb[3:].reshape(3, 3).T  # column by column
    rng = np.random.default_rng(1)
    a_m, w_m = rng.normal(0, 5, 3), rng.normal(0, 1, 3)
    a_basalt = a_m + A_a @ a_m - ab[:3]
    w_basalt = w_m + A_g @ w_m - gb[:3]
    acc, gyr = IMU.accelerometer, IMU.gyroscope
    np.testing.assert_allclose(Q @ a_basalt, correct_triad(a_m, acc.scale, acc.misalignment, acc.bias), atol=1e-10)
    np.testing.assert_allclose(Q @ w_basalt, correct_triad(w_m, gyr.scale, gyr.misalignment, gyr.bias), atol=1e-10)
    pose1 = calib["T_imu_cam"][1]
    R1 = Rotation.from_quat([pose1[k] for k in ("qx", "qy", "qz", "qw")]).as_matrix()
    T_I_C1 = np.linalg.inv(cams["cam1"].T_C_I)
    np.testing.assert_allclose(Q @ R1, T_I_C1[:3, :3], atol=1e-10)
    np.testing.assert_allclose(Q @ [pose1["px"], pose1["py"], pose1["pz"]], T_I_C1[:3, 3], atol=1e-12)


def test_a_camera_basalt_has_no_model_for_is_said_not_written():
    radtan = CameraCalibration("pinhole-radtan", (752, 480), np.array([458.0, 457.0, 367.0, 248.0]), np.zeros(4))
    assert "pinhole-radtan" in basalt_unsupported({"cam0": radtan})
    with pytest.raises(ValueError, match="Basalt has no pinhole-radtan"):
        write_basalt_calibration("/nonexistent/never.json", {"cam0": radtan}, IMU, NOISE, 200.0)


def test_imu_yaml_is_block_style_with_a_rounded_rate(tmp_path):
    from graycal.data.kalibr_yaml import read_imu_yaml, write_imu_yaml

    write_imu_yaml(tmp_path / "imu.yaml", NOISE, 100.00000000000213)
    text = (tmp_path / "imu.yaml").read_text()
    assert "{" not in text and "update_rate: 100.0\n" in text, text
    assert read_imu_yaml(tmp_path / "imu.yaml")[1] == 100.0
    fs = cv2.FileStorage(str(tmp_path / "imu.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("gyroscope_random_walk").real() == NOISE.gyro_random_walk
