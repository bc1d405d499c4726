"""The motion prior's densities from the recording's own IMU samples.

The filter models each motion chain's last derivative as white noise (``calib_filter``): the
position's snap with density ``q_s`` [m/s⁴/√Hz], the rotation's angular jerk rate with
``q_r`` [rad/s⁴/√Hz]. Under that model the jerk ``j`` (third derivative of the position) and
the angular jerk ``ζ`` (second derivative of the body rate) are Wiener processes,
``j(t + h) - j(t) ~ N(0, q_s² h)`` per axis, so

    q² = mean_k |x(t_k + h) - x(t_k)|² / (3 h)

over the three axes of ``x = j`` or ``x = ζ`` - the statistic the refinement applies to its
own trajectory (``RefineProblem.motion_densities``). Here it is applied to the raw samples
before any estimate exists:

- ``ζ`` is the second derivative of a spline fitted to the gyro's rates;
- ``j`` is the first derivative of a spline fitted to the specific force rotated into a frame
  fixed in space by the integrated gyro, ``a(t) = R(t) f(t)`` (``R`` by ``R_{k+1} = R_k
  Exp(ω_k Δ_k)``). Gravity is constant in that frame and drops out of the derivative; the
  attitude's drift under an uncalibrated gyro bias turns gravity slowly, which adds nothing
  at the knot spacing.

The splines are the refinement's (degree 5, ``problem.knots_for_rate`` knots per second), so
the density is the one of the motion the refinement will fit. **The sensor noise is taken
out**: at knot spacing ``h`` the fitted spline follows part of the white noise, whose own
increments inflate the statistic, the more the faster and noisier the IMU.
The noise level per axis is the fit residuals' spread ``σ`` scaled up by the share of the
noise the fit absorbs; the statistic of white noise of that level, fitted in the same way
(one draw, fixed seed), is subtracted, less three of its own standard errors
(``√(2 / n)`` relative for ``n`` increments per axis) so that a recording whose motion is
buried in the noise gives 0, not noise.

The result never goes below ``floor`` (:class:`~graycal.estimate.filter.calib_model.MotionPrior`'s
default, which suits smooth motion: a tighter prior lags the motion, and the lag reads as a
time delay) and never above ``ceiling``: real hand-held motion has more high-frequency content
than the sinusoids of the simulator, and a filter held to the smooth default lags it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.data.recording import ImuSamples
from graycal.estimate.batch.bspline import UniformBSpline
from graycal.estimate.batch.problem import knots_for_rate
from graycal.estimate.filter.calib_filter import MAX_MOTION_DENSITY, MotionPrior
from graycal.geometry import so3


@dataclass(frozen=True)
class MotionDensities:
    """The densities measured on the IMU samples (noise taken out) and the prior chosen from
    them (within ``floor`` and ``ceiling``)."""

    measured_snap_density: float  # m/s^4/sqrt(Hz)
    measured_angular_snap_density: float  # rad/s^4/sqrt(Hz)
    prior: MotionPrior

    def to_json(self) -> dict:
        return {
            "measured_snap_density": self.measured_snap_density,
            "measured_angular_snap_density": self.measured_angular_snap_density,
            "snap_density": self.prior.snap_density,
            "angular_snap_density": self.prior.angular_snap_density,
        }


def _increment_statistic(spline: UniformBSpline, t: np.ndarray, y: np.ndarray, derivative: int):
    """``mean |Δx|² / (3h)`` of the fitted spline's ``derivative`` at its knots, the number of
    increments, and the fit's residuals."""
    c = spline.fit(t, y)
    tk = spline.t0_s + spline.h_s * np.arange(spline.n_segments + 1)
    tk = tk[(tk >= t[0]) & (tk <= t[-1])]
    x = spline.evaluate(c, *spline.weights(tk, derivative))
    residual = y - spline.evaluate(c, *spline.weights(t, 0))
    return float(np.mean(np.sum(np.diff(x, axis=0) ** 2, axis=1)) / (3.0 * spline.h_s)), tk.size - 1, residual


def _motion_only(spline: UniformBSpline, t: np.ndarray, y: np.ndarray, derivative: int) -> float:
    """The statistic of ``y``'s motion with the noise's share taken out (module docstring)."""
    q2, n, residual = _increment_statistic(spline, t, y, derivative)
    sigma = np.std(residual, axis=0)
    noise = np.random.default_rng(0).normal(size=y.shape) * sigma
    q2_noise, _, r_noise = _increment_statistic(spline, t, noise, derivative)
    absorbed = float(np.mean(np.std(r_noise, axis=0) / np.maximum(sigma, 1e-300)))
    q2_noise /= max(absorbed, 1e-3) ** 2  # the residuals' spread is below the noise's by the share the fit took
    return float(np.sqrt(max(q2 - q2_noise * (1.0 + 3.0 * np.sqrt(2.0 / max(n, 1))), 0.0)))


def attitude_from_gyro(t_s: np.ndarray, gyro_rad_s: np.ndarray) -> np.ndarray:
    """``R_k`` (N, 3, 3) from ``R_0 = I`` and ``R_{k+1} = R_k Exp(ω_k (t_{k+1} - t_k))``."""
    steps = so3.exp(gyro_rad_s[:-1] * np.diff(t_s)[:, None])
    R = np.empty((t_s.size, 3, 3))
    R[0] = np.eye(3)
    for k in range(steps.shape[0]):
        R[k + 1] = R[k] @ steps[k]
    return R


def motion_prior_from_imu(
    imu: ImuSamples, floor: MotionPrior = MotionPrior(), ceiling: float = MAX_MOTION_DENSITY
) -> MotionDensities:
    """The motion prior from the IMU samples (module docstring)."""
    t = np.asarray(imu.t_s, dtype=float)
    rate = float(1.0 / np.median(np.diff(t)))
    spline = UniformBSpline.covering(float(t[0]), float(t[-1]), knots_for_rate(rate))
    a_fixed = np.einsum("nij,nj->ni", attitude_from_gyro(t, imu.gyro_rad_s), imu.accel_m_s2)
    q_s = _motion_only(spline, t, a_fixed, 1)
    q_r = _motion_only(spline, t, np.asarray(imu.gyro_rad_s, dtype=float), 2)
    prior = MotionPrior(q_s, q_r).clipped(floor, ceiling)
    return MotionDensities(q_s, q_r, prior)
