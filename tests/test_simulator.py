"""The reference simulator: settings of Section 6.1, exact kinematics, rolling-shutter rows."""

import dataclasses

import numpy as np
import pytest

from graycal.data.asl_folder import read_asl_folder, write_asl_folder
from graycal.data.calibration_json import calibration_to_dict, read_calibration
from graycal.geometry import matrix_to_euler_xyz_deg, so3
from graycal.models.camera import make_camera
from graycal.models.imu import correct_triad
from graycal.sim.scenario import REFERENCE, scenario_from_dict
from graycal.sim.simulate import simulate, trajectory_of

NOISE_FREE = scenario_from_dict(
    {"imu": {"accel_noise_density": 0.0, "gyro_noise_density": 0.0}, "camera": {"pixel_noise_std_px": 0.0}}
)


@pytest.fixture(scope="module")
def reference():
    return simulate(REFERENCE, seed=3)


@pytest.fixture(scope="module")
def noise_free():
    return simulate(NOISE_FREE, seed=0)


def test_reference_settings(reference):
    rec, truth = reference
    cam = truth.cameras["cam0"]
    assert cam.camera_model == "pinhole-radial" and cam.resolution == (1280, 960)
    np.testing.assert_allclose(cam.intrinsics, [700, 640, 480])
    np.testing.assert_allclose(cam.distortion, [0.1, -0.1])
    assert cam.line_delay_s == 41.8e-6 and cam.timeshift_cam_imu_s == 0.1
    np.testing.assert_allclose(matrix_to_euler_xyz_deg(cam.R_C_I), [50, -50, 50], atol=1e-9)
    np.testing.assert_allclose(cam.t_C_I, [0.05, 0.05, -0.05])
    for t in (truth.imu.accelerometer, truth.imu.gyroscope):
        np.testing.assert_allclose(np.r_[t.scale, t.misalignment, t.bias], [1.1] * 3 + [0.03] * 3 + [0.1] * 3)
    assert truth.noise.accel_noise_density == 0.1
    assert truth.noise.gyro_noise_density == pytest.approx(np.deg2rad(0.1))
    assert abs(rec.imu.rate_hz - 100) < 1e-6 and len(rec.imu) == 6001
    cam_stream = rec.cameras["cam0"]
    assert abs(1 / np.median(np.diff(cam_stream.t_s)) - 25) < 1e-9
    assert 1490 <= cam_stream.n_frames <= 1500
    counts = cam_stream.corners.counts()
    assert counts.max() == 20 and np.mean(counts == 20) > 0.6 and counts.min() >= 10  # target stays in view


def test_motion_excites_every_axis(reference):
    rec, _ = reference
    gyro_rms = np.sqrt(np.mean((rec.imu.gyro_rad_s - rec.imu.gyro_rad_s.mean(0)) ** 2, axis=0))
    accel_std = rec.imu.accel_m_s2.std(axis=0)
    assert np.all(gyro_rms > 1.0), gyro_rms  # rad/s about every IMU axis
    assert np.all(accel_std > 4.0), accel_std  # m/s^2 along every IMU axis
    uv = rec.cameras["cam0"].corners.uv_px
    assert uv[:, 0].min() < 150 and uv[:, 0].max() > 1130 and uv[:, 1].min() < 100 and uv[:, 1].max() > 860


def test_pixel_and_imu_noise_have_the_requested_size(reference, noise_free):
    rec, _ = reference
    clean, _ = noise_free
    # same trajectory and frames: the difference is the noise
    d_gyro = rec.imu.gyro_rad_s - clean.imu.gyro_rad_s
    d_acc = rec.imu.accel_m_s2 - clean.imu.accel_m_s2
    assert d_gyro.std() == pytest.approx(np.deg2rad(0.1) * 10, rel=0.03)
    assert d_acc.std() == pytest.approx(1.0, rel=0.03)


