"""How a bias random walk shows in the refinement's residuals, for the random-walk estimate
from them (``estimate.random_walk``).

A change ``δy`` of the IMU measurements moves the whitened residuals by ``P δy/σ`` with the
residual maker ``P = I - J H⁻¹ Jᵀ`` at the solution (``robust_covariance.residual_maker``):
``J H⁻¹ Jᵀ`` is the share the trajectory and the calibration follow. For a walk
``y_b = √q B(t)`` on axis ``b`` of a sensor, ``B = L ξ`` over the samples (``L`` the running
sum, ``ξ_l ~ N(0, Δt_l)``), the residuals' window means on axis ``a`` of the same sensor,
``m_a = M_a P_ab y_b`` (``M_a``: the window averages), have the covariance

    Cov(m_a) = q Σ_b G_ab Δ G_abᵀ,    G_abᵀ = Lᵀ P_ba M_aᵀ

(``P`` is symmetric, and the sensor's ``σ`` cancels within one sensor). So each window's
averaging vector on each axis is one probe column through ``P``, read on the sensor's three
axes and summed backwards in time: ``3 n`` probes per sensor for ``n`` windows, put through
the IMU rows of ``J`` only (the probes are zero on the corners' rows, and only their IMU rows
are read). With ``P = I`` this is the covariance of window-averaged Brownian motion.

The same probes, averaged once more, give what white noise leaves: ``Cov(M_a P ε) = M_a P_aa
M_aᵀ`` (``P`` idempotent). The fit takes white noise where the trajectory follows the IMU,
more of it at short lags than at long ones, so the window means' white part is not
independent: taken as independent, its unfitted long-lag part reads as a walk.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy import sparse

from graycal.estimate.batch.normal_equations import BlockJacobian
from graycal.estimate.batch.robust_covariance import residual_maker

__all__ = [
    "MAX_WINDOWS",
    "WalkCovariance",
    "default_window_s",
    "fitted_walk_covariance",
    "walk_covariance",
    "window_bins",
]

MAX_WINDOWS = 50  # longer recordings average over longer windows
_CHUNK = 48  # probe columns per pass through the residual maker


def default_window_s(span_s: float) -> float:
    """A thirtieth of the span within [1 s, 2 s], or the span over :data:`MAX_WINDOWS` if that
    is longer: short recordings keep enough windows, and a longer window costs little power
    (the walk is in the long lags) while every window is ``6`` probes through the fit."""
    return max(min(2.0, span_s / 30.0), 1.0, span_s / MAX_WINDOWS)


def window_bins(t_s: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each sample's window (-1 outside the kept ones), the kept windows' starts from the first
    sample and their sample counts: consecutive windows of ``window_s``, the last partial one
    and those with less than half the median count left out, then renumbered."""
    t = np.asarray(t_s, float) - float(t_s[0])
    n_win = int(np.floor(t[-1] / window_s)) if t.size else 0
    idx = np.floor(t / window_s).astype(int)
    idx[idx >= n_win] = -1
    counts = np.bincount(idx[idx >= 0], minlength=n_win).astype(float)
    full = counts >= 0.5 * np.median(counts) if n_win else np.zeros(0, bool)
    renumber = np.full(n_win + 1, -1)
    renumber[np.flatnonzero(full)] = np.arange(int(full.sum()))
    return renumber[idx], window_s * np.flatnonzero(full), counts[full]


@dataclass(frozen=True, eq=False)
class WalkCovariance:
    """Per sensor, the covariance of the residuals' window means per axis from a unit random
    walk (``q = 1``) on every axis and from unit white noise, with the fit's share taken out."""

    window_s: float
    windows: dict  # sensor -> (3, n, n): a unit walk's window means per axis
    white: dict  # sensor -> (3, n, n): unit white noise's window means per axis


