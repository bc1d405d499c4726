"""Smooth sinusoidal rig motion with exact derivatives, keeping the target in view.

The motion is designed in the nominal camera frame ``C0`` (camera looking at the target centre
from ``distance_m``) and carried by the IMU:

- camera-frame rotation vector ``φ(t)``, ``φ_i = A_i sin(2π f_i t + ψ_i)`` (plus an optional
  second sinusoid ``A'_i sin(2π f'_i t + ψ'_i)`` per axis; the same for the translation ``T``);
- IMU orientation ``R_W_I(t) = R0 Exp(θ(t))`` with ``R0 = R_W_C0 R_C_I`` and ``θ = R_I_C φ``,
  so that ``R_W_C(t) = R_W_I R_I_C = R_W_C0 Exp(φ(t))`` (since ``R Exp(w) Rᵀ = Exp(R w)``);
- body rate ``ω_I = J_r(θ) θ̇`` (right Jacobian; exact for ``R0 Exp(θ(t))``);
- IMU position ``p_W_I(t) = c0 + R_W_C0 (d_C0(t) + t_C_I)`` where the camera-centre
  displacement ``d_C0 = κ D (-φ_y, φ_x, 0) + T(t)`` turns the camera centre against the pointing
  change (``Exp(φ) e_z ≈ e_z + (φ_y, -φ_x, 0)``, so the target stays near the image centre
  for tracking gain κ = 1 and sweeps across the image for κ < 1) and ``T_i = B_i sin(2π g_i t +
  χ_i)`` adds free translation; velocity and acceleration are its exact derivatives.

The camera centre deviates from ``c0 + R_W_C0 d_C0`` by ``(R_W_C0 - R_W_C(t)) t_C_I`` (a few
cm for the reference lever arm): the design aims the motion, the kinematics stay exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.geometry import so3


def _sinusoids(t: np.ndarray, amp, freq_hz, phase_rad):
    """Values and first two derivatives of ``amp sin(2π f t + ψ)`` per axis: 3 x (N, 3)."""
    t = np.asarray(t, dtype=float)[..., None]
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)
    arg = w * t + np.asarray(phase_rad, dtype=float)
    amp = np.asarray(amp, dtype=float)
    return amp * np.sin(arg), amp * w * np.cos(arg), -amp * w * w * np.sin(arg)


@dataclass(frozen=True)
class MotionState:
    """Rig state at a set of IMU-clock times (arrays over the times)."""

    R_W_I: np.ndarray  # (N, 3, 3)
    p_W_I: np.ndarray  # (N, 3)
    v_W_I: np.ndarray  # (N, 3)
    a_W_I: np.ndarray  # (N, 3)
    omega_I: np.ndarray  # (N, 3) body angular rate


@dataclass(frozen=True)
class SinusoidTrajectory:
    R_W_C0: np.ndarray
    c0_W: np.ndarray
    R_C_I: np.ndarray
    t_C_I: np.ndarray
    distance_m: float
    tracking_gain: float
    rot_amp_rad: tuple
    rot_freq_hz: tuple
    rot_phase_rad: tuple
    trans_amp_m: tuple
    trans_freq_hz: tuple
    trans_phase_rad: tuple
    # optional second sinusoid per axis (zero amplitude: none), added to the first
    rot2_amp_rad: tuple = (0.0, 0.0, 0.0)
    rot2_freq_hz: tuple = (1.0, 1.0, 1.0)
    rot2_phase_rad: tuple = (0.0, 0.0, 0.0)
    trans2_amp_m: tuple = (0.0, 0.0, 0.0)
    trans2_freq_hz: tuple = (1.0, 1.0, 1.0)
    trans2_phase_rad: tuple = (0.0, 0.0, 0.0)

    def _phi(self, t):
        a = _sinusoids(t, self.rot_amp_rad, self.rot_freq_hz, self.rot_phase_rad)
        b = _sinusoids(t, self.rot2_amp_rad, self.rot2_freq_hz, self.rot2_phase_rad)
        return tuple(x + y for x, y in zip(a, b))

    def _translation(self, t):
        a = _sinusoids(t, self.trans_amp_m, self.trans_freq_hz, self.trans_phase_rad)
        b = _sinusoids(t, self.trans2_amp_m, self.trans2_freq_hz, self.trans2_phase_rad)
        return tuple(x + y for x, y in zip(a, b))

    def state(self, t) -> MotionState:
        """Exact pose, velocity, acceleration and body rate at IMU-clock times ``t``."""
        phi, dphi, ddphi = self._phi(t)
        T, dT, ddT = self._translation(t)
        R_I_C = self.R_C_I.T
        theta = phi @ R_I_C.T
        dtheta = dphi @ R_I_C.T
        R0 = self.R_W_C0 @ self.R_C_I
        R_W_I = R0 @ so3.exp(theta)
        omega_I = np.einsum("nij,nj->ni", so3.right_jacobian(theta), dtheta)
        kD = self.tracking_gain * self.distance_m

        def track(x):
            return np.stack([-kD * x[..., 1], kD * x[..., 0], np.zeros(x.shape[:-1])], axis=-1)

        d, dd, ddd = track(phi) + T, track(dphi) + dT, track(ddphi) + ddT
        p = self.c0_W + (d + self.t_C_I) @ self.R_W_C0.T
        return MotionState(R_W_I, p, dd @ self.R_W_C0.T, ddd @ self.R_W_C0.T, omega_I)

    def pose_W_I(self, t) -> tuple[np.ndarray, np.ndarray]:
        s = self.state(t)
        return s.R_W_I, s.p_W_I