def test_noise_free_imu_integrates_back_to_the_trajectory():
    """Strapdown integration of the corrected measurements (true intrinsics) over 10 s at 1 kHz
    (second-order integration; at the reference 100 Hz the coning error alone is 5e-4 rad)."""
    sc = scenario_from_dict(
        {"duration_s": 10.0, "imu": {"rate_hz": 1000.0, "accel_noise_density": 0.0, "gyro_noise_density": 0.0}}
    )
    rec, truth = simulate(sc, seed=0)
    traj = trajectory_of(sc, truth)
    n = len(rec.imu)
    t = rec.imu.t_s[:n]
    gyro = correct_triad(rec.imu.gyro_rad_s[:n], *vars(truth.imu.gyroscope).values())
    f = correct_triad(rec.imu.accel_m_s2[:n], *vars(truth.imu.accelerometer).values())
    g = truth.imu.gravity_in_target
    s0 = traj.state(t[:1])
    R, p, v = s0.R_W_I[0], s0.p_W_I[0], s0.v_W_I[0]
    for k in range(n - 1):
        dt = t[k + 1] - t[k]
        R_next = R @ so3.exp(0.5 * (gyro[k] + gyro[k + 1]) * dt)
        a = 0.5 * (R @ f[k] + R_next @ f[k + 1]) + g
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        R = R_next
    s1 = traj.state(t[-1:])
    assert np.linalg.norm(so3.boxminus(R, s1.R_W_I[0])) < 1e-5  # rad after 10 s
    assert np.linalg.norm(v - s1.v_W_I[0]) < 5e-4  # m/s
    assert np.linalg.norm(p - s1.p_W_I[0]) < 2e-3  # m


def test_velocity_and_acceleration_are_exact_derivatives():
    _, truth = simulate(NOISE_FREE.replace(duration_s=2.0), seed=0)
    traj = trajectory_of(NOISE_FREE, truth)
    t = np.linspace(0.3, 1.7, 9)
    h = 1e-5
    s, sp, sm = traj.state(t), traj.state(t + h), traj.state(t - h)
    np.testing.assert_allclose(s.v_W_I, (sp.p_W_I - sm.p_W_I) / (2 * h), atol=1e-7)
    np.testing.assert_allclose(s.a_W_I, (sp.v_W_I - sm.v_W_I) / (2 * h), atol=1e-6)
    omega_num = so3.boxminus(sp.R_W_I, sm.R_W_I) / (2 * h)
    np.testing.assert_allclose(s.omega_I, omega_num, atol=1e-7)


def _reproject(truth, rec, name, t_row):
    cam = truth.cameras[name]
    traj = trajectory_of(NOISE_FREE, truth)
    R_W_I, p_W_I = traj.pose_W_I(t_row)
    c = rec.cameras[name].corners
    p_I = np.einsum("nji,nj->ni", R_W_I, c.p_W_m - p_W_I)
    return make_camera(cam.camera_model, cam.intrinsics, cam.distortion).project(p_I @ cam.R_C_I.T + cam.t_C_I)[0]


def test_truth_reprojects_at_the_row_times_of_the_measured_rows(noise_free):
    rec, truth = noise_free
    c = rec.cameras["cam0"].corners
    cam = truth.cameras["cam0"]
    t_cam = rec.cameras["cam0"].t_s[c.frame_index()]
    t_row = t_cam + cam.timeshift_cam_imu_s + c.uv_px[:, 1] * cam.line_delay_s
    err = np.linalg.norm(_reproject(truth, rec, "cam0", t_row) - c.uv_px, axis=1)
    assert err.max() < 1e-6
    # ignoring the rolling shutter is a visible error (pixels), so the row times matter
    err_gs = np.linalg.norm(_reproject(truth, rec, "cam0", t_cam + cam.timeshift_cam_imu_s) - c.uv_px, axis=1)
    assert np.percentile(err_gs, 90) > 5.0


