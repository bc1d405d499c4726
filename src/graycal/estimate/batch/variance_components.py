"""Variance-component estimation (VCE): the noise of each measurement group from the residuals
of the least-squares fit that used it.

A whitened least-squares problem ``min ½ Σ_k |f_k(z)|²`` with groups ``k`` (corners, gyro,
accelerometer) whitened by assumed standard deviations ``σ_k`` has, at its solution ``ẑ`` with
information ``H = Jᵀ J = Σ_k H_k + H_prior`` (``H_k = J_kᵀ J_k``), the expected group cost

    E[f_kᵀ f_k] = (σ_k,true / σ_k)² · ρ_k,        ρ_k = n_k - tr(H⁻¹ H_k)

where ``ρ_k`` is the group's *redundancy*: its ``n_k`` residuals minus the share of the
variables it determines (Förstner's / Helmert's estimator; for Gaussian noise the REML
estimate at convergence). So the factor

    s_k = f_kᵀ f_k / ρ_k,       σ_k ← σ_k √s_k

re-weights the group; iterated with the solve it settles where every ``s_k = 1``. Without the
redundancy term a spline trajectory that follows part of the IMU noise (100 knots/s on a
200-Hz IMU) would make the IMU look several times quieter than it is.

The refinement computes ``tr(H⁻¹ H_k)`` exactly from the banded factor
(``selected_inverse.exact_traces``). For a Jacobian given as a sparse matrix
(:func:`group_traces`) it is Hutchinson's estimator over ``m`` Rademacher probes ``Z``:
``U = H⁻¹ Z`` (one factorisation, ``m`` solves), ``tr(H⁻¹ H_k) ≈ (1/m) Σ_j (J_k u_j)·(J_k z_j)``.
Its standard deviation is at most ``√(2 tr / m)`` (the eigenvalues of ``H⁻¹ H_k`` lie in
[0, 1]): for a trace of 10⁴ and 64 probes, 0.2 % of the redundancy. The relative 1-sigma of
the estimated standard deviation is ``1 / √(2 ρ_k)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse


@dataclass(frozen=True)
class GroupVariance:
    """One group's result: residual count, redundancy, ``f_kᵀ f_k / ρ_k`` and the relative
    1-sigma of the standard deviation it implies."""

    name: str
    n: int
    redundancy: float
    chi2: float  # Σ f_k² / ρ_k: 1 when the assumed σ_k is right
    relative_std: float  # 1-sigma of √chi2 relative to it: 1 / √(2 ρ_k)

    @property
    def factor(self) -> float:
        """Multiplier of the group's standard deviation: ``√chi2``."""
        return float(np.sqrt(self.chi2))


def rademacher_probes(n: int, n_probes: int = 64, seed: int = 0) -> np.ndarray:
    """Hutchinson's probes ``Z (n, n_probes)`` of ±1, the same for the same seed."""
    return np.random.default_rng(seed).choice(np.array([-1.0, 1.0]), size=(n, n_probes))


def group_traces(
    J: sparse.spmatrix, groups: dict[str, np.ndarray], solve, n_probes: int = 64, seed: int = 0
) -> dict[str, float]:
    """``tr(H⁻¹ J_kᵀ J_k)`` per group by Hutchinson's estimator; ``solve(Z)`` applies ``H⁻¹`` to
    the columns of ``Z``; ``groups`` maps names to row indices of ``J``."""
    J = sparse.csr_matrix(J)
    Z = rademacher_probes(J.shape[1], n_probes, seed)
    U = np.asarray(solve(Z))
    out = {}
    for name, rows in groups.items():
        Jk = J[rows]
        out[name] = float(np.mean(np.sum((Jk @ U) * (Jk @ Z), axis=0)))
    return out


def group_variances(
    f: np.ndarray,
    J: sparse.spmatrix | None,
    groups: dict[str, np.ndarray],
    solve,
    n_probes: int = 64,
    seed: int = 0,
    traces: dict[str, float] | None = None,
) -> dict[str, GroupVariance]:
    """Variance factor of every group at a least-squares solution (module docstring): ``f``
    the whitened residuals, ``J`` their Jacobian, ``solve`` applies ``(Jᵀ J)⁻¹``; ``traces``
    ``tr(H⁻¹ H_k)`` if the caller has them already (then ``J`` is not used)."""
    if traces is None:
        traces = group_traces(J, groups, solve, n_probes, seed)
    out = {}
    for name, rows in groups.items():
        n = int(np.size(rows))
        rho = max(n - traces[name], 1.0)
        omega = float(np.sum(np.asarray(f)[rows] ** 2))
        out[name] = GroupVariance(name, n, float(rho), omega / rho, float(1.0 / np.sqrt(2.0 * rho)))
    return out
