"""A generic unscented Kalman filter on a manifold state (see ``state.StateLayout``).

Sigma points (n = tangent size, c = n + λ, λ = α²(n + κ) - n):

    X_0 = x,   X_i = x ⊞ ( sqrt(c) L)_i,   X_{n+i} = x ⊞ (-sqrt(c) L)_i,   P = L Lᵀ

with weights ``wm_0 = λ/c``, ``wc_0 = λ/c + 1 - α² + β``, ``wm_i = wc_i = 1/(2c)``. Means of
propagated points are taken with ⊟/⊞ (iterated for rotation blocks), covariances from the
deviations ``X_i ⊟ x̄``. The default α = 1, β = 0, κ = 0 gives λ = 0: the centre has weight 0
and every other point 1/(2n), all weights positive, so covariances stay positive definite.

Measurement update with predicted measurements ``Z_i = h(X_i)``:

    ẑ = Σ wm_i Z_i,   S = Σ wc_i (Z_i - ẑ)(Z_i - ẑ)ᵀ + R,   C = Σ wc_i (X_i ⊟ x)(Z_i - ẑ)ᵀ
    ν = z - ẑ,        K = C S⁻¹  (Cholesky solves, no explicit inverse)
    x⁺ = x ⊞ K ν,     P⁺ = P - K S Kᵀ = P - K Cᵀ

and the record keeps ν, S, NIS = νᵀ S⁻¹ ν and the Gaussian log-likelihood term
``-½ (νᵀ S⁻¹ ν + log det S + m log 2π)``.

**Measurements that read few blocks.** When h depends only on the tangent coordinates ``r``
(e.g. the IMU model reads no lens parameters), the sigma points are drawn in that subspace
alone, ``X_i = x ⊞ (±sqrt(c) chol(P_rr))_i``, and the cross-covariance with the whole state is

    C = P_{:,r} P_rr⁻¹ C_r,      C_r = Σ wc_i (X_i ⊟ x)_r (Z_i - ẑ)ᵀ

This is the full UKF with the square root of P taken in an order that puts ``r`` first (the
other columns of that factor leave h unchanged), so it is exact, with 2|r|+1 points instead of
2n+1.

**Iterated update** (``iterations > 1``; iterated posterior linearisation). The update above
linearises h statistically over the *prior*; when the measurement is far more informative
than the prior (dozens of sub-pixel corners against a prior of a few millimetres) that
linearisation is poor exactly where the posterior ends up, and the update is biased. Each
further pass takes the sigma points from the current posterior ``(x_i, P_i)`` instead, fits

    A = C_iᵀ P_i⁻¹,   Ω = S_i - A P_i Aᵀ      (S_i, C_i as above, without R, around x_i)

(h ≈ ẑ_i + A (x ⊟ x_i), with Ω the spread the line does not explain) and repeats the Kalman
update *from the prior* with that linear model:

    ẑ = ẑ_i + A (x ⊟ x_i),   S = A P Aᵀ + Ω + R,   C = P Aᵀ,   K = C S⁻¹,
    x⁺ = x ⊞ K (z - ẑ),      P⁺ = P - K Cᵀ.

The first pass (x_i = x) is the plain update. The record (ν, S, NIS, log det S) is that of
the last pass: the prior's predictive distribution under the final linearisation. Rows
dropped by the gate in the first pass stay dropped.

**Many measurements, diagonal noise** (one frame's corners: m = 2 x 125 rows against
2r + 1 ≈ 80 sigma points). With all ``wc_i ≥ 0`` the spread is ``S - R = Uᵀ U``,
``U = diag(√wc) (Z - ẑ)`` (k × m, k ≤ 2r + 1 < m), and for a diagonal ``R`` Woodbury's
identity and the determinant lemma give, with ``Ũ = U R^{-1/2}`` and ``G = I_k + Ũ Ũᵀ = L_G L_Gᵀ``,

    S⁻¹ = R⁻¹ - R^{-1/2} Ũᵀ G⁻¹ Ũ R^{-1/2},     log det S = Σ log R_jj + 2 Σ log (L_G)_jj

so the gain ``K = C S⁻¹``, ``P⁺ = P - C S⁻¹ Cᵀ`` and the NIS cost O(m k²) instead of O(m³)
(``G`` has eigenvalues ≥ 1, so it is well conditioned). The cross-covariance lives in the
sigma points' span too: the centre's deviation is 0, so ``C_r = Aᵀ U`` with
``A = diag(√wc) D_r`` (k × r), ``C = T U`` with ``T = P_{:,r} P_rr⁻¹ Aᵀ`` (n × k), and by
``Ũ (I + ŨᵀŨ)⁻¹ = G⁻¹ Ũ``

    K ν = T G⁻¹ Ũ R^{-1/2} ν,      P⁺ = P - T (I - G⁻¹) Tᵀ

- no product with the m columns beyond ``Ũ Ũᵀ`` and ``Ũ R^{-1/2} ν``. The result is the dense
update's to round-off; it is used for a plain (one-pass) update whose ``R`` is given as its
diagonal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs, dtrtrs

from graycal._numba import HAVE_NUMBA
from graycal.errors import FilterDiverged
from graycal.estimate.filter import ukf_kernels
from graycal.estimate.state.layout import SigmaPoints, StateLayout

LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class UkfWeights:
    wm: np.ndarray
    wc: np.ndarray
    c: float  # n + λ

    @classmethod
    def make(cls, n: int, alpha: float = 1.0, beta: float = 0.0, kappa: float = 0.0) -> UkfWeights:
        lam = alpha * alpha * (n + kappa) - n
        c = n + lam
        if c <= 0:
            raise ValueError(f"UKF scaling gives n + λ = {c} <= 0")
        wm = np.full(2 * n + 1, 0.5 / c)
        wc = wm.copy()
        wm[0] = lam / c
        wc[0] = lam / c + 1.0 - alpha * alpha + beta
        return cls(wm, wc, c)


@dataclass(frozen=True, eq=False)
class StepRecord:
    """One measurement update: what noise identification, reports and tests read."""

    t_s: float
    prior: np.ndarray  # storage vector before the update
    innovation: np.ndarray  # ν (m,)
    S: np.ndarray | None  # innovation covariance (m, m), None if not kept
    nis: float
    log_det_S: float
    dof: int
    n_gated: int = 0

    @property
    def loglik(self) -> float:
        return -0.5 * (self.nis + self.log_det_S + self.dof * LOG_2PI)


def _lower_cholesky(P: np.ndarray) -> np.ndarray | None:
    """LAPACK ``potrf`` called directly (the scipy.linalg wrappers cost more than the
    factorisation at these sizes); None when P is not positive definite."""
    L, info = dpotrf(P, lower=1, clean=1)
    return L if info == 0 else None


def cho_solve_lower(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``(L Lᵀ)⁻¹ B`` for a lower Cholesky factor L (LAPACK ``potrs``)."""
    X, _ = dpotrs(L, B, lower=1)
    return X


