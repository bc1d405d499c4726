"""IMU samples prepared for the estimators: rate and linear interpolation between samples.

Between samples ``(t_k, y_k)`` and ``(t_k+1, y_k+1)`` the signal is taken as linear:
``y(t) = y_k + (y_k+1 - y_k) (t - t_k) / (t_k+1 - t_k)``.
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

    @classmethod
    def from_samples(cls, imu: ImuSamples) -> ImuTrack:
        return cls(imu.t_s, imu.gyro_rad_s, imu.accel_m_s2)

    def gyro_integral(self, t) -> np.ndarray:
        """``G(t) = ∫ y_g`` from the first sample, exact for the piecewise-linear signal:
        ``G_k + y_k τ + ½ (y_k+1 - y_k) τ² / Δ`` with ``G_k`` the trapezoid sums."""
        if not hasattr(self, "_G"):
            dt = np.diff(self.t_s)[:, None]
            G = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (self.gyro[1:] + self.gyro[:-1]) * dt, axis=0)])
            object.__setattr__(self, "_G", G)
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, self.t_s.size - 2)
        tau = (t - self.t_s[k])[..., None]
        delta = (self.t_s[k + 1] - self.t_s[k])[..., None]
        y0, y1 = self.gyro[k], self.gyro[k + 1]
        return self._G[k] + y0 * tau + 0.5 * (y1 - y0) * tau * tau / delta

    @property
    def rate_hz(self) -> float:
        return float(1.0 / np.median(np.diff(self.t_s)))

    @property
    def t_first(self) -> float:
        return float(self.t_s[0])

    @property
    def t_last(self) -> float:
        return float(self.t_s[-1])

    def interpolate(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Raw gyro and accel at times ``t`` (any shape) -> (..., 3) each."""
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, self.t_s.size - 2)
        a = ((t - self.t_s[k]) / (self.t_s[k + 1] - self.t_s[k]))[..., None]
        return self.gyro[k] + (self.gyro[k + 1] - self.gyro[k]) * a, self.accel[k] + (
            self.accel[k + 1] - self.accel[k]
        ) * a
