import numpy as np
import pytest

from graycal.errors import EstimationError
from graycal.models.rolling_shutter import row_time_s, solve_row_times


def test_row_time_follows_the_convention():
    # image stamped 2.0 s (camera clock), shift 0.1 s, row 480 at 41.8 us/row
    assert row_time_s(2.0, 480.0, 0.1, 41.8e-6) == pytest.approx(2.0 + 0.1 + 480 * 41.8e-6)
    np.testing.assert_allclose(
        row_time_s(np.array([0.0, 1.0]), np.array([0.0, 960.0]), -0.05, 1e-5), [-0.05, 1.0 - 0.05 + 960 * 1e-5]
    )


def test_fixed_point_of_a_point_moving_down_the_image():
    # a point moving at 2000 px/s downwards: v(t) = 100 + 2000 t
    def rows(t):
        return 100.0 + 2000.0 * t

    ld = 40e-6
    v, t = solve_row_times(rows, np.array([0.0, 0.5]), 0.0, ld)
    exact = (100.0 + 2000.0 * np.array([0.0, 0.5])) / (1.0 - 2000.0 * ld)
    np.testing.assert_allclose(v, exact, rtol=1e-12)
    np.testing.assert_allclose(t, np.array([0.0, 0.5]) + v * ld)


def test_fixed_point_fails_loudly_when_it_cannot_converge():
    with pytest.raises(EstimationError):
        solve_row_times(lambda t: 1e9 * t, np.array([1.0]), 0.0, 1e-6, max_iter=5)


def test_a_point_racing_outside_the_image_is_unseen_not_an_error():
    """Wild motion: a point near the camera's plane moves a million rows per second; in a
    simulation it comes back as NaN (unseen) while the ordinary point still converges."""

    def rows(t):
        return np.array([100.0, 5000.0]) + np.array([2000.0, 1e9]) * t

    v, t = solve_row_times(rows, np.array([0.0, 1.0]), 0.0, 40e-6, max_iter=20, image_rows=480)
    assert v[0] == pytest.approx(100.0 / (1.0 - 2000.0 * 40e-6), rel=1e-12)
    assert np.isnan(v[1]) and np.isnan(t[1])
    with pytest.raises(EstimationError):  # without the image's extent it still fails loudly
        solve_row_times(rows, np.array([0.0, 1.0]), 0.0, 40e-6, max_iter=20)
