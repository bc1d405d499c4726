"""The time-cluster sandwich that inflates the refinement's 1-sigma (robust_covariance)."""

import numpy as np
import pytest

from graycal.estimate.batch.normal_equations import BlockJacobian, RowBlocks
from graycal.estimate.batch.robust_covariance import _scores, residual_maker, time_cluster_inflation
from graycal.estimate.batch.sparse_lm import BandedBorderFactor


def _toy(rng, n_ctrl=240, K=4000, R=3, nc=4):
    """A linear least-squares problem in the refinement's block form: ``K`` blocks of ``R`` rows,
    each on 6 consecutive control points (36 motion columns) and ``nc`` calibration columns,
    with a weak prior on the calibration. Returns ``(J, factor, start)``."""
    start = np.sort(rng.integers(0, n_ctrl - 5, K))
    Jm = rng.normal(size=(K, R, 36))
    Jc = rng.normal(size=(K, R, nc)) + 0.5
    block = RowBlocks(0, R, 0, start, Jm, Jc, np.arange(nc))
    J = BlockJacobian(6 * n_ctrl, nc, K * R + nc, {"rows": [block]}, (K * R, 0.05 * np.eye(nc)))
    A, _ = J.normal_equations(np.zeros(J.n_rows))
    return J, BandedBorderFactor.from_system(A), start


