"""The compiled core of ``ukf``'s low-rank measurement update (numba), its numpy twin being
``ukf._low_rank_numpy``.

One frame's corner update spends most of its time outside the measurement function: some
twenty small numpy products and copies (U, the gate's 2x2 blocks, ``T``, ``G``, its factor,
``P⁺``), each a few microseconds of dispatch. Here they are one call. The math is the module
docstring of ``ukf`` ("Many measurements, diagonal noise"), in its symbols:

    ẑ = Σ wm_i Z_i,   ν = z - ẑ,   U = diag(√wc) (Z - ẑ),   A = diag(√wc) D_r   (rows wc_i > 0)
    gate (``ukf.PairGate``): pair j kept when ``e_jᵀ S_j⁻¹ e_j <= threshold``,
        ``S_j = U_jᵀ U_j + diag(r_j)`` (its 2x2 block); fewer than half kept: all kept if the
        median |e_j| is within ``max_whole_frame_px``, else none
    Ũ = U R^{-1/2},   G = I + Ũ Ũᵀ = L_G L_Gᵀ,   T = P_{:,r} P_rr⁻¹ Aᵀ = (L⁻¹ P_{r,:})ᵀ (L⁻¹ Aᵀ)
    δx = T G⁻¹ Ũ R^{-1/2} ν,   P⁺ = P - (T Tᵀ - Wᵀ W),   W = L_G⁻¹ Tᵀ
    NIS = |R^{-1/2} ν|² - |L_G⁻¹ Ũ R^{-1/2} ν|²,   log det S = Σ log r_j + 2 Σ log (L_G)_jj

with ``P_rr = L Lᵀ`` the factor the sigma points were drawn from (passed in, not refactored).
Matrix products go to BLAS (``np.dot``); the triangular solves are row-wise loops whose
inner loop runs over contiguous memory.
"""

from __future__ import annotations

import numpy as np

from graycal._numba import njit


@njit(cache=True)
def forward_rows(L, B):
    """``L⁻¹ B`` for a lower-triangular ``L`` (n, n) and ``B`` (n, p), row by row (the inner
    loop over ``B``'s contiguous rows); the filter's other kernels use it too."""
    n, p = B.shape
    X = np.empty((n, p))
    for i in range(n):
        for c in range(p):
            X[i, c] = B[i, c]
        for j in range(i):
            lij = L[i, j]
            if lij != 0.0:
                for c in range(p):
                    X[i, c] -= lij * X[j, c]
        for c in range(p):
            X[i, c] /= L[i, i]
    return X


@njit(cache=True)
def backward_rows(L, B):
    """``L⁻ᵀ B`` for a lower-triangular ``L`` (n, n) and ``B`` (n, p), row by row (as
    :func:`forward_rows`, from the last row up)."""
    n, p = B.shape
    X = np.empty((n, p))
    for i in range(n - 1, -1, -1):
        for c in range(p):
            X[i, c] = B[i, c]
        for j in range(i + 1, n):
            lji = L[j, i]
            if lji != 0.0:
                for c in range(p):
                    X[i, c] -= lji * X[j, c]
        for c in range(p):
            X[i, c] /= L[i, i]
    return X


@njit(cache=True)
def _pair_gate(U, r, nu, threshold, max_whole_frame_px):
    """The kept pairs (``ukf.PairGate`` on the 2x2 blocks of ``S = UᵀU + diag(r)``)."""
    npair = nu.size // 2
    keep = np.ones(npair, dtype=np.bool_)
    if not threshold < np.inf:
        return keep
    k = U.shape[0]
    n_keep = 0
    for j in range(npair):
        a = r[2 * j]
        d = r[2 * j + 1]
        b = 0.0
        for i in range(k):
            u0, u1 = U[i, 2 * j], U[i, 2 * j + 1]
            a += u0 * u0
            b += u0 * u1
            d += u1 * u1
        det = a * d - b * b
        if det < 1e-300:
            det = 1e-300
        e0, e1 = nu[2 * j], nu[2 * j + 1]
        keep[j] = (d * e0 * e0 - 2.0 * b * e0 * e1 + a * e1 * e1) / det <= threshold
        n_keep += keep[j]
    if n_keep < 0.5 * npair:  # most of the frame fails: the prediction is off, not the corners
        whole = np.median(np.hypot(nu[0::2], nu[1::2])) <= max_whole_frame_px
        keep[:] = whole
    return keep


