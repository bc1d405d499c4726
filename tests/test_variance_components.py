"""Variance-component estimation: known noise recovered on a linear toy and on a short simulation."""

import numpy as np
import pytest
from scipy import sparse

from graycal.estimate.batch.variance_components import group_traces, group_variances
from graycal.estimate.options import NoiseOptions
from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
from tests.golden import file_diagnostics
from tests.test_calib_filter import perturbed_start


def _toy(rng, sigmas=(0.3, 2.0), n=(4000, 1500), n_x=600, n_b=700):
    """Two groups of linear observations of ``x`` with noise ``sigmas``: the first sees the
    ``n_x`` shared variables, the second those and ``n_b`` variables of its own (as the IMU
    samples alone see the spline between frames), so its redundancy is far below its size."""
    A1 = sparse.hstack(
        [
            sparse.random(n[0], n_x, density=0.02, random_state=rng) + sparse.eye(n[0], n_x),
            sparse.csr_matrix((n[0], n_b)),
        ]
    ).tocsr()
    own = sparse.csr_matrix(
        (np.ones(2 * n_b), (rng.integers(0, n[1], 2 * n_b), np.tile(np.arange(n_b), 2))), shape=(n[1], n_b)
    )
    A2 = sparse.hstack([sparse.random(n[1], n_x, density=0.02, random_state=rng), own + sparse.eye(n[1], n_b)]).tocsr()
    x = rng.normal(size=n_x + n_b)
    y1 = A1 @ x + rng.normal(0, sigmas[0], n[0])
    y2 = A2 @ x + rng.normal(0, sigmas[1], n[1])
    return A1, A2, y1, y2


def test_group_traces_match_the_exact_traces():
    rng = np.random.default_rng(0)
    A1, A2, *_ = _toy(rng)
    J = sparse.vstack([A1, A2 / 3.0]).tocsr()
    H = (J.T @ J).toarray()
    Hi = np.linalg.inv(H)
    groups = {"a": np.arange(A1.shape[0]), "b": A1.shape[0] + np.arange(A2.shape[0])}
    est = group_traces(J, groups, lambda Z: Hi @ Z, n_probes=256)
    for name, rows in groups.items():
        Jk = J[rows].toarray()
        exact = float(np.trace(Hi @ Jk.T @ Jk))
        assert abs(est[name] - exact) < 0.02 * exact + 2.0, (name, est[name], exact)


def test_iterated_variance_components_recover_both_sigmas_from_a_wrong_start():
    rng = np.random.default_rng(1)
    true = (0.3, 2.0)
    A1, A2, y1, y2 = _toy(rng, true)
    s = np.array([1.0, 1.0])  # both wrong, by 3x and 0.5x
    groups = {"a": np.arange(A1.shape[0]), "b": A1.shape[0] + np.arange(A2.shape[0])}
    for _ in range(20):
        J = sparse.vstack([A1 / s[0], A2 / s[1]]).tocsr()
        b = np.r_[y1 / s[0], y2 / s[1]]
        H = (J.T @ J).toarray()
        x = np.linalg.solve(H, J.T @ b)
        f = J @ x - b
        gv = group_variances(f, J, groups, lambda Z: np.linalg.solve(H, Z))
        s = s * np.array([gv["a"].factor, gv["b"].factor])
        if all(abs(g.chi2 - 1) < 1e-4 for g in gv.values()):
            break
    assert np.all(np.abs(s / np.array(true) - 1) < 0.05), s
    # without the redundancy term the second group (half its information spent on x) looks quieter
    naive = np.sqrt(np.sum((f[groups["b"]] * s[1]) ** 2) / groups["b"].size)
    assert naive < 0.9 * true[1]
    # the reported relative 1-sigma is of the size of the estimate's scatter: 1 / sqrt(2 redundancy)
    assert 0.005 < gv["b"].relative_std < 0.05


@pytest.mark.slow
def test_refinement_identifies_imu_and_corner_noise_from_a_start_3x_off():
    """20 s of the reference scenario; densities started 3x off, pixel noise 2x: the
    refinement's variance components land within 5 % (accel, gyro) and 2 % (corners) of the
    truth, and each group's chi2 per redundancy is 1 at the end."""
    rec, truth = simulate(REFERENCE.replace(duration_s=20.0), seed=7)
    start = perturbed_start(truth, np.random.default_rng(7))
    n = truth.noise
    wrong = type(n)(n.accel_noise_density * 3, n.gyro_noise_density / 3, pixel_noise_std_px=2.0)
    cal, _ = calibrate_from_initial(rec, start, CalibrateOptions(noise=NoiseOptions(start=wrong)))
    d = file_diagnostics(cal)
    assert d["noise_mode"].startswith("variance components")
    assert abs(cal.noise.accel_noise_density / n.accel_noise_density - 1) < 0.05
    assert abs(cal.noise.gyro_noise_density / n.gyro_noise_density - 1) < 0.05
    assert abs(cal.noise.pixel_noise_std_px / n.pixel_noise_std_px - 1) < 0.02
    for name, g in d["refine_groups"].items():
        assert abs(g["chi2"] - 1) < 0.03, (name, g)
    assert d["noise_filter"]["gyro_noise_density"] == wrong.gyro_noise_density  # what the filter ran with, side by side
    assert 0 < cal.noise_std["gyro_noise_density"] < 0.05 * cal.noise.gyro_noise_density
