"""IMU intrinsic error model (per sensor: scale, misalignment, bias) and noise discretisation.

For each triad, ``S = diag(s)`` and the unit upper-triangular misalignment

    M = [[1, m1, m2],
         [0, 1,  m3],
         [0, 0,  1 ]]

map the true quantity in the IMU frame to the measurement (docs/conventions.md):

    omega_meas = S_g M_g omega_I + b_g + n_g
    accel_meas = S_a M_a R_W_I.T (a_W - g_W) + b_a + n_a

The inverse, used to drive the filter with measurements, is ``x = M⁻¹ S⁻¹ (y - b)`` solved by
back substitution (no matrix inverse):
``z = (y - b) / s;  x3 = z3;  x2 = z2 - m3 x3;  x1 = z1 - m1 x2 - m2 x3``.
All functions broadcast over leading axes, so one call serves many UKF sigma points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DEG = np.pi / 180.0


def _vec3(x) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.size != 3:
        raise ValueError(f"expected 3 values (or one for all axes), got {a.size}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class TriadIntrinsics:
    """Scale ``s``, misalignment ``(m1, m2, m3)`` and bias ``b`` of one sensor triad (SI units)."""

    scale: np.ndarray = field(default_factory=lambda: _vec3(1.0))
    misalignment: np.ndarray = field(default_factory=lambda: _vec3(0.0))
    bias: np.ndarray = field(default_factory=lambda: _vec3(0.0))

    def __post_init__(self):
        for name in ("scale", "misalignment", "bias"):
            object.__setattr__(self, name, _vec3(getattr(self, name)))

    def matrix(self) -> np.ndarray:
        """``S @ M``."""
        return triad_matrix(self.scale, self.misalignment)


def misalignment_matrix(m: np.ndarray) -> np.ndarray:
    """Unit upper-triangular ``M`` from ``m = (m1, m2, m3)`` (broadcast over leading axes)."""
    m = np.asarray(m, dtype=float)
    M = np.zeros(m.shape[:-1] + (3, 3))
    M[..., 0, 0] = M[..., 1, 1] = M[..., 2, 2] = 1.0
    M[..., 0, 1] = m[..., 0]
    M[..., 0, 2] = m[..., 1]
    M[..., 1, 2] = m[..., 2]
    return M


def triad_matrix(scale, misalignment) -> np.ndarray:
    """``S M`` of one triad: ``y = S M x + b``."""
    return np.diag(np.asarray(scale, dtype=float)) @ misalignment_matrix(misalignment)


def distort_triad(x: np.ndarray, scale, misalignment, bias) -> np.ndarray:
    """``y = S M x + b`` (truth in the IMU frame -> noise-free measurement)."""
    x = np.asarray(x, dtype=float)
    scale, m, bias = (np.asarray(a, dtype=float) for a in (scale, misalignment, bias))
    mx = np.stack(
        [
            x[..., 0] + m[..., 0] * x[..., 1] + m[..., 1] * x[..., 2],
            x[..., 1] + m[..., 2] * x[..., 2],
            x[..., 2],
        ],
        axis=-1,
    )
    return scale * mx + bias


def correct_triad(y: np.ndarray, scale, misalignment, bias) -> np.ndarray:
    """``x = M⁻¹ S⁻¹ (y - b)`` (measurement -> truth in the IMU frame), by back substitution."""
    y = np.asarray(y, dtype=float)
    scale, m, bias = (np.asarray(a, dtype=float) for a in (scale, misalignment, bias))
    z = (y - bias) / scale
    x3 = z[..., 2]
    x2 = z[..., 1] - m[..., 2] * x3
    x1 = z[..., 0] - m[..., 0] * x2 - m[..., 1] * x3
    return np.stack([x1, x2, x3], axis=-1)


def specific_force(R_W_I: np.ndarray, a_W: np.ndarray, g_W: np.ndarray) -> np.ndarray:
    """``f_I = R_W_Iᵀ (a_W − g_W)``: what an ideal accelerometer measures, in I (broadcast)."""
    return np.einsum("...ji,...j->...i", R_W_I, np.asarray(a_W) - np.asarray(g_W))


def imu_measurement(omega_I: np.ndarray, f_I: np.ndarray, gyro: tuple, accel: tuple) -> np.ndarray:
    """Noise-free ``[y_g, y_a]`` (..., 6): ``distort_triad`` of the body rate and of the
    specific force with ``gyro`` / ``accel`` = ``(scale, misalignment, bias)``. The one IMU
    model of the filter and the refinement (``kernels.imu_model`` is its compiled twin)."""
    return np.concatenate([distort_triad(omega_I, *gyro), distort_triad(f_I, *accel)], axis=-1)


def gyro_measurement(omega_I: np.ndarray, gyro: TriadIntrinsics) -> np.ndarray:
    """Noise-free ``omega_meas = S_g M_g omega_I + b_g``."""
    return distort_triad(omega_I, gyro.scale, gyro.misalignment, gyro.bias)


def accel_measurement(R_W_I: np.ndarray, a_W: np.ndarray, g_W: np.ndarray, accel: TriadIntrinsics) -> np.ndarray:
    """Noise-free ``accel_meas = S_a M_a R_W_I.T (a_W - g_W) + b_a`` (specific force)."""
    return distort_triad(specific_force(R_W_I, a_W, g_W), accel.scale, accel.misalignment, accel.bias)


def discretise_density(density: float, rate_hz: float) -> float:
    """Standard deviation of one sample of white noise with continuous-time ``density``
    (units per sqrt(Hz)) sampled at ``rate_hz``: ``sigma_discrete = density * sqrt(rate_hz)``.
    Example: 0.1 m/s²/√Hz at 100 Hz -> 1.0 m/s² per sample."""
    return float(density) * float(np.sqrt(rate_hz))


def deg_to_rad(x):
    """Degrees (or deg/s, deg/s/√Hz) to radians (rad/s, rad/s/√Hz)."""
    return np.asarray(x, dtype=float) * DEG
