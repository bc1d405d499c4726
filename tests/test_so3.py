import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from graycal.geometry import so3

vec3 = arrays(np.float64, 3, elements=st.floats(-1.0, 1.0))


def _axis(v):
    n = np.linalg.norm(v)
    return np.array([1.0, 0.0, 0.0]) if n < 1e-6 else v / n


@given(vec3, st.floats(0.0, np.pi - 1e-6))
@settings(max_examples=300, deadline=None)
def test_log_inverts_exp_up_to_pi(v, angle):
    w = _axis(v) * angle
    R = so3.exp(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1.0) < 1e-12
    np.testing.assert_allclose(so3.log(R), w, atol=1e-9)


@given(vec3, st.floats(-8.0, -3.0))
@settings(max_examples=100, deadline=None)
def test_small_angle_limit(v, log_angle):
    w = _axis(v) * 10.0**log_angle
    R = so3.exp(w)
    # first order in θ, error of second order; and the log is exact to rounding
    np.testing.assert_allclose(R, np.eye(3) + so3.hat(w), atol=np.dot(w, w))
    np.testing.assert_allclose(so3.log(R), w, rtol=1e-9, atol=1e-15)


@given(vec3, st.floats(1e-9, 1e-3))
@settings(max_examples=200, deadline=None)
def test_near_pi_rotation_round_trips(v, eps):
    u = _axis(v)
    w = u * (np.pi - eps)
    back = so3.log(so3.exp(w))
    np.testing.assert_allclose(so3.exp(back), so3.exp(w), atol=1e-9)
    assert abs(np.linalg.norm(back) - (np.pi - eps)) < 1e-7
    # away from exactly π the axis sign is determined and must be kept
    if eps > 1e-6:
        np.testing.assert_allclose(back, w, atol=1e-6)


def test_exactly_pi_gives_a_valid_log():
    for u in np.eye(3):
        back = so3.log(so3.exp(np.pi * u))
        assert abs(np.linalg.norm(back) - np.pi) < 1e-12
        np.testing.assert_allclose(np.abs(back), np.pi * u, atol=1e-9)


@given(vec3, vec3)
@settings(max_examples=200, deadline=None)
def test_boxplus_boxminus_round_trip(a, d):
    R = so3.exp(2.5 * a)
    delta = 1.7 * d  # |δ| < π, where ⊟ inverts ⊞
    np.testing.assert_allclose(so3.boxminus(so3.boxplus(R, delta), R), delta, atol=1e-9)
    R2 = so3.exp(3.0 * d)
    np.testing.assert_allclose(so3.boxplus(R, so3.boxminus(R2, R)), R2, atol=1e-9)


@given(vec3)
@settings(max_examples=100, deadline=None)
def test_hat_vee_and_cross(w):
    v = np.array([0.3, -0.2, 0.7])
    np.testing.assert_allclose(so3.hat(w) @ v, np.cross(w, v), atol=1e-15)
    np.testing.assert_allclose(so3.vee(so3.hat(w)), w, atol=1e-15)


@given(vec3)
@settings(max_examples=100, deadline=None)
def test_right_jacobian_matches_numeric(w):
    w = 2.0 * w
    J = so3.right_jacobian(w)
    h = 1e-6
    num = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        num[:, i] = (so3.boxminus(so3.exp(w + e), so3.exp(w)) - so3.boxminus(so3.exp(w - e), so3.exp(w))) / (2 * h)
    np.testing.assert_allclose(J, num, atol=1e-7)


def test_vectorised_over_leading_axes():
    rng = np.random.default_rng(1)
    w = rng.normal(size=(4, 5, 3))
    R = so3.exp(w)
    assert R.shape == (4, 5, 3, 3)
    for i in range(4):
        for j in range(5):
            np.testing.assert_allclose(R[i, j], so3.exp(w[i, j]), atol=1e-15)
    ww = so3.log(R)
    np.testing.assert_allclose(so3.exp(ww), R, atol=1e-12)