def robust_cholesky(P: np.ndarray, what: str = "covariance") -> np.ndarray:
    """Lower Cholesky factor of the symmetrised P, with growing jitter if round-off broke it."""
    P = 0.5 * (P + P.T)
    L = _lower_cholesky(P)
    if L is not None:
        return L
    scale = float(np.mean(np.abs(np.diag(P)))) or 1.0
    for k in range(-12, -3):
        L = _lower_cholesky(P + np.eye(P.shape[0]) * scale * 10.0**k)
        if L is not None:
            return L
    raise FilterDiverged(f"{what} is not positive definite (filter diverged)")


def sigma_deviations(P: np.ndarray, w: UkfWeights) -> np.ndarray:
    """Tangent deviations ``(2n+1, n)``: 0 and ``±sqrt(c)`` times the columns of chol(P)."""
    return _deviations_from_factor(robust_cholesky(P), w)


def _deviations_from_factor(L: np.ndarray, w: UkfWeights) -> np.ndarray:
    """:func:`sigma_deviations` from the lower factor ``L`` of P."""
    n = L.shape[0]
    D = np.zeros((2 * n + 1, n))
    s = np.sqrt(w.c)
    D[1 : n + 1] = s * L.T
    D[n + 1 :] = -s * L.T
    return D


def sigma_points(layout: StateLayout, x: np.ndarray, P: np.ndarray, w: UkfWeights) -> tuple[np.ndarray, np.ndarray]:
    """Sigma points ``(2n+1, storage)`` and their tangent deviations ``(2n+1, n)`` from x."""
    D = sigma_deviations(P, w)
    return layout.boxplus(x[None, :], D), D


