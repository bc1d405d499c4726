"""The calibration filter on simulated data with known truth."""

import numpy as np
import pytest

from graycal.errors import InputError, InsufficientDataError
from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
from graycal.estimate.options import NoiseOptions
from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
from graycal.geometry import make_transform, so3
from graycal.models.params import Calibration, CameraCalibration, ImuCalibration
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate

DEG = np.pi / 180


def perturbed_start(truth, rng) -> Calibration:
    """A starting guess off by the issue's 'realistic prior' (about 1 sigma in each block)."""
    c = truth.cameras["cam0"]
    R = c.R_C_I @ so3.exp(rng.normal(0, 1, 3) * 3 * DEG)
    t = c.t_C_I + rng.normal(0, 0.025, 3)
    cam = CameraCalibration(
        c.camera_model,
        c.resolution,
        c.intrinsics * np.r_[1 + rng.choice([-1, 1]) * 0.04, 1, 1],
        c.distortion + rng.normal(0, 0.03, 2),
        make_transform(R, t),
        c.timeshift_cam_imu_s + rng.choice([-1, 1]) * 0.015,
        0.0,
    )
    return Calibration({"cam0": cam}, ImuCalibration())


def error_ratios(cal, truth) -> dict:
    c, t, s = cal.cameras["cam0"], truth.cameras["cam0"], cal.camera_std["cam0"]
    out = {
        "rotation": np.abs(so3.boxminus(c.R_C_I, t.R_C_I)) / s.rotation_rad,
        "translation": np.abs(c.t_C_I - t.t_C_I) / s.translation_m,
        "timeshift": abs(c.timeshift_cam_imu_s - t.timeshift_cam_imu_s) / s.timeshift_cam_imu_s,
        "focal": abs(c.intrinsics[0] - t.intrinsics[0]) / s.intrinsics[0],
        "distortion": np.abs(c.distortion - t.distortion) / s.distortion,
        "line_delay": abs(c.line_delay_s - t.line_delay_s) / s.line_delay_s,
    }
    for sensor in ("gyroscope", "accelerometer"):
        for part in ("scale", "misalignment", "bias"):
            e = getattr(getattr(cal.imu, sensor), part) - getattr(getattr(truth.imu, sensor), part)
            out[f"{sensor} {part}"] = np.abs(e) / getattr(getattr(cal.imu_std, sensor), part)
    return out


@pytest.fixture(scope="module")
def reference_run():
    rec, truth = simulate(REFERENCE, seed=11)
    start = perturbed_start(truth, np.random.default_rng(5))
    cal, result = calibrate_from_initial(
        rec, start, CalibrateOptions(noise=NoiseOptions.fixed(truth.noise), refine=None)
    )
    return rec, truth, cal, result


@pytest.mark.slow
def test_reference_scenario_from_a_perturbed_start(reference_run):
    """60 s of the reference scenario, true noise, start perturbed as for datasheet values."""
    _, truth, cal, result = reference_run
    ratios = error_ratios(cal, truth)
    camera_and_gyro = {k: v for k, v in ratios.items() if not k.startswith("accelerometer") and k != "translation"}
    for name, r in camera_and_gyro.items():
        assert np.all(r < 3.0), (name, r)
    # the accelerometer-side estimates carry a small bias of the causal filter (see
    # docs/method.md): within 4 sigma here (the refinement stage brings them within 3, test_refine)
    for name in ("translation", "accelerometer scale", "accelerometer misalignment", "accelerometer bias"):
        assert np.all(ratios[name] < 4.0), (name, ratios[name])
    c, s = cal.cameras["cam0"], cal.camera_std["cam0"]
    assert np.all(np.rad2deg(s.rotation_rad) < 0.1)
    assert np.all(s.translation_m < 0.005)
    assert s.timeshift_cam_imu_s < 1e-3 and s.intrinsics[0] < 1.0 and np.all(s.distortion < 0.005)
    assert s.line_delay_s < 0.5e-6
    assert np.all(np.r_[cal.imu_std.gyroscope.scale, cal.imu_std.gyroscope.misalignment] < 0.002)
    assert np.all(cal.imu_std.gyroscope.bias < 0.002)
    # the principal point is held fixed for the reference model and reported as such
    assert np.all(np.isnan(s.intrinsics[1:])) and np.all(c.intrinsics[1:] == truth.cameras["cam0"].intrinsics[1:])
    # consistent with its own innovations: camera NIS ~1; the IMU NIS sits a little below 1
    # because the default motion prior (100) is deliberately looser than this motion's ML
    # value (~10): it trades a little efficiency for less lever-arm bias (docs/method.md)
    assert 0.9 < result.nis_mean_per_dof < 1.1 and 0.8 < result.imu_nis_mean_per_dof < 1.0


