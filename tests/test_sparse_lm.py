"""The sparse Levenberg-Marquardt solver against scipy.optimize.least_squares."""

import numpy as np
import pytest
from scipy import sparse
from scipy.optimize import least_squares

from graycal.estimate.batch.sparse_lm import BandedBorderFactor, levenberg_marquardt, robust_cost, robust_weights


def _problem(n_outliers: int):
    """Piecewise exponential decays: 40 independent (amplitude, rate) pairs, each seen by 30
    samples, plus a shared offset - a sparse Jacobian with a dense column, like the refinement's."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 2.0, 30)
    a_true, k_true, off_true = rng.uniform(1, 3, 40), rng.uniform(0.5, 2.0, 40), 0.3
    y = a_true[:, None] * np.exp(-k_true[:, None] * t) + off_true + rng.normal(0, 0.01, (40, 30))
    y.flat[rng.choice(y.size, n_outliers, replace=False)] += 1.0

    def fun(z):
        a, k, off = z[:40], z[40:80], z[80]
        return ((a[:, None] * np.exp(-k[:, None] * t) + off - y) / 0.01).ravel()

    def jac(z):
        a, k = z[:40], z[40:80]
        e = np.exp(-k[:, None] * t)
        rows = np.arange(1200)
        grp = np.repeat(np.arange(40), 30)
        data = np.concatenate([e.ravel(), (-a[:, None] * t * e).ravel(), np.ones(1200)]) / 0.01
        return sparse.csr_matrix(
            (data, (np.tile(rows, 3), np.concatenate([grp, 40 + grp, np.full(1200, 80)]))), shape=(1200, 81)
        )

    z0 = np.concatenate([np.full(40, 2.0), np.full(40, 1.0), [0.0]])
    return fun, jac, z0


@pytest.mark.parametrize("loss, n_outliers", [("linear", 0), ("huber", 30), ("cauchy", 30)])
def test_reaches_scipys_minimum_and_information(loss, n_outliers):
    fun, jac, z0 = _problem(n_outliers)
    ours = levenberg_marquardt(fun, jac, z0, max_iterations=50, ftol=1e-12, loss=loss, f_scale=3.0)
    with np.errstate(over="ignore", invalid="ignore"):  # scipy's trial steps overflow the exponential too
        ref = least_squares(
            fun, z0, jac=jac, loss=loss, f_scale=3.0, method="trf", x_scale="jac", ftol=1e-14, xtol=1e-14, gtol=1e-14
        )
    assert ours.converged
    assert ours.cost == pytest.approx(ref.cost, rel=1e-8)
    assert np.allclose(ours.x, ref.x, atol=1e-6)
    assert ours.cost == pytest.approx(robust_cost(ours.fun, loss, 3.0))
    J = jac(ours.x).toarray()
    w = robust_weights(ours.fun, loss, 3.0)
    assert np.allclose(ours.information.toarray(), J.T @ (w[:, None] * J), rtol=1e-10, atol=1e-6)


def test_robust_weights_follow_scipys_losses():
    r = np.array([0.0, 2.0, 3.0, 6.0, -12.0])
    assert np.allclose(robust_weights(r, "linear", 3.0), 1.0)
    assert np.allclose(robust_weights(r, "huber", 3.0), [1, 1, 1, 0.5, 0.25])
    assert np.allclose(robust_weights(r, "cauchy", 3.0), 1 / (1 + (r / 3) ** 2))
    with pytest.raises(ValueError, match="unknown loss"):
        robust_weights(r, "tukey", 3.0)


def test_non_finite_start_is_an_error():
    fun, jac, z0 = _problem(0)
    with pytest.raises(ValueError, match="not finite"):
        levenberg_marquardt(lambda z: fun(z) * np.nan, jac, z0)


def test_banded_border_factor_solves_and_gives_the_border_covariance():
    rng = np.random.default_rng(1)
    m, u, nb = 60, 5, 4
    band = sparse.diags([rng.normal(size=m - abs(k)) for k in range(-u, u + 1)], list(range(-u, u + 1)))
    J = sparse.vstack([band, sparse.eye(m)]).tocsr()
    J = sparse.hstack([J, sparse.csr_matrix(rng.normal(size=(J.shape[0], nb)))]).tocsr()
    A = (J.T @ J).tocsc()  # banded (half-bandwidth 2u) plus a dense border
    F = BandedBorderFactor(A, m, 2 * u)
    g = rng.normal(size=m + nb)
    assert np.allclose(F.solve(g), np.linalg.solve(A.toarray(), g))
    assert np.allclose(F.border_covariance(), np.linalg.inv(A.toarray())[m:, m:])
    with pytest.raises(ValueError, match="not banded"):
        BandedBorderFactor(A, m, u)
    with pytest.raises(np.linalg.LinAlgError):
        BandedBorderFactor(-A, m, 2 * u)