def walk_covariance(
    apply_P: Callable, t_s: np.ndarray, window_s: float, fine: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """``Cov(m_a)`` for ``q = 1`` (module docstring) and for unit white noise, each ``(3, n, n)``.
    ``apply_P(X)`` maps probe columns ``X (N, 3, P)`` on one sensor's three axes to what the
    fit leaves of them there. White noise ``ε`` leaves ``P ε`` (``P`` idempotent), whose window
    means on axis ``a`` have ``M_a P_aa M_aᵀ``: the same probes, averaged again. The products
    ``G Δ Gᵀ`` are taken over bins of ``window_s / fine`` (``G`` averaged over each, weighted by
    ``Δt``): within a bin ``G`` changes little, and ``G`` is never held at every sample for
    every window."""
    t = np.asarray(t_s, float) - float(t_s[0])
    win, _, counts = window_bins(t_s, window_s)
    n, N = counts.size, win.size
    dt = np.diff(t, prepend=0.0)  # ξ_l's variance, B(t_0) = 0
    fine_bin = (t / (window_s / fine)).astype(int)
    nb = int(fine_bin[-1]) + 1
    T_bin = np.bincount(fine_bin, dt, minlength=nb)
    average = sparse.csr_matrix((dt / np.maximum(T_bin[fine_bin], 1e-300), (fine_bin, np.arange(N))), shape=(nb, N))
    G = np.zeros((3, 3, n, nb))  # seen axis, walked axis, window, bin
    white = np.zeros((3, n, n))
    inside = np.flatnonzero(win >= 0)
    means = sparse.csr_matrix((np.ones(inside.size), (win[inside], inside)), shape=(n, N))
    means = sparse.diags(1.0 / counts) @ means
    for a in range(3):
        for c0 in range(0, n, _CHUNK):
            P = min(n, c0 + _CHUNK) - c0
            X = np.zeros((N, 3, P))
            sel = inside[(win[inside] >= c0) & (win[inside] < c0 + P)]
            X[sel, a, win[sel] - c0] = 1.0 / counts[win[sel]]
            left = apply_P(X)
            white[a][:, c0 : c0 + P] = means @ left[:, a, :]
            Gt = np.cumsum(left[::-1], axis=0)[::-1]  # Lᵀ: the sum from each sample to the end
            for b in range(3):
                G[a, b, c0 : c0 + P] = (average @ Gt[:, b, :]).T
    return np.einsum("abik,k,abjk->aij", G, T_bin, G), white


def fitted_walk_covariance(prob, jac: BlockJacobian, factor, window_s: float | None = None) -> WalkCovariance:
    """:func:`walk_covariance` of both sensors through the residual maker of the solution with
    Jacobian ``jac`` and information factor ``factor`` of ``prob`` (a ``RefineProblem`` at
    its final weights), on the IMU rows alone."""
    t = prob.t_imu
    window_s = default_window_s(float(t[-1] - t[0])) if window_s is None else window_s
    groups = {g: [replace(b, row0=b.row0 - prob.n_cam) for b in jac.groups[g]] for g in ("gyro", "accel")}
    imu_jac = BlockJacobian(jac.n_motion, jac.nc, prob.n_imu, groups, None)
    N = t.size

    def through(c0: int, sigma: float) -> Callable:
        def apply_P(X: np.ndarray) -> np.ndarray:
            full = np.zeros((N, 6, X.shape[2]))
            full[:, c0 : c0 + 3] = X / sigma
            flat = full.reshape(6 * N, X.shape[2])
            residual_maker(imu_jac, factor, flat)
            return flat.reshape(N, 6, -1)[:, c0 : c0 + 3] * sigma

        return apply_P

    cov = {
        "gyro": walk_covariance(through(0, prob.sigma_g), t, window_s),
        "accel": walk_covariance(through(3, prob.sigma_a), t, window_s),
    }
    return WalkCovariance(window_s, {k: c[0] for k, c in cov.items()}, {k: c[1] for k, c in cov.items()})
