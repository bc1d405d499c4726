"""The entries of ``A⁻¹`` on the refinement's sparsity pattern, and the variance components'
traces ``tr(A⁻¹ H_k)`` from them, exact.

``A = [[B, C], [Cᵀ, D]]`` (``normal_equations.NormalSystem``: ``B`` banded with half-bandwidth
``u``, ``C``, ``D`` a dense border) is factorised as ``B = L Lᵀ``, ``W = L⁻¹ C``,
``S = D - Wᵀ W`` (``sparse_lm.BandedBorderFactor``). With ``X = L⁻ᵀ W = B⁻¹ C``:

    A⁻¹ = [[B⁻¹ + X S⁻¹ Xᵀ, -X S⁻¹], [-S⁻¹ Xᵀ, S⁻¹]]

Each group's information ``H_k`` has the same pattern as ``A`` (band plus border), so

    tr(A⁻¹ H_k) = Σ_band (A⁻¹)_ij (H_k)_ij + 2 Σ (-X S⁻¹) ∘ C_k + Σ S⁻¹ ∘ D_k

needs ``A⁻¹`` only on the band and the border. The band of ``B⁻¹`` comes from the factor by
Takahashi's recursion, ``O(m u²)``: with ``Z = B⁻¹``, from the last column backwards,

    Z_ij = -(1 / L_jj) Σ_{k=j+1}^{j+u} L_kj Z_ik        (j < i <= j + u)
    Z_jj = 1 / L_jj² - (1 / L_jj) Σ_{k=j+1}^{j+u} L_kj Z_kj

(every ``Z_ik`` it reads lies inside the band), and the band of ``X S⁻¹ Xᵀ`` is
``Σ_c (X S⁻¹)_ic X_jc`` for ``|i - j| <= u``. Against Hutchinson's estimator with 64 probes
(``normal_equations.hutchinson_traces``, 64 solves and 64 products with every ``H_k``) this is
exact and, on EuRoC (m = 43 k, u = 35), several times cheaper.
"""

from __future__ import annotations

import numpy as np

from graycal._numba import njit


@njit(cache=True)
def _takahashi_band(Lb):  # pragma: no cover - compiled
    """Band of ``(L Lᵀ)⁻¹`` in lower storage ``Z[d, j] = (L Lᵀ)⁻¹[j + d, j]`` from the lower
    band factor ``Lb[d, j] = L[j + d, j]`` (LAPACK ``pbtrf`` lower storage)."""
    u1, m = Lb.shape
    u = u1 - 1
    Z = np.zeros((u1, m))
    for j in range(m - 1, -1, -1):
        ljj = Lb[0, j]
        top = min(u, m - 1 - j)
        for di in range(top, 0, -1):  # Z[j + di, j]
            i = j + di
            s = 0.0
            for dk in range(1, top + 1):
                k = j + dk
                # Z[i, k] with both in (j, j + u]: symmetric band lookup
                if i >= k:
                    s += Lb[dk, j] * Z[i - k, k]
                else:
                    s += Lb[dk, j] * Z[k - i, i]
            Z[di, j] = -s / ljj
        s = 0.0
        for dk in range(1, top + 1):
            s += Lb[dk, j] * Z[dk, j]
        Z[0, j] = 1.0 / (ljj * ljj) - s / ljj
    return Z


@njit(cache=True)
def _low_rank_band(Y, X, u):  # pragma: no cover - compiled
    """Band of ``Y Xᵀ`` (symmetric for ``Y = X S⁻¹``) in lower storage ``[d, j] = (Y Xᵀ)[j + d, j]``."""
    m, nc = X.shape
    out = np.zeros((u + 1, m))
    for j in range(m):
        for d in range(min(u, m - 1 - j) + 1):
            i = j + d
            s = 0.0
            for c in range(nc):
                s += Y[i, c] * X[j, c]
            out[d, j] = s
    return out


def band_of_inverse(factor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Z11, A12, S⁻¹)`` of the factorised ``A`` (module docstring): the band of ``(A⁻¹)₁₁`` in
    *upper* storage ``Z11[u + i - j, j] = (A⁻¹)_ij`` (``i <= j``, as ``NormalSystem.ab``), the
    border's columns ``(A⁻¹)₁₂ = -X S⁻¹`` (m, nc) and ``(A⁻¹)₂₂ = S⁻¹``.
    ``factor``: a ``sparse_lm.BandedBorderFactor``."""
    Lb = np.ascontiguousarray(factor.L)
    u = Lb.shape[0] - 1
    X = factor.border_solution()  # B⁻¹ C
    S_inv = factor.border_covariance()
    Y = np.ascontiguousarray(X @ S_inv)
    lower = _takahashi_band(Lb) + _low_rank_band(Y, X, u)
    A12 = -Y
    m = lower.shape[1]
    upper = np.zeros_like(lower)
    for d in range(u + 1):  # (A⁻¹)[j - d, j] = lower[d, j - d]
        upper[u - d, d:] = lower[d, : m - d]
    return upper, A12, S_inv


def exact_traces(systems: dict, factor) -> dict[str, float]:
    """``tr(A⁻¹ H_k)`` for every group's ``H_k`` (``NormalSystem`` on ``A``'s pattern) from the
    factor of ``A`` (module docstring); the drop-in for ``normal_equations.hutchinson_traces``."""
    Z11, A12, S_inv = band_of_inverse(factor)
    u = Z11.shape[0] - 1
    # each off-diagonal entry of the symmetric band twice, the diagonal (row u) once; vdot forms
    # no product array (the peak memory of a pass is here)
    return {
        name: float(2.0 * np.vdot(Z11, H.ab) - np.vdot(Z11[u], H.ab[u]) + 2.0 * np.vdot(A12, H.C) + np.vdot(S_inv, H.D))
        for name, H in systems.items()
    }
