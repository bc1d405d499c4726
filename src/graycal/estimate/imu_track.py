"""IMU samples prepared for the filter: interpolation and the running gyro integral.

Between samples ``(t_k, y_k)`` and ``(t_k+1, y_k+1)`` the signal is taken as linear, so

    y(t)  = y_k + (y_k+1 - y_k) τ / Δ,                     τ = t - t_k, Δ = t_k+1 - t_k
    G(t)  = G_k + y_k τ + ½ (y_k+1 - y_k) τ² / Δ,           G_k = ∫_{t_0}^{t_k} y dt (trapezoid)

``G`` lets the measurement model rotate each row's pose by the integrated (bias-corrected) rate
between the state time and the row time, exactly for the piecewise-linear signal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.data.recording import ImuSamples


@dataclass(frozen=True, eq=False)
class ImuTrack:
    t_s: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    gyro_integral: np.ndarray  # G_k (N, 3)

    @classmethod
    def from_samples(cls, imu: ImuSamples) -> ImuTrack:
        dt = np.diff(imu.t_s)[:, None]
        gyro = imu.gyro_rad_s
        G = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (gyro[1:] + gyro[:-1]) * dt, axis=0)])
        return cls(imu.t_s, gyro, imu.accel_m_s2, G)

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.t_s)))

    @property
    def t_first(self) -> float:
        return float(self.t_s[0])

    @property
    def t_last(self) -> float:
        return float(self.t_s[-1])

    def _locate(self, t: np.ndarray):
        k = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, self.t_s.size - 2)
        delta = self.t_s[k + 1] - self.t_s[k]
        return k, t - self.t_s[k], delta

    def interpolate(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Raw gyro and accel at times ``t`` (any shape) -> (..., 3) each."""
        t = np.asarray(t, dtype=float)
        k, tau, delta = self._locate(t)
        a = (tau / delta)[..., None]
        g = self.gyro[k] + (self.gyro[k + 1] - self.gyro[k]) * a
        f = self.accel[k] + (self.accel[k + 1] - self.accel[k]) * a
        return g, f

    def integral(self, t) -> np.ndarray:
        """``G(t)``: integral of the raw gyro from the first sample to ``t`` (..., 3)."""
        t = np.asarray(t, dtype=float)
        k, tau, delta = self._locate(t)
        y0, y1 = self.gyro[k], self.gyro[k + 1]
        tau = tau[..., None]
        return self.gyro_integral[k] + y0 * tau + 0.5 * (y1 - y0) * tau * tau / delta[..., None]

    def local_rate_fit(self, t: float, half_window_s: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """Raw gyro rate and its slope at ``t`` from a least-squares line through the samples
        within ``±half_window_s`` (at least 3): ``y(t + δ) ≈ c0 + c1 δ``.

        The camera model extrapolates each row's rotation with this smooth fit rather than the
        raw samples: raw samples after ``t`` would enter the measurement and, later, the
        propagation, so their noise would be counted twice (correlated measurement and process
        noise), which biases the time delay and the lever arm.
        """
        i0 = int(np.searchsorted(self.t_s, t - half_window_s, side="left"))
        i1 = int(np.searchsorted(self.t_s, t + half_window_s, side="right"))
        if i1 - i0 < 3:
            i0, i1 = max(0, i0 - 2), min(self.t_s.size, i1 + 2)
        d = self.t_s[i0:i1] - t
        y = self.gyro[i0:i1]
        dm = d.mean()
        dd = d - dm
        c1 = (dd @ (y - y.mean(0))) / max(float(dd @ dd), 1e-300)
        c0 = y.mean(0) - c1 * dm
        return c0, c1

    def nodes(self, t_a: float, t_b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integration nodes from ``t_a`` to ``t_b``: the ends and every sample between them,
        with the raw gyro and accel there (interpolated at the ends)."""
        i0 = np.searchsorted(self.t_s, t_a, side="right")
        i1 = np.searchsorted(self.t_s, t_b, side="left")
        t = np.concatenate([[t_a], self.t_s[i0:i1], [t_b]])
        g, f = self.interpolate(t)
        return t, g, f
