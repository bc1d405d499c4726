"""The bias random walk of a gyro or an accelerometer, from the refinement's IMU residuals.

The refinement holds each bias constant over the recording. If the true bias wanders as a
random walk ``b(t) = b_0 + √q B(t)`` (``B`` a standard Wiener process, ``√q`` the random-walk
density, rad/s²/√Hz or m/s³/√Hz), the wander stays in the residuals: the trajectory cannot
take it up (the camera pins the pose within a frame interval) and the constant bias takes up
only its mean. Averaged over windows of ``W`` seconds starting at ``a_i`` (from the first
sample), one axis's residual means are

    m_i = c + √q A_i + ε_i,    A_i = (1/W) ∫_{a_i}^{a_i+W} B(s) ds,    Var ε_i = v n̄ / n_i

with ``n_i`` samples in window ``i`` and the white part ``v`` free per axis (the spline
takes a share of the white noise, so ``v`` is not ``σ²/n̄``). For windows that do not overlap,
``Cov(A_i, A_j) = a_i + W/2`` (``a_i < a_j``) and ``Var A_i = a_i + W/3``. The unknown ``c``
(and ``B(0)``) leave by differencing neighbouring means, ``d = D m`` (restricted likelihood):

    d ~ N(0, v_x D N Dᵀ + q D K Dᵀ)  per axis,  N = diag(n̄ / n_i),  K_ij = Cov(A_i, A_j)

The three axes share ``q`` (one random walk per sensor, as Kalibr and OpenVINS state it) and
have their own ``v``. :func:`bias_random_walk` maximises this likelihood over
``(v_x, v_y, v_z, √q)``; ``√q``'s 1-sigma is from the likelihood's curvature, the upper 95 %
bound where the profile likelihood has fallen by 1.35 (2.71/2: one-sided), and the recording
carries the random walk when the likelihood-ratio statistic ``2 (ℓ(q̂) - ℓ(0))`` exceeds
:data:`CARRIED_LR` (about 3 sigma for a parameter on its boundary, ``P(½χ²₁ > 9) = 0.0013``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import linalg, optimize

from graycal.estimate.batch.walk_absorption import default_window_s, window_bins
from graycal.models.params import NoiseParams

__all__ = [
    "CARRIED_LR",
    "MIN_WINDOWS",
    "RandomWalkEstimate",
    "bias_random_walk",
    "imu_random_walks",
    "with_carried_walks",
    "with_random_walk_estimates",
]

CARRIED_LR = 9.0  # likelihood-ratio statistic above which the recording carries the random walk
MIN_WINDOWS = 12  # fewer window means than this say nothing about a random walk
_UPPER_DROP = 1.353  # log-likelihood drop of the one-sided 95 % profile bound (2.706 / 2)


@dataclass(frozen=True)
class RandomWalkEstimate:
    """One sensor's random walk from its residuals (module docstring); densities in the
    sensor's unit per second per √Hz (rad/s²/√Hz, m/s³/√Hz)."""

    sensor: str  # "gyro" | "accel"
    value: float  # √q̂ (0 when the likelihood is largest without a random walk)
    std: float  # 1-sigma of value (nan when value is 0)
    upper_95: float  # one-sided 95 % upper bound of √q (inf when there are too few windows)
    likelihood_ratio: float  # 2 (ℓ(q̂) - ℓ(0))
    window_s: float
    windows: int

    @property
    def carried(self) -> bool:
        """Whether the recording shows a random walk (the likelihood ratio above :data:`CARRIED_LR`)."""
        return self.likelihood_ratio > CARRIED_LR

    def to_json(self) -> dict:
        """``diagnostics.random_walk_estimates.<sensor>``: the estimate, its 1-sigma, the upper
        95 % bound, the likelihood ratio, whether the recording carries it, and the windows."""
        return {
            "value": self.value,
            "std": self.std,
            "upper_95": self.upper_95,
            "likelihood_ratio": self.likelihood_ratio,
            "carried": self.carried,
            "window_s": self.window_s,
            "windows": self.windows,
        }