@njit(cache=True)
def low_rank_update(Z, Dr, L, r_idx, P, wm, wc, z, r, threshold, max_whole_frame_px):
    """One low-rank UKF update (module docstring). ``Z`` (n_sigma, m) predicted measurements of
    the sigma points with tangent deviations ``Dr`` (n_sigma, |r|) drawn from ``P_rr = L Lᵀ``;
    ``r`` (m,) the diagonal of R; ``threshold = inf``: no gate. Returns ``(δx, P⁺, ν of the
    kept rows, kept rows (m,) bool, NIS, log det S)``; with every row gated, ``δx = 0`` and
    ``P⁺ = P``."""
    ns, m = Z.shape
    n, nr = P.shape[0], r_idx.size
    zhat = np.zeros(m)
    for i in range(ns):
        if wm[i] != 0.0:
            zhat += wm[i] * Z[i]
    nu = z - zhat
    k = 0
    for i in range(ns):
        k += wc[i] > 0.0
    U = np.empty((k, m))
    A = np.empty((k, nr))
    row = 0
    for i in range(ns):
        if wc[i] > 0.0:
            sw = np.sqrt(wc[i])
            U[row] = sw * (Z[i] - zhat)
            A[row] = sw * Dr[i]
            row += 1
    keep = _pair_gate(U, r, nu, threshold, max_whole_frame_px)
    rows = np.empty(m, dtype=np.bool_)
    for j in range(m // 2):
        rows[2 * j] = rows[2 * j + 1] = keep[j]
    kept = np.flatnonzero(rows)
    mk = kept.size
    if mk == 0:
        return np.zeros(n), P.copy(), nu[:0].copy(), rows, 0.0, 0.0
    s = np.empty(mk)
    nut = np.empty(mk)
    log_r = 0.0
    for c in range(mk):
        s[c] = 1.0 / np.sqrt(r[kept[c]])
        nut[c] = nu[kept[c]] * s[c]
        log_r += np.log(r[kept[c]])
    Ut = np.empty((k, mk))
    for i in range(k):
        for c in range(mk):
            Ut[i, c] = U[i, kept[c]] * s[c]
    G = np.dot(Ut, Ut.T)
    for i in range(k):
        G[i, i] += 1.0
    LG = np.linalg.cholesky(G)
    Pr = np.empty((nr, n))  # P_{r,:}
    for a in range(nr):
        Pr[a] = P[r_idx[a]]
    Bt = forward_rows(L, Pr)  # L⁻¹ P_{r,:}
    Y = forward_rows(L, np.ascontiguousarray(A.T))  # L⁻¹ Aᵀ
    T = np.dot(np.ascontiguousarray(Bt.T), Y)  # (n, k)
    Unu = np.dot(Ut, nut)
    white = forward_rows(LG, Unu.reshape(-1, 1))
    dx = np.dot(T, backward_rows(LG, white)[:, 0])
    white = white[:, 0]
    W = forward_rows(LG, np.ascontiguousarray(T.T))  # L_G⁻¹ Tᵀ
    P_new = P - (np.dot(T, np.ascontiguousarray(T.T)) - np.dot(np.ascontiguousarray(W.T), W))
    P_new = 0.5 * (P_new + P_new.T)
    log_det = log_r
    for i in range(k):
        log_det += 2.0 * np.log(LG[i, i])
    return dx, P_new, nu[kept], rows, float(nut @ nut - white @ white), log_det
