"""How a bias random walk shows in the refinement's residuals, for the random-walk estimate
from them (``estimate.random_walk``).

A change ``δy`` of the IMU measurements moves the whitened residuals by ``P δy/σ`` with the
residual maker ``P = I - J H⁻¹ Jᵀ`` at the solution (``robust_covariance.residual_maker``):
``J H⁻¹ Jᵀ`` is the share the trajectory and the calibration follow. For a walk
``y_b = √q B(t)`` on axis ``b`` of a sensor, ``B = L ξ`` over the samples (``L`` the running
sum, ``ξ_l ~ N(0, Δt_l)``), the residuals' window means on axis ``a`` of the same sensor,
``m_a = M_a P_ab y_b`` (``M_a``: the window averages), have the covariance

    Cov(m_a) = q Σ_b G_ab Δ G_abᵀ,    G_abᵀ = Lᵀ P_ba M_aᵀ

(``P`` is symmetric, and the sensor's ``σ`` cancels within one sensor, ``J`` being whitened).
So each window's averaging vector on each axis is one probe column through ``P``, read on the
sensor's three axes and summed backwards in time. Nothing of it is formed at every sample:
``J_aᵀ M_aᵀ = (M_a J_a)ᵀ`` are the window means of the axis's Jacobian rows, so

    P_ba M_aᵀ = δ_ab M_aᵀ - J_b Δ_a,    Δ_a = H⁻¹ (M_a J_a)ᵀ

(``3 n`` right-hand sides per sensor for ``n`` windows, one banded solve), and the running sums
and bin averages of ``J_b Δ_a`` are those of ``J_b``'s rows, binned once, times ``Δ_a``.
With ``P = I`` (no rows) this is the covariance of window-averaged Brownian motion.

The same probes, averaged once more, give what white noise leaves: ``Cov(M_a P ε) = M_a P_aa
M_aᵀ = M_a M_aᵀ - (M_a J_a) Δ_a`` (``P`` idempotent). The fit takes white noise where the trajectory follows the IMU,
more of it at short lags than at long ones, so the window means' white part is not
independent: taken as independent, its unfitted long-lag part reads as a walk.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from graycal.estimate.batch.normal_equations import BlockJacobian

__all__ = [
    "WalkCovarianceJob",
    "sensor_rows",
    "MAX_WINDOWS",
    "WalkCovariance",
    "default_window_s",
    "fitted_walk_covariance",
    "walk_covariance",
    "window_bins",
]

MAX_WINDOWS = 50  # longer recordings average over longer windows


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
    t_s: np.ndarray, window_s: float, rows=None, solve: Callable | None = None, fine: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """``Cov(m_a)`` for ``q = 1`` (module docstring) and for unit white noise, each ``(3, n, n)``.
    ``rows``: the sensor's whitened Jacobian rows per axis (three sparse ``(N, p)``), ``solve``
    applies ``H⁻¹`` to ``(p, k)``; None for nothing fitted (``P = I``). The walk's products
    ``G Δ Gᵀ`` are taken over bins of ``window_s / fine`` (``G``, the backward running sum of a
    probe's response, averaged over each bin weighted by ``Δt``: within a bin ``G`` changes little):
    a bin's average is the sum over the later bins plus ``Σ_j y_j c_j`` over its own samples,
    ``c_j`` the share of the bin's ``Δt`` up to sample ``j``."""
    t = np.asarray(t_s, float) - float(t_s[0])
    win, _, counts = window_bins(t_s, window_s)
    n, N = counts.size, win.size
    dt = np.diff(t, prepend=0.0)  # ξ_l's variance, B(t_0) = 0
    bins = (t / (window_s / fine)).astype(int)
    nb = int(bins[-1]) + 1
    T_bin = np.bincount(bins, dt, minlength=nb)
    share = (np.cumsum(dt) - np.repeat(np.cumsum(T_bin) - T_bin, np.bincount(bins, minlength=nb))) / np.maximum(
        T_bin[bins], 1e-300
    )
    bin_sum = sparse.csr_matrix((np.ones(N), (bins, np.arange(N))), shape=(nb, N))
    bin_share = sparse.csr_matrix((share, (bins, np.arange(N))), shape=(nb, N))
    inside = np.flatnonzero(win >= 0)
    means = sparse.diags(1.0 / counts) @ sparse.csr_matrix((np.ones(inside.size), (win[inside], inside)), shape=(n, N))

    def running_average(S: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """Bin averages of the backward running sum from the bins' sums ``S`` and ``Σ y c`` ``Q``."""
        later = np.cumsum(S[::-1], axis=0)[::-1] - S
        return later + Q

    G0 = running_average((bin_sum @ means.T).toarray(), (bin_share @ means.T).toarray()).T  # (n, nb): P = I
    white = np.stack([(means @ means.T).toarray()] * 3)
    G = np.zeros((3, 3, n, nb))  # seen axis, walked axis, window, bin
    for a in range(3):
        G[a, a] = G0
    if rows is not None:
        MJ = [(means @ r).toarray() for r in rows]  # (n, p) per axis
        D = solve(np.concatenate([m.T for m in MJ], axis=1))  # (p, 3 n)
        for a in range(3):
            D_a = D[:, a * n : (a + 1) * n]
            white[a] -= MJ[a] @ D_a
            for b in range(3):
                JD = rows[b] @ D_a  # (N, n): the fit's part of the response on axis b
                G[a, b] -= running_average(bin_sum @ JD, bin_share @ JD).T
    return np.einsum("abik,k,abjk->aij", G, T_bin, G), white


def sensor_rows(jac: BlockJacobian, group: str, n_cam: int, N: int) -> list:
    """The whitened Jacobian rows of the IMU group ``group`` (``gyro``/``accel``) per axis as
    sparse ``(N samples, motion + calibration)`` matrices."""
    out = []
    for a in range(3):
        r_idx, c_idx, vals = [], [], []
        for b in jac.groups[group]:
            K = b.start.size
            sample = (b.row0 - n_cam) // b.stride + np.arange(K)
            motion = 6 * b.start[:, None] + np.arange(b.Jm.shape[2])
            r_idx += [np.repeat(sample, b.Jm.shape[2]), np.repeat(sample, b.cols.size)]
            c_idx += [motion.ravel(), np.tile(jac.n_motion + b.cols, K)]
            vals += [b.Jm[:, a, :].ravel(), b.Jc[:, a, :].ravel()]
        shape = (N, jac.n_motion + jac.nc)
        out.append(
            sparse.csr_matrix((np.concatenate(vals), (np.concatenate(r_idx), np.concatenate(c_idx))), shape=shape)
        )
    return out


def fitted_walk_covariance(prob, jac: BlockJacobian, factor, window_s: float | None = None) -> WalkCovariance:
    """:func:`walk_covariance` of both sensors through the solution with Jacobian ``jac`` and
    information factor ``factor`` of ``prob`` (a ``RefineProblem`` at its final weights)."""
    t = prob.t_imu
    window_s = default_window_s(float(t[-1] - t[0])) if window_s is None else window_s
    cov = {
        g: walk_covariance(t, window_s, sensor_rows(jac, g, prob.n_cam, t.size), factor.solve)
        for g in ("gyro", "accel")
    }
    return WalkCovariance(window_s, {k: c[0] for k, c in cov.items()}, {k: c[1] for k, c in cov.items()})


class WalkCovarianceJob:
    """:func:`fitted_walk_covariance` in a forked child process while this one goes on (the
    refinement's records, the self-check's filter run); :meth:`result` waits for it. The child
    starts from this process's memory, so nothing of the Jacobian is copied or pickled; only
    the covariances come back. Without ``background`` (or without ``fork``) it runs here, at
    once, with the same result."""

    def __init__(self, prob, jac: BlockJacobian, factor, background: bool = True):
        self._value: WalkCovariance | None = None
        self._pid, self._read = None, None
        if not (background and hasattr(os, "fork") and (os.cpu_count() or 1) > 1):
            self._value = fitted_walk_covariance(prob, jac, factor)
            return
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: compute, hand the result over, leave without cleaning up the parent's state
            code = 1
            try:
                os.close(read)
                with os.fdopen(write, "wb") as out:
                    out.write(pickle.dumps(fitted_walk_covariance(prob, jac, factor)))
                code = 0
            finally:
                os._exit(code)
        os.close(write)
        self._pid, self._read = pid, read

    def result(self) -> WalkCovariance:
        if self._value is None:
            with os.fdopen(self._read, "rb") as f:
                data = f.read()
            self._read = None
            _, status = os.waitpid(self._pid, 0)
            self._pid = None
            if status != 0 or not data:
                raise RuntimeError(f"the random-walk probes' worker process failed (wait status {status})")
            self._value = pickle.loads(data)
        return self._value

    def __getstate__(self) -> dict:  # to another process: the result itself, never the child's pid
        return {"_value": self.result(), "_pid": None, "_read": None}

    def __del__(self):  # a result never asked for: stop and reap the child
        if self._pid is not None:
            if self._read is not None:
                os.close(self._read)
            os.waitpid(self._pid, 0)