def _window_means(t_s: np.ndarray, residual: np.ndarray, window_s: float):
    """Means of ``residual (N, k)`` over the windows of ``batch.walk_absorption.window_bins``,
    their starts from the first sample and their sample counts."""
    win, starts, counts = window_bins(t_s, window_s)
    r, inside = np.asarray(residual, float), win >= 0
    sums = np.stack([np.bincount(win[inside], r[inside, a], minlength=counts.size) for a in range(r.shape[1])], axis=1)
    return sums / counts[:, None], starts, counts


def _restricted_covariances(starts: np.ndarray, counts: np.ndarray, window_s: float):
    """``D N Dᵀ`` and ``D K Dᵀ`` of the module docstring for neighbouring differences."""
    a = starts
    K = np.minimum.outer(a, a) + window_s / 2.0
    K[np.diag_indices_from(K)] = a + window_s / 3.0
    n = counts.size
    D = np.zeros((n - 1, n))
    D[np.arange(n - 1), np.arange(n - 1)] = -1.0
    D[np.arange(n - 1), np.arange(1, n)] = 1.0
    N = np.mean(counts) / counts
    return (D * N) @ D.T, D @ K @ D.T


def _loglik(z2: np.ndarray, lam: np.ndarray, v: np.ndarray, q: float) -> float:
    """Log-likelihood (constants dropped) of every axis's differences in the basis where both
    covariances are diagonal: ``z_jk ~ N(0, v_k + q λ_jk)``; ``z2``, ``lam`` (m, 3)."""
    var = v[None, :] + q * lam
    return -0.5 * float(np.sum(z2 / var + np.log(var)))


def _profile(z2: np.ndarray, lam: np.ndarray, q: float) -> float:
    """The log-likelihood at ``q`` with each axis's ``v`` at its best."""
    if q == 0.0:  # closed form
        return _loglik(z2, lam, z2.mean(axis=0), 0.0)
    v = np.empty(z2.shape[1])
    for k in range(z2.shape[1]):  # on a grid first: over v the likelihood may have several maxima
        z, lk = z2[:, k : k + 1], lam[:, k : k + 1]
        grid = np.log(z.mean()) + np.linspace(-25.0, 1.0, 105)
        var = np.exp(grid)[None, :] + q * lk  # (m, grid)
        j = int(np.argmin(np.sum(z / var + np.log(var), axis=0)))
        lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
        nll = lambda lv: -_loglik(z, lk, np.exp([lv]), q)  # noqa: B023, E731
        v[k] = np.exp(optimize.minimize_scalar(nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-8}).x)
    return _loglik(z2, lam, v, q)


def bias_random_walk(
    sensor: str,
    t_s: np.ndarray,
    residual: np.ndarray,
    window_s: float | None = None,
    walk_covariance: tuple[np.ndarray, np.ndarray] | None = None,
) -> RandomWalkEstimate:
    """The random walk of ``sensor`` from its residuals ``(N, 3)`` (measured minus predicted)
    at ``t_s`` (module docstring). ``window_s``: None for ``batch.walk_absorption.default_window_s``.
    ``walk_covariance``: per axis the window means' covariances under a unit walk and under
    unit white noise, with the fit's share taken out (two ``(3, n, n)``, ``batch.walk_absorption``,
    on these windows), in place of ``K`` and ``N`` (which hold where the fit takes nothing). Both covariances are
    made diagonal at once (``S_walk u = λ S_white u``, per axis), so that each likelihood
    evaluation costs a sum over the differences."""
    span = float(t_s[-1] - t_s[0]) if len(t_s) else 0.0
    window_s = default_window_s(span) if window_s is None else float(window_s)
    m, starts, counts = _window_means(t_s, residual, window_s)
    if counts.size < MIN_WINDOWS:
        return RandomWalkEstimate(sensor, 0.0, float("nan"), float("inf"), 0.0, window_s, int(counts.size))
    S_white, S_walk = _restricted_covariances(starts, counts, window_s)
    pairs = [(S_walk, S_white)] * 3
    if walk_covariance is not None:
        D = np.diff(np.eye(counts.size), axis=0)
        walk, white = walk_covariance
        scale = float(np.mean(counts))  # white noise's share in the units of N
        pairs = [(D @ walk[a] @ D.T, scale * (D @ white[a] @ D.T)) for a in range(3)]
    d = np.diff(m, axis=0)
    lam, z2 = np.empty_like(d), np.empty_like(d)
    for a, (S, Sw) in enumerate(pairs):
        lam_a, U = linalg.eigh(0.5 * (S + S.T), 0.5 * (Sw + Sw.T))
        lam[:, a], z2[:, a] = np.maximum(lam_a, 0.0), (U.T @ d[:, a]) ** 2
    l0 = _profile(z2, lam, 0.0)
    scale = float(np.mean(z2)) / max(
        float(np.mean(lam)), 1e-300
    )  # q at which the walk's share matches the white part's
    neg = lambda th: -_loglik(z2, lam, np.exp(th[:3]), th[3] ** 2 * scale)  # noqa: E731
    v0 = np.log(z2.mean(axis=0))
    best = min(
        (
            optimize.minimize(
                neg, np.r_[v0, s0], method="Nelder-Mead", options={"xatol": 1e-8, "fatol": 1e-10, "maxiter": 4000}
            )
            for s0 in (0.05, 0.5, 2.0)
        ),
        key=lambda r: r.fun,
    )
    s_hat, l_hat = abs(float(best.x[3])), -float(best.fun)
    if l_hat <= l0 or s_hat < 1e-9:
        s_hat, l_hat = 0.0, l0
    std = float("nan")
    if s_hat > 0.0:
        cov = np.linalg.pinv(_hessian(neg, np.r_[best.x[:3], s_hat]))
        if cov[3, 3] > 0:
            std = float(np.sqrt(cov[3, 3] * scale))
    upper = _upper_bound(z2, lam, l_hat, max(s_hat, 1e-3), scale)
    return RandomWalkEstimate(
        sensor, float(s_hat * np.sqrt(scale)), std, upper, 2.0 * (l_hat - l0), window_s, int(counts.size)
    )


