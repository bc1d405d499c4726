"""Initialisation from raw data (no truth, no priors)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from graycal.errors import InsufficientDataError
from graycal.estimate.init.initialize import InitOptions, initialize
from graycal.estimate.options import NoiseOptions
from graycal.geometry import so3
from graycal.sim.scenario import scenario_from_dict
from graycal.sim.simulate import simulate


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_random_rotation_and_time_delay_are_found(seed):
    rng = np.random.default_rng(seed)
    euler = Rotation.random(random_state=seed).as_euler("xyz", degrees=True)
    dt = float(rng.uniform(-0.3, 0.3))
    sc = scenario_from_dict(
        {"duration_s": 30.0, "extrinsics": {"rotation_euler_xyz_deg": euler.tolist(), "timeshift_cam_imu_s": dt}}
    )
    rec, truth = simulate(sc, seed=seed)
    res = initialize(rec, "cam0", "pinhole-radial")
    c, t = res.calibration.cameras["cam0"], truth.cameras["cam0"]
    assert np.rad2deg(np.linalg.norm(so3.boxminus(c.R_C_I, t.R_C_I))) < 2.0
    assert abs(c.timeshift_cam_imu_s - dt) < 5e-3
    assert abs(c.intrinsics[0] / 700 - 1) < 0.02
    assert np.all(np.abs(res.calibration.imu.gyroscope.scale - 1.1) < 0.02)
    g = res.calibration.imu.gravity_in_target
    assert np.degrees(np.arccos(g @ truth.imu.gravity_in_target / np.linalg.norm(g) / 9.80665)) < 3.0
    assert not res.warnings
    # the priors it hands the filter cover its own errors
    assert res.priors.timeshift_s >= 0.02 and res.priors.focal_rel >= 0.05


def test_linear_stage_alone_finds_mid_exposure_time_and_rotation():
    """Without the short filter run, the correlation aligns mid-exposure, dt + rows/2 * line
    delay; the starting line delay splits it into the first row's delay and the line delay."""
    rec, truth = simulate(scenario_from_dict({"duration_s": 20.0}), seed=3)
    res = initialize(rec, "cam0", "pinhole-radial", options=InitOptions(refine_window_s=0.0))
    c, t = res.calibration.cameras["cam0"], truth.cameras["cam0"]
    mid = c.timeshift_cam_imu_s + 479.5 * c.line_delay_s
    assert abs(mid - (t.timeshift_cam_imu_s + 480 * t.line_delay_s)) < 5e-3
    assert 0 < c.line_delay_s < 2 * t.line_delay_s
    assert abs(c.timeshift_cam_imu_s - t.timeshift_cam_imu_s) < 480 * t.line_delay_s
    assert np.rad2deg(np.linalg.norm(so3.boxminus(c.R_C_I, t.R_C_I))) < 2.0
    lag = res.correlation_lag_s[np.argmax(res.correlation)]
    assert abs(lag - mid) < 0.01


def test_too_little_rotation_about_an_axis_is_named():
    sc = scenario_from_dict({"duration_s": 20.0, "motion": {"rotation_amplitude_deg": [0.3, 30.0, 10.0]}})
    rec, _ = simulate(sc, seed=0)
    res = initialize(rec, "cam0", "pinhole-radial", options=InitOptions(refine_window_s=0.0))
    assert any("camera's x axis" in w and "rotate more" in w for w in res.warnings), res.warnings


def test_too_few_target_frames_is_an_error():
    rec, _ = simulate(scenario_from_dict({"duration_s": 2.0, "camera_rate_hz": 10.0}), seed=0)
    with pytest.raises(InsufficientDataError, match="target corners"):
        initialize(rec, "cam0", "pinhole-radial")