def test_time_delay_moves_observations_the_way_the_motion_says():
    sc = NOISE_FREE.replace(duration_s=10.0)
    dt = 0.004
    ext = dataclasses.replace(sc.extrinsics, timeshift_cam_imu_s=sc.extrinsics.timeshift_cam_imu_s + dt)
    rec0, truth0 = simulate(sc, seed=0)
    rec1, _ = simulate(sc.replace(extrinsics=ext), seed=0)
    c0, c1 = rec0.cameras["cam0"].corners, rec1.cameras["cam0"].corners
    # match frames by stamp (the later shift may drop the last frame)
    f0 = rec0.cameras["cam0"].t_s
    f1 = rec1.cameras["cam0"].t_s
    common = np.intersect1d(f0, f1)[5:-5]
    k0 = np.searchsorted(f0, common)
    k1 = np.searchsorted(f1, common)
    moved, predicted = [], []
    for a, b, t in zip(k0, k1, common):
        _, uv0, _ = c0.frame(a)
        ids0, _, _ = c0.frame(a)
        ids1, uv1, _ = c1.frame(b)
        both = np.intersect1d(ids0, ids1)
        if both.size == 0:
            continue
        u0 = uv0[np.searchsorted(ids0, both)]
        u1 = uv1[np.searchsorted(ids1, both)]
        moved.append(u1 - u0)
        # image velocity from neighbouring frames of the first recording
        _, uvp, _ = c0.frame(a + 1)
        _, uvm, _ = c0.frame(a - 1)
        idp, idm = c0.frame(a + 1)[0], c0.frame(a - 1)[0]
        if not (np.array_equal(idp, ids0) and np.array_equal(idm, ids0)):
            moved.pop()
            continue
        vel = (uvp - uvm)[np.searchsorted(ids0, both)] / (f0[a + 1] - f0[a - 1])
        predicted.append(vel * dt)
    moved = np.concatenate(moved)
    predicted = np.concatenate(predicted)
    assert np.abs(moved).max() > 1.0  # a 4-ms shift moves corners by pixels
    np.testing.assert_allclose(moved, predicted, atol=0.1 + 0.05 * np.abs(predicted).max())


def test_stereo_adds_a_second_camera_with_its_own_extrinsics():
    rec, truth = simulate(REFERENCE.replace(duration_s=5.0), seed=0, stereo=True)
    assert set(rec.cameras) == {"cam0", "cam1"}
    T_C0_C1 = truth.cameras["cam0"].T_C_I @ np.linalg.inv(truth.cameras["cam1"].T_C_I)
    np.testing.assert_allclose(T_C0_C1[:3, 3], [0.11, 0, 0], atol=1e-12)
    assert rec.cameras["cam1"].corners.counts().mean() > 15


def test_writer_output_reads_back_identically(tmp_path, reference):
    rec, truth = reference
    out = write_asl_folder(rec, tmp_path / "ds", truth)
    back = read_asl_folder(out)
    assert back.t0_ns == rec.t0_ns
    np.testing.assert_array_equal(back.imu.t_s, rec.imu.t_s)
    np.testing.assert_array_equal(back.imu.gyro_rad_s, rec.imu.gyro_rad_s)
    np.testing.assert_array_equal(back.imu.accel_m_s2, rec.imu.accel_m_s2)
    a, b = rec.cameras["cam0"], back.cameras["cam0"]
    np.testing.assert_array_equal(b.t_s, a.t_s)
    for f in ("offsets", "corner_id", "uv_px", "p_W_m"):
        np.testing.assert_array_equal(getattr(b.corners, f), getattr(a.corners, f))
    assert b.resolution == (1280, 960) and b.camera_model == "pinhole-radial"
    assert back.target == rec.target
    assert calibration_to_dict(read_calibration(out / "truth.json")) == calibration_to_dict(truth)


def test_same_seed_same_recording_other_seed_other_noise():
    a, _ = simulate(REFERENCE.replace(duration_s=3.0), seed=5)
    b, _ = simulate(REFERENCE.replace(duration_s=3.0), seed=5)
    c, _ = simulate(REFERENCE.replace(duration_s=3.0), seed=6)
    np.testing.assert_array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s)
    assert not np.allclose(a.imu.gyro_rad_s, c.imu.gyro_rad_s)
