"""Noise identification by the filter's innovation likelihood."""

import dataclasses

import numpy as np
import pytest

from graycal.errors import EstimationError
from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
from graycal.estimate.noise_id import NoiseIdOptions, _quadratic, _stencil, curvature_std, identify_noise
from graycal.models.params import NoiseParams
from graycal.sim.scenario import scenario_from_dict
from graycal.sim.simulate import simulate

DEG = np.pi / 180
OPTS = FilterOptions(fixed=("principal_point",), keep_S=False)


def test_stencil_fit_recovers_a_quadratic_exactly():
    H0 = np.array([[4.0, 1.0], [1.0, 3.0]])
    g0 = np.array([-2.0, 0.5])
    f = lambda d: 7.0 + g0 @ d + 0.5 * d @ H0 @ d  # noqa: E731
    pts = _stencil(2, 0.1)
    g, H, side = _quadratic(np.array([f(p) for p in pts]), 2, 0.1)
    np.testing.assert_allclose(g, g0, atol=1e-9)
    np.testing.assert_allclose(H, H0, atol=1e-9)
    assert not side.any()
    vals = np.array([f(p) for p in pts])
    vals[2] = np.inf  # the filter diverged at -h on axis 0: one-sided, never step there
    g, H, side = _quadratic(vals, 2, 0.1)
    assert side[0] == -1 and H[0, 0] == 0 and H[0, 1] == 0


def test_sigma_from_curvature_is_the_delta_method_or_nothing():
    H = np.array([[4.0, 1.0], [1.0, 2.0]])
    u = np.log([2.0, 3.0])
    sd = curvature_std(("a", "b"), u, H)
    expected = np.exp(u) * np.sqrt(np.diag(2.0 * np.linalg.inv(H)))
    np.testing.assert_allclose([sd["a"], sd["b"]], expected, rtol=1e-12)
    # an indefinite fit (saddle) or a one-sided one gives no sigma, never a clipped 0
    for bad in (np.array([[1.0, 2.0], [2.0, 1.0]]), None):
        assert all(np.isnan(v) for v in curvature_std(("a", "b"), u, bad).values())


@pytest.fixture(scope="module")
def recording():
    sc = scenario_from_dict({"duration_s": 25.0, "imu": {"accel_noise_density": 0.05, "gyro_noise_density": 0.3 * DEG}})
    return simulate(sc, seed=7)


@pytest.mark.slow
def test_identifies_the_densities_from_a_start_3x_off(recording):
    rec, truth = recording
    start = dataclasses.replace(truth.noise, accel_noise_density=0.15, gyro_noise_density=0.1 * DEG)
    cam, imu = truth.cameras["cam0"], truth.imu
    res = identify_noise(rec, "cam0", cam, imu, start, OPTS, NoiseIdOptions(jobs=2))
    a, g = res.noise.accel_noise_density, res.noise.gyro_noise_density
    assert abs(a / 0.05 - 1) < 0.15 and abs(g / (0.3 * DEG) - 1) < 0.15, (a, g)
    assert res.converged and not res.at_bound
    # the reported 1-sigma is in proportion to the scatter one expects from ~2500 samples/axis
    assert 0 < res.std["accel_noise_density"] / a < 0.05 and 0 < res.std["gyro_noise_density"] / g < 0.05
    # the optimum's criterion is the lowest evaluated, up to the stopping tolerance (a change
    # of 1 in -2 log L is a likelihood ratio of 1.6), and far below the start's
    crit = [J for _, J in res.evaluations]
    assert res.criterion <= min(crit) + 1.0 and crit[0] > res.criterion + 100
    assert res.filter_result.neg_log_likelihood() == pytest.approx(res.criterion)


def _score(cal, truth) -> float:
    """Sum of |error| / reference bound over the parameters the noise level affects most."""
    c, t = cal.cameras["cam0"], truth.cameras["cam0"]
    e = [
        np.abs(c.t_C_I - t.t_C_I).max() / 0.005,
        abs(c.timeshift_cam_imu_s - t.timeshift_cam_imu_s) / 1e-3,
        abs(c.intrinsics[0] - t.intrinsics[0]) / 1.0,
        abs(c.line_delay_s - t.line_delay_s) / 0.5e-6,
        np.abs(cal.imu.accelerometer.bias - truth.imu.accelerometer.bias).max() / 0.02,
        np.abs(cal.imu.gyroscope.bias - truth.imu.gyroscope.bias).max() / 0.002,
    ]
    return float(np.sum(e))


@pytest.mark.slow
def test_identification_beats_fixed_wrong_densities(recording):
    rec, truth = recording
    cam, imu = truth.cameras["cam0"], truth.imu
    ident = identify_noise(rec, "cam0", cam, imu, NoiseParams(0.2, 0.2 * DEG), OPTS, NoiseIdOptions(jobs=2))
    scores = {"identified": _score(ident.filter_result.calibration, truth)}
    for name, (a, g) in {"0.2/0.2": (0.2, 0.2 * DEG), "0.001/0.001": (0.001, 0.001 * DEG)}.items():
        try:
            res = run_calibration_filter(rec, "cam0", cam, imu, NoiseParams(a, g), OPTS)
            scores[name] = _score(res.calibration, truth)
        except EstimationError:
            scores[name] = np.inf  # diverged: worse than anything
    assert scores["identified"] < scores["0.2/0.2"] and scores["identified"] < scores["0.001/0.001"], scores
