import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from graycal.geometry import so3
from graycal.models.imu import (
    TriadIntrinsics,
    accel_measurement,
    correct_triad,
    deg_to_rad,
    discretise_density,
    distort_triad,
    gyro_measurement,
    misalignment_matrix,
)

v3 = arrays(np.float64, 3, elements=st.floats(-5, 5))


@given(
    v3, arrays(np.float64, 3, elements=st.floats(0.5, 1.5)), arrays(np.float64, 3, elements=st.floats(-0.1, 0.1)), v3
)
@settings(max_examples=200, deadline=None)
def test_correct_inverts_distort(x, s, m, b):
    y = distort_triad(x, s, m, b)
    np.testing.assert_allclose(correct_triad(y, s, m, b), x, atol=1e-10)


def test_distort_is_S_M_x_plus_b():
    t = TriadIntrinsics(scale=[1.1, 0.9, 1.05], misalignment=[0.03, -0.02, 0.01], bias=[0.1, 0.2, -0.3])
    M = misalignment_matrix(t.misalignment)
    assert M[0, 1] == 0.03 and M[0, 2] == -0.02 and M[1, 2] == 0.01 and M[1, 0] == 0 and np.all(np.diag(M) == 1)
    x = np.array([0.3, -1.2, 2.0])
    np.testing.assert_allclose(gyro_measurement(x, t), np.diag(t.scale) @ M @ x + t.bias)
    np.testing.assert_allclose(t.matrix(), np.diag(t.scale) @ M)


def test_accelerometer_measures_specific_force_in_the_imu_frame():
    t = TriadIntrinsics()
    g_W = np.array([0.0, 9.80665, 0.0])
    R_W_I = so3.exp(np.array([0.2, -0.4, 1.0]))
    # at rest the accelerometer reads -g rotated into the IMU frame
    np.testing.assert_allclose(accel_measurement(R_W_I, np.zeros(3), g_W, t), -R_W_I.T @ g_W)
    # in free fall it reads zero
    np.testing.assert_allclose(accel_measurement(R_W_I, g_W, g_W, t), np.zeros(3), atol=1e-15)


def test_broadcast_over_sigma_points():
    rng = np.random.default_rng(0)
    s = 1 + 0.1 * rng.normal(size=(9, 3))
    m = 0.03 * rng.normal(size=(9, 3))
    b = 0.1 * rng.normal(size=(9, 3))
    y = rng.normal(size=3)
    x = correct_triad(y, s, m, b)
    assert x.shape == (9, 3)
    for i in range(9):
        np.testing.assert_allclose(x[i], np.linalg.solve(np.diag(s[i]) @ misalignment_matrix(m[i]), y - b[i]))


def test_discretisation_of_noise_density():
    # 0.1 m/s^2/sqrt(Hz) at 100 Hz -> 1 m/s^2 per sample; 0.1 deg/s/sqrt(Hz) at 100 Hz
    assert discretise_density(0.1, 100.0) == 1.0
    assert abs(discretise_density(float(deg_to_rad(0.1)), 100.0) - 0.017453292519943295) < 1e-15
    # and the empirical std of simulated white noise follows it
    rng = np.random.default_rng(0)
    n = rng.normal(0, discretise_density(0.02, 200.0), 200_000)
    assert abs(n.std() / (0.02 * np.sqrt(200.0)) - 1.0) < 0.01
