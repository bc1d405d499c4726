"""The generic manifold UKF: exact on linear-Gaussian models, stable on rotations."""

import numpy as np
import pytest

from graycal.estimate.filter import ukf
from graycal.estimate.state.layout import Block, SigmaPoints, StateLayout
from graycal.geometry import so3


def _kalman(x, P, F, Q, H, R, z):
    x = F @ x
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    nu = z - H @ x
    return x + K @ nu, P - K @ S @ K.T, nu, S


@pytest.mark.parametrize("alpha, beta, iterations", [(1.0, 0.0, 1), (0.5, 2.0, 1), (1e-2, 2.0, 1), (1.0, 0.0, 3)])
def test_equals_the_kalman_filter_on_a_linear_gaussian_model(alpha, beta, iterations):
    rng = np.random.default_rng(0)
    n, m = 5, 3
    layout = StateLayout((Block("a", "vec", 2), Block("b", "vec", 3)))
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    H = rng.normal(size=(m, n))
    A = rng.normal(size=(n, n))
    Q = 0.01 * A @ A.T + 1e-3 * np.eye(n)
    R = np.diag([0.5, 0.2, 0.1])
    w = ukf.UkfWeights.make(n, alpha, beta)
    x_kf = x_u = rng.normal(size=n)
    P_kf = P_u = np.eye(n)
    for _ in range(50):
        z = rng.normal(size=m)
        x_kf, P_kf, nu_kf, S_kf = _kalman(x_kf, P_kf, F, Q, H, R, z)
        x_u, P_u = ukf.predict(layout, x_u, P_u, lambda X: X @ F.T, Q, w)
        x_u, P_u, rec = ukf.update(layout, x_u, P_u, z, lambda sp: sp.storage() @ H.T, R, w, iterations=iterations)
        np.testing.assert_allclose(rec.innovation, nu_kf, atol=1e-10)
        np.testing.assert_allclose(rec.S, S_kf, atol=1e-10)
    np.testing.assert_allclose(x_u, x_kf, atol=1e-10)
    np.testing.assert_allclose(P_u, P_kf, atol=1e-10)
    assert rec.nis == pytest.approx(float(nu_kf @ np.linalg.solve(S_kf, nu_kf)), rel=1e-9)
    sign, logdet = np.linalg.slogdet(S_kf)
    assert rec.log_det_S == pytest.approx(logdet, rel=1e-9)


def _three_block_state(rng):
    """A vector, a rotation and a vector block, a random state and covariance around it."""
    layout = StateLayout((Block("a", "vec", 3), Block("R", "rot"), Block("c", "vec", 4)))
    x = layout.pack({"a": rng.normal(size=3), "R": so3.exp(rng.normal(size=3)), "c": rng.normal(size=4)})
    A = rng.normal(size=(10, 10))
    P = 0.01 * A @ A.T + 1e-3 * np.eye(10)
    return layout, x, P


def test_restricted_sigma_points_give_the_same_update_for_a_measurement_of_few_blocks():
    rng = np.random.default_rng(1)
    layout, x, P = _three_block_state(rng)
    H = rng.normal(size=(2, 3))

    def h(sp):  # reads block "a" only (linear), so both updates are exact and must agree
        return sp.get("a") @ H.T

    z = rng.normal(size=2)
    R = 0.1 * np.eye(2)
    full = ukf.update(layout, x, P, z, h, R, ukf.UkfWeights.make(10))
    reads = layout.tangent_indices(["a"])
    part = ukf.update(layout, x, P, z, h, R, ukf.UkfWeights.make(reads.size), reads=reads)
    np.testing.assert_allclose(part[0], full[0], atol=1e-12)
    np.testing.assert_allclose(part[1], full[1], atol=1e-12)