def test_real_euroc_recording_loads_and_its_time_delay_is_found(shared_data):
    """The EuRoC VI-sensor is hardware-synchronised and global shutter: delay within 2 ms of 0."""
    from graycal.data.corner_files import read_corner_folder

    rec = read_corner_folder(shared_data / "euroc-imu-april")
    assert set(rec.cameras) == {"cam0", "cam1"}
    assert all(c.n_frames == 1439 and c.resolution == (752, 480) for c in rec.cameras.values())
    assert abs(rec.imu.rate_hz - 200.0) < 0.1 and len(rec.imu) == 14374
    empty = rec.cameras["cam0"].corners.counts() == 0
    assert 15 <= empty.sum() <= 30  # frames without detection are kept, empty
    for cam in ("cam0", "cam1"):
        res = initialize(rec, cam, "pinhole-radtan", options=InitOptions(fixed=("line_delay_s",)))
        c = res.calibration.cameras[cam]
        assert abs(c.timeshift_cam_imu_s) < 2e-3
        assert abs(c.intrinsics[0] / 458.0 - 1) < 0.02  # published fx: 458.65 / 457.59
        # the VI-sensor's cameras look along the IMU's z axis, x and y swapped
        assert abs(c.R_C_I[0, 1]) > 0.99 and abs(c.R_C_I[1, 0]) > 0.99 and c.R_C_I[2, 2] > 0.99


def test_a_given_initial_guess_is_checked_against_the_data():
    from graycal.estimate.pipeline import CalibrateOptions, calibrate
    from graycal.geometry import make_transform
    from graycal.models.params import Calibration, ImuCalibration

    rec, truth = simulate(scenario_from_dict({"duration_s": 15.0}), seed=4)
    c = truth.cameras["cam0"]
    wrong = c.replace(
        T_C_I=make_transform(c.R_C_I @ so3.exp(np.array([0.0, 0.0, 0.6])), c.t_C_I), timeshift_cam_imu_s=0.0
    )
    cal, _ = calibrate(
        rec,
        CalibrateOptions(noise=NoiseOptions.fixed(truth.noise), refine=None),
        initial=Calibration({"cam0": wrong}, ImuCalibration()),
    )
    w = " ".join(cal.diagnostics.warnings)
    import re

    (deg,) = re.findall(
        r"rotation differs from the data's by (\d+) deg", w
    )  # 34.4 deg off, within the data's own error
    assert 31 <= int(deg) <= 38, w
    (ms,) = re.findall(r"--initial time delay 0.0 ms explains the gyro worse than the data's ([\d.]+) ms", w)
    assert abs(float(ms) - 100.0) < 5.0, w  # the truth: 100 ms
    assert not cal.diagnostics.initialisation.from_data


@pytest.mark.parametrize("seed", [0, 2, 5, 7])
def test_gentle_quasi_periodic_motion_from_the_family_is_initialised(seed):
    """The gentle family (two sinusoids of +-8 and +-5 deg per axis, random R_C_I, delay in
    +-300 ms): the 3-D gyro fit finds the delay (rolling shutter: within the half read-out the
    short filter run cannot always split off) and a rotation within 3 deg."""
    from graycal.sim.families import draw_scenario

    sc = draw_scenario("gentle", seed)
    rec, truth = simulate(sc, seed=seed)
    t = truth.cameras["cam0"]
    gs = t.line_delay_s == 0
    res = initialize(rec, "cam0", t.camera_model, options=InitOptions(fixed=("line_delay_s",) if gs else ()))
    c = res.calibration.cameras["cam0"]
    assert np.rad2deg(np.linalg.norm(so3.boxminus(c.R_C_I, t.R_C_I))) < 3.0
    assert abs(c.timeshift_cam_imu_s - t.timeshift_cam_imu_s) < (3e-3 if gs else 20e-3)
    best = res.delay_candidates[0]
    assert all(
        c.residual > 1.5 * best.residual for c in res.delay_candidates[1:]
    )  # other minima clearly worse: no ambiguity
    assert abs(best.timeshift_s - t.timeshift_cam_imu_s) < (3e-3 if gs else 20e-3)
    assert not any("two time delays" in w for w in res.warnings)


def test_strictly_periodic_motion_reports_both_delays():
    """Every axis at 1.25 Hz: the motion repeats every 0.8 s, so the delay is undetermined
    between the truth and the truth plus or minus one period - both values are named (the
    half-period shift, which a mirrored rotation would fit, is not a candidate)."""
    sc = scenario_from_dict(
        {
            "duration_s": 20.0,
            "camera": {"line_delay_s": 0.0},
            "extrinsics": {"timeshift_cam_imu_s": 0.1},
            "motion": {"rotation_frequency_hz": [1.25, 1.25, 1.25], "translation_amplitude_m": [0.0, 0.0, 0.0]},
        }
    )
    rec, truth = simulate(sc, seed=1)
    res = initialize(rec, "cam0", "pinhole-radial", options=InitOptions(fixed=("line_delay_s",)))
    w = [x for x in res.warnings if "two time delays" in x]
    assert w, res.warnings
    found = sorted(round(c.timeshift_s, 2) for c in res.delay_candidates[:2])
    assert 0.1 in found and (-0.7 in found or 0.9 in found), (
        res.delay_candidates
    )  # the truth and the truth +- one period