def _hessian(f, x: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """Central-difference Hessian of ``f`` at ``x``."""
    n = x.size
    H = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            e_i, e_j = np.eye(n)[i] * h, np.eye(n)[j] * h
            H[i, j] = H[j, i] = (f(x + e_i + e_j) - f(x + e_i - e_j) - f(x - e_i + e_j) + f(x - e_i - e_j)) / (
                4 * h * h
            )
    return H


def _upper_bound(z2: np.ndarray, lam: np.ndarray, l_hat: float, s_from: float, scale: float) -> float:
    """The ``√q`` above the estimate where the profile log-likelihood is :data:`_UPPER_DROP`
    below its maximum (``s`` in units of ``√scale``)."""
    gap = lambda s: _profile(z2, lam, s * s * scale) - (l_hat - _UPPER_DROP)  # noqa: E731
    lo = hi = s_from
    for _ in range(60):
        lo, hi = hi, 2.0 * hi
        if gap(hi) < 0:
            return float(optimize.brentq(gap, lo, hi, xtol=1e-6 * hi) * np.sqrt(scale))
    return float("inf")


def imu_random_walks(imu) -> dict[str, RandomWalkEstimate]:
    """Both sensors' estimates from the refinement's ``ImuResiduals`` (with the fit's share of
    a walk, ``imu.walk``, where the refinement measured it)."""
    w = None if imu.walk is None else imu.walk.result()
    return {
        name: bias_random_walk(
            name, imu.t_s, r, None if w is None else w.window_s, None if w is None else (w.windows[name], w.white[name])
        )
        for name, r in (("accel", imu.accel_m_s2), ("gyro", imu.gyro_rad_s))
    }


def with_carried_walks(noise, walks: dict[str, RandomWalkEstimate]):
    """``noise`` with the random walks the recording carries; the others left at 0 (not
    estimated: the run's outputs state a prior for them, ``workflow.with_random_walks``)."""
    return replace(
        noise,
        accel_random_walk=walks["accel"].value if walks["accel"].carried else 0.0,
        gyro_random_walk=walks["gyro"].value if walks["gyro"].carried else 0.0,
    )


def with_random_walk_estimates(noise: NoiseParams, noise_std: dict, walks: dict[str, RandomWalkEstimate]):
    """The final noise and its 1-sigma with the random walks the recording carries."""
    std = dict(noise_std) | {f"{k}_random_walk": w.std for k, w in walks.items() if w.carried}
    return with_carried_walks(noise, walks), std
