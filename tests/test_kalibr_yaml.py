import numpy as np
import pytest
import yaml

from graycal.data.kalibr_yaml import read_camchain, read_imu_yaml, write_camchain, write_imu_yaml
from graycal.errors import InputError
from graycal.models.params import NoiseParams
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import truth_from_scenario


def test_camchain_and_imu_yaml_round_trip_with_kalibr_field_names(tmp_path):
    truth = truth_from_scenario(REFERENCE, stereo=True)
    write_camchain(tmp_path / "camchain-imucam.yaml", truth.cameras)
    write_imu_yaml(tmp_path / "imu.yaml", truth.noise, 100.0)
    text = (tmp_path / "camchain-imucam.yaml").read_text()
    d = yaml.safe_load(text)
    assert set(d["cam0"]) >= {
        "camera_model",
        "intrinsics",
        "distortion_model",
        "distortion_coeffs",
        "resolution",
        "T_cam_imu",
        "timeshift_cam_imu",
        "line_delay",
        "rostopic",
    }
    assert "T_cn_cnm1" in d["cam1"] and "T_cn_cnm1" not in d["cam0"]
    assert all(isinstance(v, float) for v in d["cam0"]["intrinsics"])  # 700.0, not 700
    assert "700.0" in text and d["cam0"]["intrinsics"] == [700.0, 700.0, 640.0, 480.0]
    # T_cn_cnm1 maps cam0 points into cam1
    T10 = np.array(d["cam1"]["T_cn_cnm1"])
    np.testing.assert_allclose(T10 @ truth.cameras["cam0"].T_C_I, truth.cameras["cam1"].T_C_I, atol=1e-12)
    back = read_camchain(tmp_path / "camchain-imucam.yaml")
    c0, b0 = truth.cameras["cam0"], back["cam0"]
    assert b0.camera_model == "pinhole-radtan"  # radial is written as radtan with p = 0
    np.testing.assert_allclose(b0.intrinsics, [700, 700, 640, 480])
    np.testing.assert_allclose(b0.distortion, [0.1, -0.1, 0, 0])
    np.testing.assert_array_equal(b0.T_C_I, c0.T_C_I)
    assert b0.timeshift_cam_imu_s == c0.timeshift_cam_imu_s and b0.line_delay_s == c0.line_delay_s
    noise, rate = read_imu_yaml(tmp_path / "imu.yaml")
    assert (
        noise == NoiseParams(truth.noise.accel_noise_density, truth.noise.gyro_noise_density, 0.0, 0.0)
        and rate == 100.0
    )


def test_wrong_kalibr_files_are_named(tmp_path):
    (tmp_path / "c.yaml").write_text(
        "cam0:\n  camera_model: omni\n  intrinsics: [1, 2, 3, 4, 5]\n  distortion_model: radtan\n  distortion_coeffs: [0, 0, 0, 0]\n  resolution: [640, 480]\n"
    )
    with pytest.raises(InputError, match="not supported"):
        read_camchain(tmp_path / "c.yaml")
    (tmp_path / "i.yaml").write_text("gyroscope_noise_density: 0.001\n")
    with pytest.raises(InputError, match="accelerometer_noise_density"):
        read_imu_yaml(tmp_path / "i.yaml")


def test_a_camchain_is_a_valid_initial_guess(tmp_path):
    """Kalibr users' habit: the camchain-imucam.yaml (ours or Kalibr's) and the imu.yaml beside
    it as --initial; a cameras-only camchain gives the intrinsics only."""
    from graycal.data.calibration_json import read_calibration

    truth = truth_from_scenario(REFERENCE)
    write_camchain(tmp_path / "camchain-imucam.yaml", truth.cameras)
    write_imu_yaml(tmp_path / "imu.yaml", truth.noise, 100.0)
    cal = read_calibration(tmp_path / "camchain-imucam.yaml")
    c, t = cal.cameras["cam0"], truth.cameras["cam0"]
    np.testing.assert_allclose(c.T_C_I, t.T_C_I, atol=1e-12)
    assert c.timeshift_cam_imu_s == t.timeshift_cam_imu_s and c.line_delay_s == t.line_delay_s
    assert cal.noise.gyro_noise_density == truth.noise.gyro_noise_density
    assert cal.diagnostics.get("mode") != "cameras only"
    (tmp_path / "only").mkdir()
    write_camchain(tmp_path / "only" / "camchain.yaml", truth.cameras, imu=False)
    only = read_calibration(tmp_path / "only" / "camchain.yaml")
    assert only.diagnostics["mode"] == "cameras only" and only.cameras["cam0"].camera_model == "pinhole-radtan"