def unscented_state(layout: StateLayout, X: np.ndarray, w: UkfWeights) -> tuple[np.ndarray, np.ndarray]:
    """Mean (from the centre point, iterated on the manifold) and covariance of sigma points."""
    mean = layout.weighted_mean(X, w.wm, X[0])
    D = layout.boxminus(X, mean[None, :])
    return mean, (D.T * w.wc) @ D


def predict(
    layout: StateLayout,
    x: np.ndarray,
    P: np.ndarray,
    f: Callable[[np.ndarray], np.ndarray],
    Q: np.ndarray,
    w: UkfWeights,
) -> tuple[np.ndarray, np.ndarray]:
    """Propagate (x, P) through ``f`` (sigma points in, sigma points out) and add Q."""
    X, _ = sigma_points(layout, x, P, w)
    mean, Pp = unscented_state(layout, f(X), w)
    return mean, Pp + Q


def update(
    layout: StateLayout,
    x: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    h: Callable[[SigmaPoints], np.ndarray],
    R: np.ndarray,
    w: UkfWeights,
    t_s: float = float("nan"),
    gate: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    keep_S: bool = True,
    reads: np.ndarray | None = None,
    boxplus: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    iterations: int = 1,
) -> tuple[np.ndarray, np.ndarray, StepRecord]:
    """Measurement update. ``h`` maps :class:`SigmaPoints` (blocks formed on demand; use
    ``.storage()`` for full rows; ``.x`` is the point they are drawn around) to predicted
    measurements ``(2n+1, m)``. ``R``: the measurement noise covariance ``(m, m)``, or its
    diagonal ``(m,)`` (then a plain update takes the low-rank route of the module docstring).
    ``gate(ν, S2) -> keep (m,)`` may drop outlying measurement rows before the gain is formed
    (their count goes into the record); ``S2 (m/2, 2, 2)`` are the 2x2 diagonal blocks of S, one
    per pair of rows (a 2-D measurement each). ``reads`` (tangent indices, sorted) restricts the
    sigma points to the coordinates h depends on (see the module docstring); ``w`` must then be
    made for their count. ``boxplus(x, δ)`` may replace ``layout.boxplus`` for the final step
    (a compiled equivalent). ``iterations > 1``: iterated posterior linearisation (module
    docstring)."""
    plus = boxplus or layout.boxplus
    R = np.asarray(R, dtype=float)
    if R.ndim == 1:
        if iterations <= 1 and np.all(w.wc >= 0.0) and np.count_nonzero(w.wc) < z.size:
            return _update_low_rank(layout, x, P, z, h, R, w, t_s, gate, keep_S, reads, plus)
        R = np.diag(R)
    r_idx = np.arange(P.shape[0]) if reads is None else reads
    Prr = P[np.ix_(r_idx, r_idx)]
    Pxr = P[:, r_idx]
    keep = None
    n_gated = 0
    xi, Pi = x, Prr
    for it in range(max(1, iterations)):
        Dr = sigma_deviations(Pi, w)
        D = Dr if reads is None else np.zeros((Dr.shape[0], P.shape[0]))
        if reads is not None:
            D[:, reads] = Dr
        Z = h(SigmaPoints(layout, xi, D))
        if keep is not None:
            Z = Z[:, keep]
        zhat = w.wm @ Z
        dZ = Z - zhat
        Cr = (Dr.T * w.wc) @ dZ  # (r, m) around xi
        if it == 0:
            S = (dZ.T * w.wc) @ dZ + R
            nu = z - zhat
            if gate is not None:
                k = gate(nu, _pair_blocks(S))
                n_gated = int(np.count_nonzero(~k))
                if n_gated:
                    if not k.any():
                        return x, P, StepRecord(t_s, x, nu[:0], None, 0.0, 0.0, 0, n_gated)
                    keep = k
                    z, R, dZ, nu, S, Cr, zhat = (
                        z[k],
                        R[np.ix_(k, k)],
                        dZ[:, k],
                        nu[k],
                        S[np.ix_(k, k)],
                        Cr[:, k],
                        zhat[k],
                    )
            At = cho_solve_lower(robust_cholesky(Prr), Cr)  # Prr⁻¹ C_r = Aᵀ (r, m)
        else:
            At = cho_solve_lower(robust_cholesky(Pi), Cr)
            Omega = (dZ.T * w.wc) @ dZ - Cr.T @ At  # S_i - A P_i Aᵀ
            e = layout.boxminus(np.asarray(x)[None], np.asarray(xi)[None])[0][r_idx]
            nu = z - (zhat + At.T @ e)
            S = At.T @ Prr @ At + Omega + R
        C = Pxr @ At  # P Aᵀ: cross-covariance of the whole state with z
        L = robust_cholesky(S, "innovation covariance")
        K = cho_solve_lower(L, C.T).T
        x_new = plus(x, K @ nu)
        P_new = P - K @ C.T
        P_new = 0.5 * (P_new + P_new.T)
        if it + 1 < iterations:
            xi, Pi = x_new, P_new[np.ix_(r_idx, r_idx)]
    white = dtrtrs(L, nu, lower=1)[0]
    rec = StepRecord(
        t_s=t_s,
        prior=x,
        innovation=nu,
        S=S if keep_S else None,
        nis=float(white @ white),
        log_det_S=float(2.0 * np.sum(np.log(np.diag(L)))),
        dof=int(nu.size),
        n_gated=n_gated,
    )
    return x_new, P_new, rec


