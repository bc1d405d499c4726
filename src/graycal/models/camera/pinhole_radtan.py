"""``pinhole-radtan``: pinhole with radial-tangential (Brown-Conrady) distortion, as Kalibr's
``pinhole`` + ``radtan`` and OpenCV's 4-coefficient model.

Parameters ``[fx, fy, cx, cy] + [k1, k2, p1, p2]``. With ``x = X/Z, y = Y/Z, r² = x² + y²``:

    d  = 1 + k1 r² + k2 r⁴
    mx = x d + 2 p1 x y + p2 (r² + 2 x²)
    my = y d + p1 (r² + 2 y²) + 2 p2 x y

Valid for ``Z > 0`` while the radial map ``r -> r d(r)`` is increasing, i.e. its slope
``1 + 3 k1 s + 5 k2 s²`` (s = r²) stays positive from the centre out to the point.
"""

from __future__ import annotations

import numpy as np

from graycal.models.camera.base import CameraModel, _col, first_positive_root, monotone_up_to

_MIN_DEPTH = 1e-9


def radial_slope(dist: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``d(r d(r))/dr = 1 + 3 k1 s + 5 k2 s²`` with ``s = r²``."""
    return 1.0 + 3.0 * _col(dist, 0) * s + 5.0 * _col(dist, 1) * s * s


def normalise(p_C: np.ndarray):
    """``x = X/Z, y = Y/Z`` (with Z clamped away from 0) and d(x, y)/d(X, Y, Z) (..., 2, 3)."""
    Z = p_C[..., 2]
    front = Z > _MIN_DEPTH
    Zs = np.where(front, Z, _MIN_DEPTH)
    x = p_C[..., 0] / Zs
    y = p_C[..., 1] / Zs
    zero = np.zeros_like(x)
    inv = 1.0 / Zs
    J = np.stack([np.stack([inv, zero, -x * inv], -1), np.stack([zero, inv, -y * inv], -1)], -2)
    return x, y, front, J


def radtan_distort(dist: np.ndarray, x: np.ndarray, y: np.ndarray, jacobians: bool):
    """Apply radial-tangential distortion; ``dist`` may hold 2 (radial only) or 4 coefficients.

    Jacobians (when asked): d(mx, my)/d(x, y) (..., 2, 2) and d(mx, my)/d(dist) (..., 2, D).
    """
    k1, k2 = _col(dist, 0), _col(dist, 1)
    tangential = dist.shape[-1] == 4
    p1 = _col(dist, 2) if tangential else 0.0
    p2 = _col(dist, 3) if tangential else 0.0
    r2 = x * x + y * y
    d = 1.0 + k1 * r2 + k2 * r2 * r2
    mx = x * d + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    my = y * d + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    m = np.stack([mx, my], axis=-1)
    if not jacobians:
        return m, None, None
    dd = k1 + 2.0 * k2 * r2  # (1/2) d(d)/d(r²) * 2 -> d(d)/dx = 2 x dd
    cross = 2.0 * x * y * dd + 2.0 * p1 * x + 2.0 * p2 * y
    J_xy = np.stack(
        [
            np.stack([d + 2.0 * x * x * dd + 2.0 * p1 * y + 6.0 * p2 * x, cross], -1),
            np.stack([cross, d + 2.0 * y * y * dd + 6.0 * p1 * y + 2.0 * p2 * x], -1),
        ],
        -2,
    )
    cols = [np.stack([x * r2, y * r2], -1), np.stack([x * r2 * r2, y * r2 * r2], -1)]
    if tangential:
        cols += [np.stack([2.0 * x * y, r2 + 2.0 * y * y], -1), np.stack([r2 + 2.0 * x * x, 2.0 * x * y], -1)]
    J_d = np.stack(cols, axis=-1)
    return m, J_xy, J_d


def radtan_undistort(dist: np.ndarray, m: np.ndarray, iterations: int = 30):
    """Invert :func:`radtan_distort` by Newton's method from ``(x, y) = m``; unit rays out.

    Each point iterates until its step is below 1e-15 (relative; Newton's quadratic convergence
    makes that a few steps), at most ``iterations`` times: the converged points leave the set,
    so one point that does not converge costs only its own iterations."""
    shape = m.shape[:-1]
    mp = m.reshape(-1, 2)
    dp = np.broadcast_to(np.asarray(dist, dtype=float)[..., None, :], shape + dist.shape[-1:]).reshape(mp.shape[0], -1)
    x, y = mp[:, :1].copy(), mp[:, 1:].copy()  # (P, 1): broadcast against dp's columns (P, 1)
    act = np.arange(mp.shape[0])
    for _ in range(iterations):
        if act.size == 0:
            break
        xa, ya = x[act], y[act]
        mm, J, _ = radtan_distort(dp[act], xa, ya, True)
        r = mm[:, 0] - mp[act]
        J = J[:, 0]
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        dx = (J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / det
        dy = (-J[:, 1, 0] * r[:, 0] + J[:, 0, 0] * r[:, 1]) / det
        x[act, 0] = xa[:, 0] - dx
        y[act, 0] = ya[:, 0] - dy
        moving = (np.abs(dx) > 1e-15 * np.maximum(1.0, np.abs(xa[:, 0]))) | (
            np.abs(dy) > 1e-15 * np.maximum(1.0, np.abs(ya[:, 0]))
        )
        act = act[moving | ~np.isfinite(dx + dy)]
    x, y = x.reshape(shape), y.reshape(shape)
    mm, _, _ = radtan_distort(dist, x, y, False)
    converged = np.all(np.abs(mm - m) < 1e-9 * np.maximum(1.0, np.abs(m)), axis=-1)
    valid = converged & monotone_up_to(radial_slope, dist, x * x + y * y)
    ray = np.stack([x, y, np.ones_like(x)], axis=-1)
    return ray / np.linalg.norm(ray, axis=-1, keepdims=True), valid


class BrownDistortionModel(CameraModel):
    """Shared distortion stage of ``pinhole-radtan`` and ``pinhole-radial`` (not registered)."""

    has_compiled_projection = True

    @classmethod
    def _distort(cls, dist, p_C, jacobians, validity=True):
        x, y, front, J_xy_p = normalise(p_C)
        m, J_m_xy, J_m_d = radtan_distort(dist, x, y, jacobians)
        valid = front & monotone_up_to(radial_slope, dist, x * x + y * y) if validity else None
        if not jacobians:
            return m, valid
        return m, valid, J_m_xy @ J_xy_p, J_m_d

    @classmethod
    def _undistort(cls, dist, m):
        return radtan_undistort(dist, m)

    def max_valid_radius(self) -> float:
        """Undistorted radius r = |(X/Z, Y/Z)| at the edge of the valid domain (inf if none)."""
        k1, k2 = self.distortion[:2]
        return float(np.sqrt(first_positive_root([3.0 * k1, 5.0 * k2], np.inf)))


class PinholeRadtan(BrownDistortionModel):
    name = "pinhole-radtan"
    intrinsic_names = ("fx", "fy", "cx", "cy")
    distortion_names = ("k1", "k2", "p1", "p2")
    kalibr_distortion_model = "radtan"

    @classmethod
    def _focal(cls, params):
        return _col(params, 0), _col(params, 1)

    @classmethod
    def _pinhole_param_jacobian(cls, m):
        zero, one = np.zeros_like(m[..., 0]), np.ones_like(m[..., 0])
        return np.stack([np.stack([m[..., 0], zero, one, zero], -1), np.stack([zero, m[..., 1], zero, one], -1)], -2)
