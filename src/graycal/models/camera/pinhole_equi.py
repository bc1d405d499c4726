"""``pinhole-equi``: equidistant fisheye (Kalibr ``equidistant``, OpenCV ``fisheye``).

Parameters ``[fx, fy, cx, cy] + [k1, k2, k3, k4]``. With ``r = sqrt(X² + Y²)`` and the angle
from the optical axis ``θ = atan2(r, Z)``:

    θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸),    m = (θd / r) (X, Y)

and the pinhole stage on m. Points need not be in front (θ may pass 90°): the model is valid
while ``θ -> θd`` is increasing, i.e. its slope ``1 + 3 k1 s + 5 k2 s² + 7 k3 s³ + 9 k4 s⁴``
(s = θ²) stays positive from the axis out to the point, and θ < π.
"""

from __future__ import annotations

import numpy as np

from graycal.models.camera.base import CameraModel, _col, first_positive_root, monotone_up_to

_AXIS_EPS = 1e-10


def theta_slope(dist: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``dθd/dθ`` as a polynomial in ``s = θ²``."""
    k1, k2, k3, k4 = (_col(dist, i) for i in range(4))
    return 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * (7.0 * k3 + s * 9.0 * k4)))


def _theta_d(dist: np.ndarray, theta: np.ndarray) -> np.ndarray:
    k1, k2, k3, k4 = (_col(dist, i) for i in range(4))
    s = theta * theta
    return theta * (1.0 + s * (k1 + s * (k2 + s * (k3 + s * k4))))


class PinholeEqui(CameraModel):
    name = "pinhole-equi"
    intrinsic_names = ("fx", "fy", "cx", "cy")
    distortion_names = ("k1", "k2", "k3", "k4")
    kalibr_distortion_model = "equidistant"

    @classmethod
    def _focal(cls, params):
        return _col(params, 0), _col(params, 1)

    @classmethod
    def _pinhole_param_jacobian(cls, m):
        zero, one = np.zeros_like(m[..., 0]), np.ones_like(m[..., 0])
        return np.stack([np.stack([m[..., 0], zero, one, zero], -1), np.stack([zero, m[..., 1], zero, one], -1)], -2)

    @classmethod
    def _distort(cls, dist, p_C, jacobians, validity=True):
        """With ``s_ = θd / r``: ``m = s_ (X, Y)``, and for j in (X, Y, Z)

            dm/dp_j = s_ e_j[:2] + (X, Y) (θd' dθ/dp_j / r - θd dr/dp_j / r²),

        ``dθ/d(X, Y, Z) = (Z X / r, Z Y / r, -r) / (r² + Z²)``, ``dr/d(X, Y) = (X, Y) / r``,
        ``dm/dk_i = (X, Y) θ^(2i+1) / r``. On the axis (r -> 0, Z > 0) the limit is the pinhole
        Jacobian ``[[1/Z, 0, -X/Z²], [0, 1/Z, -Y/Z²]]``.
        """
        X, Y, Z = p_C[..., 0], p_C[..., 1], p_C[..., 2]
        r = np.hypot(X, Y)
        on_axis = r < _AXIS_EPS * np.maximum(1.0, np.abs(Z))
        rs = np.where(on_axis, 1.0, r)
        theta = np.arctan2(r, Z)
        td = _theta_d(dist, theta)
        Zs = np.where(on_axis & (np.abs(Z) > 0), Z, 1.0)
        scale = np.where(on_axis, 1.0 / Zs, td / rs)
        m = np.stack([scale * X, scale * Y], axis=-1)
        valid = (
            (~on_axis | (Z > 0)) & (theta < np.pi) & monotone_up_to(theta_slope, dist, theta * theta)
            if validity
            else None
        )
        if not jacobians:
            return m, valid
        rho2 = r * r + Z * Z
        rho2 = np.where(rho2 > 0, rho2, 1.0)
        dtheta = np.stack([Z * X / rs, Z * Y / rs, -r], -1) / rho2[..., None]
        dr = np.stack([X / rs, Y / rs, np.zeros_like(r)], -1)
        slope = theta_slope(dist, theta * theta)
        ds = (slope / rs)[..., None] * dtheta - (td / (rs * rs))[..., None] * dr
        J_p = scale[..., None, None] * np.eye(3)[:2] + np.stack([X, Y], -1)[..., :, None] * ds[..., None, :]
        zero = np.zeros_like(X)
        inv = 1.0 / Zs
        J_axis = np.stack([np.stack([inv, zero, -X * inv * inv], -1), np.stack([zero, inv, -Y * inv * inv], -1)], -2)
        J_p = np.where(on_axis[..., None, None], J_axis, J_p)
        powers = np.stack([theta**3, theta**5, theta**7, theta**9], -1) / rs[..., None]
        J_d = np.stack([X, Y], -1)[..., :, None] * powers[..., None, :]
        J_d = np.where(on_axis[..., None, None], 0.0, J_d)
        return m, valid, J_p, J_d

    @classmethod
    def _undistort(cls, dist, m, iterations: int = 30):
        """Solve ``θd(θ) = |m|`` for θ by Newton's method; ray = (sin θ m/|m|, cos θ)."""
        rd = np.linalg.norm(m, axis=-1)
        theta = np.minimum(rd, 3.0)
        for _ in range(iterations):
            slope = theta_slope(dist, theta * theta)
            theta = theta - (_theta_d(dist, theta) - rd) / np.where(np.abs(slope) < 1e-12, 1e-12, slope)
            theta = np.clip(theta, 0.0, np.pi)
        converged = np.abs(_theta_d(dist, theta) - rd) < 1e-9 * np.maximum(1.0, rd)
        valid = converged & (theta < np.pi) & monotone_up_to(theta_slope, dist, theta * theta)
        rds = np.where(rd > 0, rd, 1.0)
        ray = np.stack([np.sin(theta) * m[..., 0] / rds, np.sin(theta) * m[..., 1] / rds, np.cos(theta)], -1)
        return ray, valid

    def max_valid_angle(self) -> float:
        """Angle θ from the optical axis at the edge of the valid domain (at most π)."""
        k1, k2, k3, k4 = self.distortion
        return float(min(np.pi, np.sqrt(first_positive_root([3 * k1, 5 * k2, 7 * k3, 9 * k4], np.pi**2))))