@pytest.mark.parametrize("with_gate, keep_S", [(False, True), (True, False)])
def test_low_rank_update_equals_the_dense_update_for_many_rows_of_diagonal_noise(with_gate, keep_S):
    """R given as its diagonal takes the Woodbury route (m = 40 rows > 2r+1 = 15 sigma points);
    on a nonlinear h reading two blocks it must give the dense update's numbers."""
    rng = np.random.default_rng(7)
    layout, x, P = _three_block_state(rng)
    pts = rng.normal(size=(20, 3))

    def h(sp):  # 20 points rotated by R and shifted by a, seen as (x/z', y/z') with z' = z + 5
        q = np.einsum("nij,mj->nmi", sp.get("R"), pts) + sp.get("a")[:, None, :]
        return (q[..., :2] / (q[..., 2:] + 5.0)).reshape(sp.n, -1)

    z = h(SigmaPoints(layout, x, np.zeros((1, 10))))[0] + rng.normal(scale=0.01, size=40)
    z[6:8] += 5.0  # one outlying pair for the gate
    r = np.full(40, 1e-4) * rng.uniform(0.5, 2.0, size=40)
    reads = layout.tangent_indices(["a", "R"])
    w = ukf.UkfWeights.make(reads.size)
    gate = None
    if with_gate:

        def gate(nu, S2):
            d2 = np.einsum("ki,kij,kj->k", nu.reshape(-1, 2), np.linalg.inv(S2), nu.reshape(-1, 2))
            return np.repeat(d2 < 50.0, 2)

    dense = ukf.update(layout, x, P, z, h, np.diag(r), w, gate=gate, keep_S=keep_S, reads=reads)
    low = ukf.update(layout, x, P, z, h, r, w, gate=gate, keep_S=keep_S, reads=reads)
    np.testing.assert_allclose(low[0], dense[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(low[1], dense[1], rtol=0, atol=1e-13)
    assert low[2].nis == pytest.approx(dense[2].nis, rel=1e-9)
    assert low[2].log_det_S == pytest.approx(dense[2].log_det_S, rel=1e-12)
    assert low[2].n_gated == dense[2].n_gated == (2 if with_gate else 0)
    if keep_S:
        np.testing.assert_allclose(low[2].S, dense[2].S, atol=1e-15)
    else:
        assert low[2].S is None


@pytest.mark.parametrize(
    "gate, n_gated",
    [
        (None, 0),
        (ukf.PairGate(50.0), 2),  # the outlying pair dropped
        (ukf.PairGate(1e-6), 0),  # most pairs fail: the prediction is off, the frame used whole
        (ukf.PairGate(1e-6, 1e-9), 40),  # ... unless its median innovation is too large: all dropped
    ],
)
def test_compiled_low_rank_update_equals_the_dense_update(gate, n_gated):
    """The low-rank route with a ``PairGate`` or none and no S kept runs compiled
    (``ukf_kernels.low_rank_update``, with numba); it must give the dense update's numbers,
    the gate's whole-frame rule included."""
    rng = np.random.default_rng(11)
    layout, x, P = _three_block_state(rng)
    pts = rng.normal(size=(20, 3))

    def h(sp):
        q = np.einsum("nij,mj->nmi", sp.get("R"), pts) + sp.get("a")[:, None, :]
        return (q[..., :2] / (q[..., 2:] + 5.0)).reshape(sp.n, -1)

    z = h(SigmaPoints(layout, x, np.zeros((1, 10))))[0] + rng.normal(scale=0.01, size=40)
    z[10:12] += 5.0
    r = np.full(40, 1e-4) * rng.uniform(0.5, 2.0, size=40)
    reads = layout.tangent_indices(["R", "a"])
    w = ukf.UkfWeights.make(reads.size)
    dense = ukf.update(layout, x, P, z, h, np.diag(r), w, gate=gate, keep_S=False, reads=reads)
    low = ukf.update(layout, x, P, z, h, r, w, gate=gate, keep_S=False, reads=reads)
    assert low[2].n_gated == dense[2].n_gated == n_gated
    np.testing.assert_allclose(low[0], dense[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(low[1], dense[1], rtol=0, atol=1e-13)
    np.testing.assert_allclose(low[2].innovation, dense[2].innovation, rtol=0, atol=1e-14)
    assert low[2].nis == pytest.approx(dense[2].nis, rel=1e-9, abs=1e-12)
    assert low[2].log_det_S == pytest.approx(dense[2].log_det_S, rel=1e-12, abs=1e-12)
    assert low[2].dof == dense[2].dof == 40 - n_gated


def test_rotation_state_stays_on_the_manifold_over_a_long_run():
    """Attitude tracking from noisy rate (process) and noisy direction measurements."""
    rng = np.random.default_rng(2)
    layout = StateLayout((Block("R", "rot"),))
    w = ukf.UkfWeights.make(3)
    R_true = np.eye(3)
    x = layout.pack({"R": np.eye(3)})
    P = np.eye(3) * 0.1
    Q = np.eye(3) * 1e-4
    Rm = np.eye(6) * 1e-3
    refs = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    for k in range(5000):
        omega = np.array([0.3, -0.2, 0.5]) * np.sin(0.01 * k)
        R_true = R_true @ so3.exp(omega * 0.01)
        x, P = ukf.predict(
            layout, x, P, lambda X: layout.boxplus(X, np.broadcast_to(omega * 0.01, (X.shape[0], 3))), Q, w
        )
        z = (refs @ R_true).reshape(-1) + rng.normal(0, 0.03, 6)  # R^T r in the body frame
        x, P, _ = ukf.update(
            layout, x, P, z, lambda sp: np.einsum("kj,nji->nki", refs, sp.get("R")).reshape(-1, 6), Rm, w
        )
    R_est = layout.get(x, "R")
    assert np.abs(R_est.T @ R_est - np.eye(3)).max() < 1e-10
    assert abs(np.linalg.det(R_est) - 1.0) < 1e-10
    err = so3.boxminus(R_true, R_est)
    assert np.linalg.norm(err) < 5 * np.sqrt(np.trace(P))
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_step_record_loglik_is_the_gaussian_density():
    rec = ukf.StepRecord(0.0, np.zeros(1), np.array([1.0, -2.0]), np.diag([2.0, 3.0]), 0.5 + 4.0 / 3.0, np.log(6.0), 2)
    from scipy.stats import multivariate_normal

    assert rec.loglik == pytest.approx(multivariate_normal(np.zeros(2), np.diag([2.0, 3.0])).logpdf([1.0, -2.0]))


def test_a_broken_covariance_is_reported_not_silently_used():
    from graycal.errors import EstimationError

    with pytest.raises(EstimationError, match="not positive definite"):
        ukf.robust_cholesky(-np.eye(3))


def test_iterated_update_moves_toward_the_exact_posterior_of_an_informative_measurement():
    """A precise nonlinear measurement against a wide prior: the plain update linearises over
    the prior, the iterated one over the posterior and lands nearer the true posterior mean
    (importance-sampled)."""
    layout = StateLayout((Block("a", "vec", 3),))
    x0, P0, R = np.array([1.0, 2.0, 0.5]), np.diag([0.2, 0.2, 0.1]), np.eye(2) * 1e-3
    rng = np.random.default_rng(1)

    def h(X):
        return np.stack([X[..., 0] * X[..., 1] + X[..., 2], X[..., 0] + X[..., 1] ** 2], -1)

    z = h(rng.multivariate_normal(x0, P0)) + rng.normal(0, np.sqrt(1e-3), 2)
    S = rng.multivariate_normal(x0, P0, 400_000)
    lw = -0.5 * np.sum((z - h(S)) ** 2, 1) / 1e-3
    wts = np.exp(lw - lw.max())
    exact = (S * wts[:, None]).sum(0) / wts.sum()
    w = ukf.UkfWeights.make(3)
    err = [
        np.linalg.norm(
            ukf.update(layout, x0, P0, z, lambda sp: h(sp.storage()), R, w, iterations=k, reads=np.arange(3))[0] - exact
        )
        for k in (1, 2, 3)
    ]
    assert err[1] < 0.5 * err[0] and err[2] < 0.5 * err[0], err