@dataclass(frozen=True)
class PairGate:
    """Per-pair chi-square gate for :func:`update`'s ``gate``: pair j (rows 2j, 2j+1, one 2-D
    measurement) is kept when ``ν_jᵀ S_j⁻¹ ν_j <= threshold`` on its 2x2 block ``S_j``. When
    fewer than half pass, the prediction is off rather than the measurements: all pairs are
    kept if their median ``|ν_j|`` is within ``max_whole_frame_px``, else all dropped."""

    threshold: float
    max_whole_frame_px: float = float("inf")

    def __call__(self, nu: np.ndarray, S2: np.ndarray) -> np.ndarray:
        a, b, d = S2[:, 0, 0], S2[:, 0, 1], S2[:, 1, 1]
        e0, e1 = nu[0::2], nu[1::2]
        with np.errstate(all="ignore"):  # a diverging filter is caught by the caller
            det = np.maximum(a * d - b * b, 1e-300)
            d2 = (d * e0 * e0 - 2 * b * e0 * e1 + a * e1 * e1) / det
        keep = d2 <= self.threshold
        if np.count_nonzero(keep) < 0.5 * keep.size:
            keep[:] = np.median(np.hypot(e0, e1)) <= self.max_whole_frame_px
        return np.repeat(keep, 2)