def test_the_gyro_unit_check_holds_with_noisy_target_poses():
    """A distant target with 3-px corners: PnP rates so noisy that the forward gyro-camera fit
    shrinks to 0.008x (once refused as a wrong unit). The reverse fit still reads rad/s as about
    1 and accepts it, and still refuses the same gyro in deg/s."""
    import dataclasses as dc

    from graycal.data.recording import ImuSamples
    from graycal.errors import InputError
    from graycal.estimate.init.initialize import initialize
    from graycal.sim.families import draw_scenario

    sc = draw_scenario("gentle", 1).replace(duration_s=15.0)
    sc = dc.replace(
        sc, camera=dc.replace(sc.camera, pixel_noise_std_px=3.0), motion=dc.replace(sc.motion, distance_m=2.5)
    )
    rec, truth = simulate(sc, seed=1)
    cam = truth.cameras["cam0"]
    init = initialize(rec, "cam0", cam.camera_model, cam.resolution)
    assert not any("unit" in w for w in init.warnings)
    deg = dc.replace(rec, imu=ImuSamples(rec.imu.t_s, np.rad2deg(rec.imu.gyro_rad_s), rec.imu.accel_m_s2))
    with pytest.raises(InputError, match="looks like deg/s"):
        initialize(deg, "cam0", cam.camera_model, cam.resolution)


def test_initial_intrinsics_hold_under_wild_rolling_shutter_motion():
    """10 s of the wild family's rolling-shutter recording (seed 4): the static OpenCV fit over
    the best-covered frames bends to the shutter's skew (35 % long, 8 px rms); refitted on the
    frames whose corners move least it is within 3 % - and the calibration then starts."""
    from graycal.estimate.init.initialize import initialize
    from graycal.sim.families import draw_scenario

    sc = draw_scenario("wild", 4).replace(duration_s=10.0)
    rec, truth = simulate(sc, seed=4)
    cam = truth.cameras["cam0"]
    assert cam.line_delay_s > 0
    init = initialize(rec, "cam0", cam.camera_model, cam.resolution)
    f = init.calibration.cameras["cam0"].intrinsics[0]
    assert abs(f / cam.intrinsics[0] - 1) < 0.03, (f, cam.intrinsics[0])


@pytest.mark.parametrize("family, seed", [("wild", 4), ("wild", 8), ("gentle", 0), ("vigorous", 0)])
def test_the_line_delay_starts_from_the_fastest_frames_and_a_global_shutter_at_zero(family, seed):
    """The starting line delay from the fastest frames' PnP residuals with the gyro's rotation
    over each row's read-out: within 50 % of the truth for a rolling shutter (wild: 15-25 px
    of skew at a line delay of 0), 0 for a global shutter; the timeshift is then the first row's."""
    from graycal.sim.families import draw_scenario

    sc = draw_scenario(family, seed)
    sc = sc.replace(duration_s=min(sc.duration_s, 20.0))
    rec, truth = simulate(sc, seed=seed)
    cam = truth.cameras["cam0"]
    init = initialize(rec, "cam0", cam.camera_model, cam.resolution, InitOptions(refine_window_s=0))
    got = init.calibration.cameras["cam0"]
    if cam.line_delay_s == 0:
        assert got.line_delay_s == 0.0
    else:
        assert abs(got.line_delay_s / cam.line_delay_s - 1) < 0.5, (got.line_delay_s, cam.line_delay_s)
        assert init.line_delay.rms_px < 0.8 * init.line_delay.rms_static_px
    mid_error = abs(got.timeshift_cam_imu_s - cam.timeshift_cam_imu_s)
    assert mid_error < 0.5 * (cam.resolution[1] - 1) * max(cam.line_delay_s, 1e-5), mid_error
