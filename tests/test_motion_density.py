"""The motion prior measured on the IMU samples: the smooth simulator stays at the floor, real
hand-held motion (EuRoC) gets the looser prior its rotation needs, and noise alone is no motion."""

import numpy as np

from graycal.data.recording import ImuSamples
from graycal.estimate.filter.calib_filter import MotionPrior
from graycal.estimate.init.motion_density import attitude_from_gyro, motion_prior_from_imu
from graycal.geometry import so3
from graycal.sim.families import draw_scenario
from graycal.sim.simulate import simulate


def test_white_noise_at_rest_is_no_motion():
    """A still 200-Hz MEMS IMU: the spline at 100 knots/s follows part of the noise, whose raw
    statistic is hundreds; with the noise's share taken out nothing is left."""
    rng = np.random.default_rng(3)
    t = np.arange(0, 30, 0.005)
    gyro = 2e-3 * np.sqrt(200) * rng.normal(size=(t.size, 3))
    accel = np.array([0, 0, 9.81]) + 0.05 * np.sqrt(200) * rng.normal(size=(t.size, 3))
    m = motion_prior_from_imu(ImuSamples(t, gyro, accel))
    assert m.measured_snap_density == 0.0 and m.measured_angular_snap_density == 0.0
    assert m.prior == MotionPrior()


def test_the_noise_is_taken_out_of_a_wiener_angular_jerk():
    """Rates whose second derivative is a Wiener process of density 3000 rad/s^4/sqrt(Hz): with
    a MEMS gyro's noise added (raw statistic 2.2x higher) the measured density is within 25 %
    below and 10 % above the noise-free one (the subtraction keeps a margin of three standard
    errors, so it errs low); both are below the process's own density by the share the spline's
    smoothing takes (the refinement's statistic on its own trajectory has the same)."""
    rng = np.random.default_rng(4)
    dt, q = 0.005, 3000.0
    t = np.arange(0, 40, dt)
    zeta = np.cumsum(q * np.sqrt(dt) * rng.normal(size=(t.size, 3)), axis=0)
    omega = np.cumsum(np.cumsum(zeta, axis=0) * dt, axis=0) * dt
    accel = np.tile([0.0, 0.0, 9.81], (t.size, 1))
    clean = motion_prior_from_imu(ImuSamples(t, omega, accel)).measured_angular_snap_density
    noisy = omega + 2e-3 * np.sqrt(200) * rng.normal(size=omega.shape)
    m = motion_prior_from_imu(ImuSamples(t, noisy, accel))
    assert 0.75 < m.measured_angular_snap_density / clean < 1.10, (m, clean)
    assert 0.4 * q < clean < q, clean
    assert m.prior.angular_snap_density == m.measured_angular_snap_density


def test_the_smooth_families_stay_at_the_default_and_real_hand_held_motion_does_not(shared_data):
    for family, seed in (("gentle", 0), ("vigorous", 1), ("wild", 2)):
        rec, _ = simulate(draw_scenario(family, seed), seed=seed)
        assert motion_prior_from_imu(rec.imu).prior == MotionPrior(), (family, seed)
    d = np.loadtxt(shared_data / "euroc-imu-april" / "imu0.csv", delimiter=",", comments="#")
    m = motion_prior_from_imu(ImuSamples((d[:, 0] - d[0, 0]) * 1e-9, d[:, 1:4], d[:, 4:7]))
    assert m.prior.angular_snap_density > 1000.0, m  # the hand-held rotation the default lags
    assert m.prior.snap_density >= MotionPrior().snap_density


def test_attitude_from_gyro_integrates_a_constant_rate_exactly():
    t = np.linspace(0, 2, 401)
    w = np.array([0.3, -0.2, 0.5])
    R = attitude_from_gyro(t, np.tile(w, (t.size, 1)))
    np.testing.assert_allclose(R[-1], so3.exp(2 * w), atol=1e-12)
