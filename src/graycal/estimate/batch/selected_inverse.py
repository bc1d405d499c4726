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
``Σ_c (X S⁻¹)_ic X_jc`` for ``|i - j| <= u``. Against Hutchinson's stochastic estimator (one
solve and one product with every ``H_k`` per probe) this is exact, and cheaper for the bands
of a spline refinement (docs/performance.md).
"""

from __future__ import annotations

import numpy as np

from graycal._numba import njit


@njit(cache=True)
def _takahashi_band(LbT):  # pragma: no cover - compiled
    """Band of ``(L Lᵀ)⁻¹``, transposed lower storage ``ZT[j, d] = (L Lᵀ)⁻¹[j + d, j]``, from the
    transposed lower band factor ``LbT[j, d] = L[j + d, j]`` (``LbT = Lb.T``, ``Lb`` LAPACK
    ``pbtrf``'s lower storage): column ``j`` of both is one contiguous row here."""
    m, u1 = LbT.shape
    u = u1 - 1
    Z = np.zeros((m, u1))
    for j in range(m - 1, -1, -1):
        ljj = LbT[j, 0]
        top = min(u, m - 1 - j)
        for di in range(top, 0, -1):  # Z[j + di, j]
            i = j + di
            s = 0.0
            for dk in range(1, top + 1):
                k = j + dk
                # Z[i, k] with both in (j, j + u]: symmetric band lookup
                if i >= k:
                    s += LbT[j, dk] * Z[k, i - k]
                else:
                    s += LbT[j, dk] * Z[i, k - i]
            Z[j, di] = -s / ljj
        s = 0.0
        for dk in range(1, top + 1):
            s += LbT[j, dk] * Z[j, dk]
        Z[j, 0] = 1.0 / (ljj * ljj) - s / ljj
    return Z


@njit(cache=True)
def _add_low_rank_band(Z, Y, X):  # pragma: no cover - compiled
    """``Z += band of Y Xᵀ`` (symmetric for ``Y = X S⁻¹``) in transposed lower storage
    ``Z[j, d] += (Y Xᵀ)[j + d, j]``, in place."""
    m, nc = X.shape
    u = Z.shape[1] - 1
    for j in range(m):
        for d in range(min(u, m - 1 - j) + 1):
            i = j + d
            s = 0.0
            for c in range(nc):
                s += Y[i, c] * X[j, c]
            Z[j, d] += s


@njit(cache=True)
def _band_dot(ZT, abT):  # pragma: no cover - compiled
    """``Σ_ij Z_ij H_ij`` over the symmetric band: ``ZT[j, d] = Z[j + d, j]`` (transposed lower
    storage) against ``abT = H.ab.T`` (``H.ab[u + i - j, j] = H[i, j]``, upper storage), each
    off-diagonal entry twice."""
    m, u1 = ZT.shape
    u = u1 - 1
    s = 0.0
    for j in range(m):
        s += ZT[j, 0] * abT[j, u]
        for d in range(1, min(u, m - 1 - j) + 1):
            s += 2.0 * ZT[j, d] * abT[j + d, u - d]  # H[j + d, j] = H.ab[u - d, j + d]
    return s


def band_of_inverse(factor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(ZT, A12, S⁻¹)`` of the factorised ``A`` (module docstring): the band of ``(A⁻¹)₁₁`` in
    transposed lower storage ``ZT[j, d] = (A⁻¹)[j + d, j]`` (m, u + 1), the border's columns
    ``(A⁻¹)₁₂ = -X S⁻¹`` (m, nc) and ``(A⁻¹)₂₂ = S⁻¹``. Three ``m``-row arrays at once
    (``X``, ``X S⁻¹`` and the band: the low-rank part is added to the band in place, and
    ``X S⁻¹`` is negated in place).
    ``factor``: a ``sparse_lm.BandedBorderFactor``."""
    X = factor.border_solution()  # B⁻¹ C
    S_inv = factor.border_covariance()
    Y = np.ascontiguousarray(X @ S_inv)
    ZT = _takahashi_band(factor.L.T)  # pbtrf's column-major band: C-contiguous transposed
    _add_low_rank_band(ZT, Y, X)
    Y *= -1.0
    return ZT, Y, S_inv


def exact_traces(systems, factor) -> dict[str, float]:
    """``tr(A⁻¹ H_k)`` for every ``(name, H_k)`` of ``systems`` (``NormalSystem`` on ``A``'s
    pattern; an iterable, consumed one system at a time) from the factor of ``A`` (module
    docstring)."""
    ZT, A12, S_inv = band_of_inverse(factor)
    out = {}
    for name, H in systems:
        out[name] = float(_band_dot(ZT, H.ab.T) + 2.0 * np.vdot(A12, H.C) + np.vdot(S_inv, H.D))
        del H  # before the next system is assembled
    return out
