"""SO(3): hat/vee, exponential and logarithm maps, right Jacobian, boxplus/boxminus.

Every function is vectorised over leading axes: a rotation vector has shape ``(..., 3)``, a
rotation matrix ``(..., 3, 3)``. Perturbations are on the right (docs/conventions.md):

    R ⊞ δ = R @ Exp(δ),        R1 ⊟ R0 = Log(R0.T @ R1),

so ``(R ⊞ δ) ⊟ R = δ`` for ``|δ| < π``.
"""

from __future__ import annotations

import numpy as np

_SMALL_ANGLE = 1e-4
_NEAR_PI = 1e-3


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix ``[w]x`` with ``hat(w) @ v == cross(w, v)``."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(W: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` (reads the antisymmetric part of ``W``)."""
    W = np.asarray(W, dtype=float)
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        axis=-1,
    )


def exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, with θ = |w| and K = hat(w):

        Exp(w) = I + (sin θ / θ) K + ((1 - cos θ) / θ²) K²

    The two coefficients use their Taylor series (1 - θ²/6, 1/2 - θ²/24) below 1e-4 rad.
    """
    w = np.asarray(w, dtype=float)
    theta2 = np.sum(w * w, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = hat(w)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vector w with Exp(w) = R and |w| <= π.

    With cos θ = (tr R - 1)/2 and the antisymmetric part ``a = vee(R - R.T)/2 = sin θ · u``:
    - generic θ: ``w = θ / sin θ · a``;
    - θ → 0: ``w = (1 + θ²/6) a``;
    - θ → π, where sin θ vanishes: from the symmetric part ``(R + R.T)/2 = cos θ I + (1 - cos θ)
      u uᵀ`` take u from its largest column (sign from ``a``), ``w = θ u``.
    """
    R = np.asarray(R, dtype=float)
    a = vee(R)
    cos_t = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0)
    sin_t = np.linalg.norm(a, axis=-1)
    theta = np.arctan2(sin_t, cos_t)
    small = theta < _SMALL_ANGLE
    near_pi = theta > np.pi - _NEAR_PI
    safe_sin = np.where(small | near_pi, 1.0, sin_t)
    scale = np.where(small, 1.0 + theta * theta / 6.0, theta / safe_sin)
    w = scale[..., None] * a
    if np.any(near_pi):
        w = np.where(near_pi[..., None], _log_near_pi(R, a, theta, cos_t), w)
    return w


def _log_near_pi(R: np.ndarray, a: np.ndarray, theta: np.ndarray, cos_t: np.ndarray) -> np.ndarray:
    """Axis from the symmetric part, for rotations within 1e-3 rad of π (see :func:`log`)."""
    sym = 0.5 * (R + np.swapaxes(R, -1, -2))
    one_minus_cos = np.maximum(1.0 - cos_t, 1e-12)
    uuT = (sym - cos_t[..., None, None] * np.eye(3)) / one_minus_cos[..., None, None]
    diag = np.diagonal(uuT, axis1=-2, axis2=-1)
    k = np.argmax(diag, axis=-1)
    col = np.take_along_axis(uuT, k[..., None, None].repeat(3, axis=-1), axis=-2)[..., 0, :]
    u = col / np.sqrt(np.maximum(np.take_along_axis(diag, k[..., None], axis=-1), 1e-300))
    sign = np.where(np.sum(u * a, axis=-1) < 0.0, -1.0, 1.0)
    return (sign * theta)[..., None] * u


def right_jacobian(w: np.ndarray) -> np.ndarray:
    """Right Jacobian J_r(w): ``Exp(w + ε) ≈ Exp(w) Exp(J_r(w) ε)``, and for R(t) = R0 Exp(w(t))
    the body rate is ``ω = J_r(w) ẇ``. With θ = |w|, K = hat(w):

        J_r(w) = I - ((1 - cos θ)/θ²) K + ((θ - sin θ)/θ³) K²
    """
    w = np.asarray(w, dtype=float)
    theta2 = np.sum(w * w, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < 1e-3
    safe = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / (safe**3))
    K = hat(w)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye - b[..., None, None] * K + c[..., None, None] * (K @ K)


def boxplus(R: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``R ⊞ δ = R @ Exp(δ)`` (perturbation in the body frame, on the right)."""
    return np.asarray(R, dtype=float) @ exp(delta)


def boxminus(R1: np.ndarray, R0: np.ndarray) -> np.ndarray:
    """``R1 ⊟ R0 = Log(R0ᵀ R1)``: the right perturbation that takes R0 to R1."""
    return log(np.swapaxes(np.asarray(R0, dtype=float), -1, -2) @ np.asarray(R1, dtype=float))