def test_cluster_scores_andresidual_maker_equal_the_dense_products():
    """``border_columns``: ``H⁻¹``'s calibration columns; ``_scores``: every cluster's
    ``Aᵀ J_cᵀ f_c``; ``residual_maker``: ``ε - J H⁻¹ Jᵀ ε`` for three draws at once - all against
    the sparse matrix and a dense inverse."""
    rng = np.random.default_rng(0)
    J, factor, start = _toy(rng, n_ctrl=60, K=500)
    Js = J.tocsr().toarray()
    H = Js.T @ Js
    A = np.linalg.inv(H)[:, J.n_motion :]
    f = rng.normal(size=J.n_rows)
    A_m, A_c = factor.border_columns()
    np.testing.assert_allclose(np.vstack([A_m, A_c]), A, rtol=1e-8, atol=1e-10 * np.abs(A).max())
    kpc = 7
    G = _scores(J, f[:, None], A_m, A_c, kpc, 60 // kpc + 1)[0]
    cluster = np.repeat(start // kpc, 3)
    ref = np.zeros_like(G)
    data = slice(0, 1500)
    for c in np.unique(cluster):
        rows = np.flatnonzero(cluster == c)
        ref[c] = A.T @ (Js[data][rows].T @ f[data][rows])
    np.testing.assert_allclose(G, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    eps = rng.standard_normal((J.n_rows, 3))
    ref = eps - Js @ np.linalg.solve(H, Js.T @ eps)
    np.testing.assert_allclose(residual_maker(J, factor, eps.copy()), ref, atol=1e-9)


@pytest.mark.parametrize(
    "offset_std, offset_window, lags",
    [(0.0, 2, 0), (0.0, 2, 2), (1.5, 2, 0), (1.5, 4, 2)],
)
def test_inflation_follows_the_variance_that_correlated_errors_give(offset_std, offset_window, lags):
    """Errors white plus, with ``offset_std``, one common offset per ``offset_window`` control
    points on all their rows (what a board-correlated corner error does), in clusters of 2
    control points. The estimate's exact variance is ``Aᵀ Jᵀ Σ_ε J A``; the variance ratio from
    the residuals of one draw follows it within its own spread (about 13-25 % at 118 windows) -
    also for offsets spanning two windows, through the neighbouring clusters' scores (``lags``)
    - and is about 1 for white errors, where the model's 1-sigma is right."""
    rng = np.random.default_rng(1)
    J, factor, start = _toy(rng)
    A_m, A_c = factor.border_columns()
    block = J.groups["rows"][0]
    n_data = block.Jm.shape[0] * 3
    group = start // offset_window
    Js = J.tocsr().toarray()[:n_data]
    JA = Js @ np.vstack([A_m, A_c])
    S = np.zeros((A_c.shape[1], A_c.shape[1]))  # Σ_g (Aᵀ J_gᵀ 1)(…)ᵀ over the offsets' groups
    for c in np.unique(group):
        s = JA[np.repeat(group == c, 3)].sum(axis=0)
        S += np.outer(s, s)
    true_ratio = 1.0 + offset_std**2 * np.diag(S) / np.diag(A_c)
    eps = rng.standard_normal(J.n_rows)
    eps[:n_data] += offset_std * np.repeat(rng.standard_normal(group.max() + 1)[group], 3)
    f = eps - J.tocsr() @ factor.solve(J.tocsr().T @ eps)  # the residuals at the least-squares solution
    inf = time_cluster_inflation(J, f, factor, knots_per_second=1.0, window_s=2.0, n_probes=8, lags=lags)
    assert inf.clusters >= 110
    if offset_std == 0.0:
        assert np.all(np.abs(inf.variance_ratio - 1.0) < 0.5), inf.variance_ratio
        assert np.mean(inf.sigma_factor) < 1.15
    else:
        assert np.all(true_ratio > 3.0)
        np.testing.assert_allclose(inf.variance_ratio, true_ratio, rtol=0.3)
    cov = factor.border_covariance()
    np.testing.assert_allclose(np.sqrt(np.diag(inf.apply(cov))), np.sqrt(np.diag(cov)) * inf.sigma_factor)


def test_offsets_across_windows_need_the_neighbouring_clusters():
    """Offsets spanning 4 control points, clusters of 2: without lags the sandwich misses the
    cross-window part (the ratio comes out well below the truth); with ``lags=2`` it does not."""
    rng = np.random.default_rng(5)
    J, factor, start = _toy(rng)
    n_data = J.groups["rows"][0].Jm.shape[0] * 3
    group = start // 4
    eps = rng.standard_normal(J.n_rows)
    eps[:n_data] += 1.5 * np.repeat(rng.standard_normal(group.max() + 1)[group], 3)
    f = eps - J.tocsr() @ factor.solve(J.tocsr().T @ eps)
    k0, k2 = (time_cluster_inflation(J, f, factor, 1.0, 2.0, n_probes=8, lags=lags).variance_ratio for lags in (0, 2))
    assert np.all(k2 > 1.4 * k0), (k0, k2)


def test_spline_row_blocks_with_dropped_corners_equal_the_dense_products():
    """The refinement's own Jacobian (corner rows in factored spline form, some corners dropped,
    IMU rows, the prior): cluster scores and white residuals against its sparse matrix."""
    from graycal.estimate.batch.problem import RefineProblem
    from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate

    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=2)
    filt = run_calibration_filter(
        rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, FilterOptions(keep_S=False)
    )
    prob = RefineProblem(rec, {"cam0": filt}, truth.noise, None, None)
    rng = np.random.default_rng(6)
    z = rng.normal(0.0, 1e-4, prob.n_motion + prob.nc)
    prob.sets[0].corner_keep[::5] = 0.0
    J = prob.jacobian(z)
    Js = J.tocsr().toarray()
    A, _ = J.normal_equations(np.zeros(J.n_rows))
    ridge = np.r_[np.full(A.m, 1e-6 * float(np.mean(A.ab[-1]))), np.zeros(prob.nc)]
    factor = BandedBorderFactor.from_system(A, ridge)
    H = Js.T @ Js + np.diag(ridge)
    A_m, A_c = factor.border_columns()
    Ainv = np.linalg.inv(H)[:, J.n_motion :]
    kpc = 10
    n_clusters = prob.n // kpc + 1
    f = prob.residuals(z)
    G = _scores(J, f[:, None], A_m, A_c, kpc, n_clusters)[0]
    ref = np.zeros_like(G)
    for blocks in J.groups.values():
        for b in blocks:
            rows = b.rows().reshape(b.start.size, -1)
            for k, c in enumerate(b.start // kpc):
                ref[c] += Ainv.T @ (Js[rows[k]].T @ f[rows[k]])
    np.testing.assert_allclose(G, ref, rtol=1e-6, atol=1e-7 * np.abs(ref).max())
    eps = rng.standard_normal((J.n_rows, 2))
    dropped = np.flatnonzero(prob.sets[0].corner_keep == 0)
    rows0 = (2 * dropped[:, None] + np.arange(2)).ravel()
    eps_ref = eps.copy()
    eps_ref[rows0] = 0.0
    expected = eps_ref - Js @ np.linalg.solve(H, Js.T @ eps_ref)
    np.testing.assert_allclose(residual_maker(J, factor, eps), expected, atol=1e-7)