@pytest.mark.slow
def test_history_converges_like_figure_6(reference_run):
    _, truth, _, result = reference_run
    h = result.history
    assert h.t_s.size == result.n_frames_used and np.all(np.diff(h.t_s) > 0)
    sig_dt = h.sigma["timeshift_cam_imu_s"][:, 0]
    # sigma shrinks fast, then keeps shrinking: 20 ms -> < 1 ms within 5 s, lower at the end
    assert (
        sig_dt[0] < 0.02
        and sig_dt[np.searchsorted(h.t_s, h.t_s[0] + 5.0)] < 1e-3
        and sig_dt[-1] < sig_dt[len(sig_dt) // 2]
    )
    err_f = np.abs(h.values["focal"][:, 0] - 700.0)
    assert err_f[0] > 5 * err_f[-1] and err_f[-1] < 3 * h.sigma["focal"][-1, 0]


def test_bad_requests_are_input_errors():
    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=0)
    with pytest.raises(InputError, match="no camera 'cam7'"):
        calibrate_from_initial(rec, truth, CalibrateOptions(camera="cam7"))
    with pytest.raises(InputError, match="unknown parameter"):
        calibrate_from_initial(rec, truth, CalibrateOptions(fixed=("focus",)))


def test_no_target_in_view_is_reported():
    from graycal.data.recording import CameraStream, CornerObservations, Recording

    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=0)
    cam = rec.cameras["cam0"]
    empty = CornerObservations.from_frame_index(cam.n_frames, [], [], np.zeros((0, 2)), np.zeros((0, 3)))
    blind = Recording(
        rec.t0_ns, rec.imu, {"cam0": CameraStream("cam0", cam.t_s, None, empty, cam.resolution)}, rec.target
    )
    with pytest.raises(InsufficientDataError, match="target visible"):
        run_calibration_filter(
            blind, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, FilterOptions(fixed=("principal_point",))
        )


def test_compiled_kernels_match_the_plain_numpy_twin():
    from graycal.estimate.filter import kernels

    if not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed: only the numpy path exists")
    rec, truth = simulate(REFERENCE.replace(duration_s=4.0), seed=2)
    start = perturbed_start(truth, np.random.default_rng(1))
    runs = [
        run_calibration_filter(
            rec,
            "cam0",
            start.cameras["cam0"],
            start.imu,
            truth.noise,
            FilterOptions(fixed=("principal_point",), use_kernels=k),
        )
        for k in (True, False)
    ]
    a, b = runs
    np.testing.assert_allclose(a.x, b.x, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(a.P, b.P, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose([r.nis for r in a.imu_records], [r.nis for r in b.imu_records], rtol=1e-6, atol=1e-9)
    assert a.neg_log_likelihood() == pytest.approx(b.neg_log_likelihood(), rel=1e-9)


def test_motion_chain_constants_are_the_exact_discretisation():
    """Q = ∫_0^Δ Φ(s) e eᵀ Φ(s)ᵀ ds for a chain driven on its last state (here by quadrature),
    T = Φ(Δ), and the rotation weights are (Δ, Δ²/2, Δ³/6)."""
    from math import factorial

    from graycal.estimate.filter import kernels

    dt, q2 = 0.013, 7.0
    Qs, Qr, T, w = kernels.chain_constants(dt, q2, 2 * q2)

    def phi(s):
        return np.array([[s ** (j - i) / factorial(j - i) if j >= i else 0.0 for j in range(4)] for i in range(4)])

    s = (np.arange(20000) + 0.5) * dt / 20000
    e = np.array([0.0, 0.0, 0.0, 1.0])
    Q = q2 * sum(np.outer(phi(si) @ e, phi(si) @ e) for si in s) * dt / s.size
    np.testing.assert_allclose(Qs, Q, rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(Qr, 2 * Q, rtol=1e-6, atol=1e-30)
    np.testing.assert_allclose(T, phi(dt), atol=1e-15)
    np.testing.assert_allclose(w, [dt, dt**2 / 2, dt**3 / 6], rtol=1e-14)


def test_frames_processed_at_their_last_row_keep_the_lever_arm_unbiased():
    """Perfect corners, the reference IMU noise, a random R_C_I (docs/method.md): processed at
    the middle row the lever arm along the optical axis came out +46 mm (14 sigma) and the time
    delay -0.87 ms; at the last row both stay within 3 sigma."""
    from scipy.spatial.transform import Rotation

    from graycal.evaluate.errors import calibration_errors
    from graycal.models.params import NoiseParams
    from graycal.sim.scenario import scenario_from_dict

    euler = Rotation.random(random_state=5).as_euler("xyz", degrees=True)
    sc = scenario_from_dict(
        {
            "duration_s": 30.0,
            "extrinsics": {"rotation_euler_xyz_deg": euler.tolist()},
            "camera": {"pixel_noise_std_px": 0.0},
        }
    )
    rec, truth = simulate(sc, seed=5)
    z = {}
    for ref in (0.5, 1.0):
        r = run_calibration_filter(
            rec,
            "cam0",
            truth.cameras["cam0"],
            truth.imu,
            NoiseParams(0.1, 1.745e-3, pixel_noise_std_px=0.05),
            FilterOptions(fixed=("principal_point",), keep_S=False, frame_reference=ref),
        )
        e = calibration_errors(r.calibration, truth)
        z[ref] = {k: (e[k][1] - e[k][0]) / e[k][2] for k in ("translation_mm[2]", "timeshift_ms")}
    assert abs(z[1.0]["translation_mm[2]"]) < 3.0 and abs(z[1.0]["timeshift_ms"]) < 3.0, z
    assert abs(z[0.5]["translation_mm[2]"]) > 3 * abs(z[1.0]["translation_mm[2]"]), z