def _pair_blocks(S: np.ndarray) -> np.ndarray:
    """The 2x2 diagonal blocks ``(m/2, 2, 2)`` of S, one per pair of rows."""
    i = np.arange(S.shape[0] // 2) * 2
    return np.stack([np.stack([S[i, i], S[i, i + 1]], -1), np.stack([S[i + 1, i], S[i + 1, i + 1]], -1)], -2)


def _update_low_rank(
    layout: StateLayout,
    x: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    h: Callable[[SigmaPoints], np.ndarray],
    r: np.ndarray,
    w: UkfWeights,
    t_s: float,
    gate: Callable[[np.ndarray, np.ndarray], np.ndarray] | None,
    keep_S: bool,
    reads: np.ndarray | None,
    plus: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray, StepRecord]:
    """The plain update of :func:`update` with ``R = diag(r)`` through Woodbury's identity
    (module docstring): ``S = Uᵀ U + R`` is never factorised, only ``G = I + Ũ Ũᵀ`` (k x k),
    and the gain is applied in sigma-point space (``T``, module docstring). With numba, no
    gate or a :class:`PairGate`, and ``S`` not kept, the algebra after ``h`` is one compiled
    call (``ukf_kernels.low_rank_update``); otherwise :func:`_low_rank_numpy`, its twin."""
    r_idx = np.arange(P.shape[0]) if reads is None else reads
    L = robust_cholesky(P[np.ix_(r_idx, r_idx)])
    Dr = _deviations_from_factor(L, w)
    D = Dr if reads is None else np.zeros((Dr.shape[0], P.shape[0]))
    if reads is not None:
        D[:, reads] = Dr
    Z = h(SigmaPoints(layout, x, D))
    if HAVE_NUMBA and not keep_S and (gate is None or isinstance(gate, PairGate)):
        threshold, whole = (np.inf, np.inf) if gate is None else (gate.threshold, gate.max_whole_frame_px)
        try:
            dx, P_new, nu, rows, nis, log_det = ukf_kernels.low_rank_update(
                np.ascontiguousarray(Z, dtype=float), Dr, L, r_idx, P, w.wm, w.wc, z, r, threshold, whole
            )
        except np.linalg.LinAlgError:  # non-finite predictions: the twin's robust factor decides
            return _low_rank_numpy(x, P, z, Z, Dr, L, r_idx, r, w, t_s, gate, keep_S, plus)
        n_gated = int(rows.size - np.count_nonzero(rows))
        if nu.size == 0:
            return x, P, StepRecord(t_s, x, nu, None, 0.0, 0.0, 0, n_gated)
        return plus(x, dx), P_new, StepRecord(t_s, x, nu, None, nis, log_det, int(nu.size), n_gated)
    return _low_rank_numpy(x, P, z, Z, Dr, L, r_idx, r, w, t_s, gate, keep_S, plus)


def _low_rank_numpy(
    x, P, z, Z, Dr, L, r_idx, r, w, t_s, gate, keep_S, plus
) -> tuple[np.ndarray, np.ndarray, StepRecord]:
    """The algebra of :func:`_update_low_rank` after ``h`` in numpy: ``Z`` the predicted
    measurements of the sigma points with deviations ``Dr`` drawn from ``P_rr = L Lᵀ``."""
    zhat = w.wm @ Z
    dZ = Z - zhat
    pos = w.wc > 0.0
    sw = np.sqrt(w.wc[pos])[:, None]
    U = sw * dZ[pos]  # (k, m): S = Uᵀ U + diag(r)
    A = sw * Dr[pos]  # (k, r): C_r = Aᵀ U (the centre's deviation is 0)
    nu = z - zhat
    n_gated = 0
    if gate is not None:
        a, b = U[:, 0::2], U[:, 1::2]
        S2 = np.empty((nu.size // 2, 2, 2))
        S2[:, 0, 0] = np.einsum("ij,ij->j", a, a) + r[0::2]
        S2[:, 1, 1] = np.einsum("ij,ij->j", b, b) + r[1::2]
        S2[:, 0, 1] = S2[:, 1, 0] = np.einsum("ij,ij->j", a, b)
        keep = gate(nu, S2)
        n_gated = int(np.count_nonzero(~keep))
        if n_gated:
            if not keep.any():
                return x, P, StepRecord(t_s, x, nu[:0], None, 0.0, 0.0, 0, n_gated)
            U, r, nu = U[:, keep], r[keep], nu[keep]
    T = P[:, r_idx] @ cho_solve_lower(L, A.T)  # (n, k): C = T U
    s = 1.0 / np.sqrt(r)
    Ut, nut = U * s, nu * s  # Ũ, R^{-1/2} ν
    LG = robust_cholesky(Ut @ Ut.T + np.eye(Ut.shape[0]), "innovation covariance")
    Unu = Ut @ nut
    x_new = plus(x, T @ cho_solve_lower(LG, Unu))  # K ν = C S⁻¹ ν = T G⁻¹ Ũ R^{-1/2} ν
    W = dtrtrs(LG, np.ascontiguousarray(T.T), lower=1)[0]  # L_G⁻¹ Tᵀ
    P_new = P - (T @ T.T - W.T @ W)  # P - C S⁻¹ Cᵀ = P - T (I - G⁻¹) Tᵀ
    P_new = 0.5 * (P_new + P_new.T)
    white = dtrtrs(LG, Unu, lower=1)[0]
    rec = StepRecord(
        t_s=t_s,
        prior=x,
        innovation=nu,
        S=(U.T @ U + np.diag(r)) if keep_S else None,
        nis=float(nut @ nut - white @ white),
        log_det_S=float(np.sum(np.log(r)) + 2.0 * np.sum(np.log(np.diag(LG)))),
        dof=int(nu.size),
        n_gated=n_gated,
    )
    return x_new, P_new, rec
