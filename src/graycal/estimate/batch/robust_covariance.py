"""How far the refinement's 1-sigma can be trusted when the residuals are not white: the
calibration covariance inflated by a time-cluster sandwich, calibrated against white noise.

**Why.** The refinement's covariance ``Σ = [H⁻¹]_θθ`` (``H = Jᵀ J``, the whitened problem's
Gauss-Newton information) assumes independent residuals. On real recordings they are not:
corner errors persist over frames (a board that is not flat, detection bias that depends on
the view, motion the spline smooths over) and the estimate's error is then several times
``√Σ`` while every per-residual check (chi2 per group 1.00, frame whiteness 0.7) reads ideal.

**The sandwich.** To first order the calibration error is a sum over the residuals,
``δθ = Aᵀ Jᵀ ε`` with ``A = H⁻¹ E_θ`` (the columns of ``H⁻¹`` of the calibration; from the
factor: ``A_c = S⁻¹``, ``A_m = -L⁻ᵀ W S⁻¹``). Split the rows into clusters ``c`` - time windows
of ``window_s``, by the first spline control point each row touches - and let errors be
correlated inside a cluster and independent between clusters. Then

    Var(δθ) = Σ_c E[s_c s_cᵀ],        s_c = Aᵀ J_cᵀ ε_c      (the cluster's score)

whatever the correlation inside a window (the cluster-robust, or Liang-Zeger, sandwich). With
``ε`` unknown the scores come from the residuals, ``ŝ_c = Aᵀ J_cᵀ f_c``. Errors correlated
beyond one window are allowed for as in Newey-West's estimator: per parameter
``M = Σ_c ŝ_c² + 2 Σ_{l=1..L} (1 - l/(L+1)) Σ_c ŝ_c ŝ_{c+l}`` (Bartlett weights, ``L = lags``).

**Calibrated against white noise.** Residuals are smaller than the errors by what the fit
absorbs (``f = (I - J H⁻¹ Jᵀ) ε``), and a spline at 100 knots/s absorbs much of a 200-Hz IMU's
noise, so ``M`` underestimates ``Var(δθ)`` by a parameter-dependent factor. The same estimator applied to residuals of *white* noise,
``f_w = ε_w - J H⁻¹ Jᵀ ε_w`` with ``ε_w ~ N(0, I)`` (``n_probes`` draws, one solve each),
carries the same shrinkage: ``M_w``. Their ratio per parameter,

    k_i = (M_ii + P_ii) / (E[M_w]_ii + P_ii),      P = A_cᵀ J_pᵀ J_p A_c   (the prior's share)

is about 1 when the residuals are as white as the model says, and the variance factor that the
correlation adds when they are not. Under white errors ``k`` scatters about 1 by
``s_k = √(2 (1 + 2 Σ_l w_l²) / n_eff)``, ``n_eff = (Σ_c v_c)² / Σ_c v_c²`` the effective number of
windows (``v_c`` a window's score variance, from the white draws: a few well-excited windows
carrying most of the information make it small; 0.3-0.5 on the 60-s reference scenario). The
reported covariance is ``D Σ D`` with ``D = diag(√max(1, k_i - 2 s_k,i))``: a 1-sigma is
inflated only by what white errors would give less than once in 40, the model's correlations
are kept, and no 1-sigma is ever made smaller.

**Measured** (docs/method.md §3b): on white simulated errors the factors average 1.00-1.02
(largest 1.24) and the NEES per dimension is unchanged; on the EuRoC recording the two halves,
calibrated separately, differ by 21 white-noise 1-sigma (rms) and by 2.4 inflated ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from graycal._numba import njit
from graycal.estimate.batch.normal_equations import BlockJacobian, SplineRowBlocks
from graycal.estimate.batch.sparse_lm import BandedBorderFactor

NULL_MARGIN = 2.0  # the excess of k over 1, in its white-noise spreads, that counts as correlation


@njit(cache=True)
def _motion_entry(Jm, w, V, k, a, q):  # pragma: no cover - compiled
    """``Jm[k, a, q]`` of a row block, or ``w[k, q // 6] V[k, a, q % 6]`` of a spline row block
    (``w`` non-empty; ``Jm`` then a placeholder)."""
    if w.shape[0] > 0:
        return w[k, q // 6] * V[k, a, q % 6]
    return Jm[k, a, q]


@njit(cache=True)
def _rows_times(start, Jm, w, V, Jc, cols, x_m, x_c, out):  # pragma: no cover - compiled
    """``out[k, a, :] = Jm[k, a] · x_m[6 start_k : 6 start_k + 36, :] + Jc[k, a] · x_c[cols, :]``
    (``P`` right-hand sides in the last axis)."""
    K, R, nk = Jc.shape
    P = x_m.shape[1]
    for k in range(K):
        c0 = 6 * start[k]
        for a in range(R):
            for q in range(36):
                v = _motion_entry(Jm, w, V, k, a, q)
                if v != 0.0:
                    for i in range(P):
                        out[k, a, i] += v * x_m[c0 + q, i]
            for j in range(nk):
                v = Jc[k, a, j]
                if v != 0.0:
                    for i in range(P):
                        out[k, a, i] += v * x_c[cols[j], i]


@njit(cache=True)
def _cluster_gradients(cluster, base, start, Jm, w, V, Jc, cols, f, g_m, g_c):  # pragma: no cover - compiled
    """Each cluster's ``Jᵀ f`` over these rows, in place: ``g_m[i, c, 6 (start_k - base_c) + q]``
    (the cluster's motion columns from control point ``base_c`` on) and ``g_c[i, c, cols]`` for
    every right-hand side ``i`` of ``f (K, R, P)``."""
    K, R, nk = Jc.shape
    P = f.shape[2]
    for k in range(K):
        c = cluster[k]
        c0 = 6 * (start[k] - base[c])
        for a in range(R):
            for q in range(36):
                v = _motion_entry(Jm, w, V, k, a, q)
                if v != 0.0:
                    for i in range(P):
                        g_m[i, c, c0 + q] += v * f[k, a, i]
            for j in range(nk):
                v = Jc[k, a, j]
                if v != 0.0:
                    for i in range(P):
                        g_c[i, c, cols[j]] += v * f[k, a, i]


@dataclass(frozen=True)
class CovarianceInflation:
    """The result of :func:`time_cluster_inflation`: per calibration tangent entry the variance
    ratio ``k`` (residual-correlation sandwich over its white-noise value) and the factor
    ``√max(1, k)`` applied to the 1-sigma."""

    window_s: float
    clusters: int
    probes: int
    variance_ratio: np.ndarray  # k_i
    null_std: np.ndarray  # the spread of k_i that white errors give (k_i = 1 ± null_std)

    @property
    def sigma_factor(self) -> np.ndarray:
        """``√max(1, k - 2 null_std)``: a 1-sigma is inflated only by what white errors would not
        give once in 40."""
        return np.sqrt(np.maximum(self.variance_ratio - NULL_MARGIN * self.null_std, 1.0))

    def apply(self, cov: np.ndarray) -> np.ndarray:
        """``D cov D``, ``D = diag(sigma_factor)``."""
        d = self.sigma_factor
        return cov * np.outer(d, d)


_NONE3 = np.zeros((0, 0, 0))
_NONE2 = np.zeros((0, 0))


def _blocks(jac: BlockJacobian):
    """Every row block as ``(block, start, Jm, w, V, Jc)``, contiguous: a spline block's motion
    part stays factored (``w``, ``V``, with ``Jm`` a placeholder), a row block's ``Jm`` with
    ``w`` and ``V`` empty. Dropped corners' rows are as they are, not zero (no masked copies
    of ``V`` and ``Jc``): products ``Jᵀ x`` need ``x`` zero there, products ``J d`` are
    zeroed there afterwards (:func:`_zero_dropped`)."""
    for blocks in jac.groups.values():
        for b in blocks:
            start = b.start.astype(np.int64)
            if isinstance(b, SplineRowBlocks):
                parts = (_NONE3, np.ascontiguousarray(b.w), np.ascontiguousarray(b.V_all))
                Jc = b.Jc_all
            else:
                parts, Jc = (np.ascontiguousarray(b.Jm), _NONE2, _NONE3), b.Jc
            yield b, start, *parts, np.ascontiguousarray(Jc)


def _gradients(jac: BlockJacobian, f: np.ndarray, knots_per_cluster: int, n_clusters: int):
    """``Jᵀ f`` per time cluster of ``knots_per_cluster`` control points over the measurement rows,
    for each column of ``f (n_rows, P)``: motion part ``(P, clusters, 6 (knots_per_cluster + 6))``
    from each cluster's first control point on, calibration part ``(P, clusters, nc)``. ``f``
    must be zero on dropped corners' rows (residuals are; so are the white draws and the
    fixed blocks' columns)."""
    P = f.shape[1]
    base = knots_per_cluster * np.arange(n_clusters, dtype=np.int64)
    g_m = np.zeros((P, n_clusters, 6 * (knots_per_cluster + 6)))
    g_c = np.zeros((P, n_clusters, jac.nc))
    for b, start, Jm, w, V, Jc in _blocks(jac):
        fb = np.ascontiguousarray(b.take(f))
        cl = start // knots_per_cluster
        _cluster_gradients(cl, base, start, Jm, w, V, Jc, b.cols.astype(np.int64), fb, g_m, g_c)
    return g_m, g_c


def transpose_times(jac: BlockJacobian, x: np.ndarray) -> np.ndarray:
    """``Jᵀ x`` (n_motion + nc, P) for ``x (n_rows, P)``, prior rows included; ``x`` zero on
    dropped corners' rows (:func:`_gradients`)."""
    m = jac.n_motion
    g_m, g_c = _gradients(jac, x, m // 6 + 6, 1)  # one cluster over every control point
    g_m, g_c = g_m[:, 0, :m].T, g_c[:, 0].T
    if jac.prior is not None:
        row0, Jp = jac.prior
        g_c = g_c + Jp.T @ x[row0 : row0 + Jp.shape[0]]
    return np.concatenate([g_m, g_c])


def _scores(jac: BlockJacobian, f: np.ndarray, A_m, A_c, knots_per_cluster: int, n_clusters: int) -> np.ndarray:
    """``G (P, clusters, p)``: every time cluster's score ``Aᵀ J_cᵀ f_c`` over the measurement
    rows, for each column of ``f (n_rows, P)`` - the clusters' gradients times the rows of ``A``
    they touch."""
    g_m, g_c = _gradients(jac, f, knots_per_cluster, n_clusters)
    width = g_m.shape[2]
    A_pad = np.vstack([A_m, np.zeros((width, A_m.shape[1]))])
    G = g_c @ A_c
    for c0 in range(0, n_clusters, 64):  # the clusters' rows of A gathered 64 at a time (long recordings)
        c = np.arange(c0, min(n_clusters, c0 + 64))
        rows = 6 * knots_per_cluster * c[:, None] + np.arange(width)
        G[:, c] += np.einsum("icl,clp->icp", g_m[:, c], A_pad[rows])
    return G


def _zero_dropped(jac: BlockJacobian, x: np.ndarray) -> None:
    """Rows of dropped corners in ``x (n_rows, P)`` set to 0, in place."""
    for blocks in jac.groups.values():
        for b in blocks:
            if isinstance(b, SplineRowBlocks) and b.mask is not None:
                b.take(x)[...] *= b.mask[:, None, None]


def residual_maker(jac: BlockJacobian, factor: BandedBorderFactor, eps: np.ndarray) -> np.ndarray:
    """``ε - J H⁻¹ Jᵀ ε`` for the draws ``ε (n_rows, P)``, in place; dropped corners' rows are
    0 (they get no noise, and ``J``'s rows there are not the masked ones)."""
    m, P = jac.n_motion, eps.shape[1]
    _zero_dropped(jac, eps)
    delta = factor.solve(transpose_times(jac, eps))
    d_m, d_c = np.ascontiguousarray(delta[:m]), np.ascontiguousarray(delta[m:])
    out = eps
    for b, start, Jm, w, V, Jc in _blocks(jac):
        Jd = np.zeros((*Jc.shape[:2], P))
        _rows_times(start, Jm, w, V, Jc, b.cols.astype(np.int64), d_m, d_c, Jd)
        b.take(out)[...] -= Jd
    _zero_dropped(jac, out)
    if jac.prior is not None:
        row0, Jp = jac.prior
        out[row0 : row0 + Jp.shape[0]] -= Jp @ d_c
    return out


def _long_run_variance(G: np.ndarray, lags: int) -> np.ndarray:
    """``Σ_c G_c² + 2 Σ_{l=1..L} (1 - l/(L+1)) Σ_c G_c G_{c+l}`` per column (Bartlett weights,
    Newey-West) over the cluster axis of ``G (P, clusters, p)`` -> (P, p)."""
    V = np.sum(G * G, axis=1)
    for lag in range(1, lags + 1):
        V += 2.0 * (1.0 - lag / (lags + 1.0)) * np.sum(G[:, lag:] * G[:, :-lag], axis=1)
    return V


def time_cluster_inflation(
    jac: BlockJacobian,
    f: np.ndarray,
    factor: BandedBorderFactor,
    knots_per_second: float,
    window_s: float = 1.0,
    n_probes: int = 4,
    seed: int = 0,
    lags: int = 2,
) -> CovarianceInflation:
    """The variance ratio ``k`` of every calibration tangent entry (module docstring) at the
    solution with Jacobian ``jac``, whitened residuals ``f`` and information factor ``factor``
    (``H`` with the prior); clusters of ``window_s`` seconds of spline (``knots_per_second``),
    the scores of clusters up to ``lags`` apart correlated too (Bartlett weights)."""
    m = jac.n_motion
    A_m, A_c = factor.border_columns()
    kpc = max(1, int(round(window_s * knots_per_second)))
    n_clusters = (m // 6) // kpc + 1
    f_all = np.empty((jac.n_rows, 1 + n_probes))  # the data's residuals, then the white draws' (made in place)
    f_all[:, 0] = f
    f_all[:, 1:] = np.random.default_rng(seed).standard_normal((jac.n_rows, n_probes))
    residual_maker(jac, factor, f_all[:, 1:])
    G = _scores(jac, f_all, A_m, A_c, kpc, n_clusters)  # the data's scores, then the white draws'
    prior = np.zeros(A_c.shape[1])
    if jac.prior is not None:
        JpA = jac.prior[1] @ A_c
        prior = np.sum(JpA * JpA, axis=0)
    return inflation_from_scores(G, prior, lags, window_s)


def window_scores(
    J, solve, columns: np.ndarray, f: np.ndarray, cluster: np.ndarray, keep: np.ndarray, n_probes: int = 4
):
    """:func:`inflation_from_scores`'s ``G (1 + n_probes, clusters, p)`` for a sparse whitened
    Jacobian ``J`` (rows x variables; ``solve(b) = H⁻¹ b``): per cluster of rows (``cluster``, one
    id per row) the sums of ``columns * r`` for the residuals ``f``, then for ``n_probes`` white
    draws' ``ε - J H⁻¹ Jᵀ ε`` (``ε`` zero on rows whose ``keep`` is 0; seed 0)."""
    rows = cluster.size
    sums = sparse.csr_matrix((np.ones(rows), (cluster, np.arange(rows))), shape=(cluster.max() + 1, rows))
    eps = np.random.default_rng(0).standard_normal((rows, n_probes)) * keep[:, None]
    white = eps - J @ solve(np.asarray(J.T @ eps))
    return np.stack([sums @ (columns * r[:, None]) for r in [np.asarray(f)] + list(white.T)])


def inflation_from_scores(G: np.ndarray, prior: np.ndarray, lags: int, window_s: float) -> CovarianceInflation:
    """The variance ratios from the cluster scores ``G (1 + P, clusters, p)`` - the data's, then
    ``P`` white draws' - and the prior's share ``P_ii`` of the information (zeros without one):
    ``k = (M + P) / (mean M_w + P)`` with the long-run variances ``M`` (module docstring)."""
    V = _long_run_variance(G, lags)
    data, white = V[0], np.mean(V[1:], axis=0)
    used = int(np.count_nonzero(np.any(G[0] != 0.0, axis=1)))
    null = _null_spread(G[1:], lags) * white / (white + prior)
    return CovarianceInflation(float(window_s), used, G.shape[0] - 1, (data + prior) / (white + prior), null)


def _null_spread(G_white: np.ndarray, lags: int) -> np.ndarray:
    """Relative standard deviation of the long-run variance under white errors, per parameter:
    with cluster variances ``v_c`` (the white draws' mean ``ŝ_c²``) a sum of ``ŝ_c²`` has relative
    variance ``2 Σ v_c² / (Σ v_c)² = 2 / n_eff`` - few windows that carry most of the information
    make it large - and the Bartlett terms multiply it by about ``1 + 2 Σ_l w_l²``."""
    v = np.mean(G_white**2, axis=0)  # (clusters, p)
    n_eff = np.sum(v, axis=0) ** 2 / np.maximum(np.sum(v * v, axis=0), 1e-300)
    bartlett = 1.0 + 2.0 * sum((1.0 - lag / (lags + 1.0)) ** 2 for lag in range(1, lags + 1))
    return np.sqrt(2.0 * bartlett / np.maximum(n_eff, 1.0))
