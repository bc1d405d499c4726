"""The camera-model interface shared by every model, and the pinhole stage they all share.

A model maps a point in the camera frame ``p_C = (X, Y, Z)`` (x right, y down, z forward) to a
pixel in two stages:

    m = distort(d, p_C)                  distorted normalised coordinates (model specific)
    u = fx * m_x + cx,   v = fy * m_y + cy        (pinhole stage; fx = fy = f for one focal)

The parameter vector is ``params = intrinsics ++ distortion`` in the order of
``intrinsic_names + distortion_names``. All functions broadcast: ``params`` of shape
``(..., P)`` against points ``(..., N, 3)`` (e.g. one parameter set per UKF sigma point).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from graycal.errors import InputError


def _col(params: np.ndarray, i: int) -> np.ndarray:
    """Parameter ``i`` shaped to broadcast against per-point arrays ``(..., N)``."""
    return params[..., i][..., None]


class CameraModel(ABC):
    """A camera model with fixed parameters; the class methods work on any parameter array."""

    name: ClassVar[str]
    intrinsic_names: ClassVar[tuple[str, ...]]
    distortion_names: ClassVar[tuple[str, ...]]
    kalibr_camera_model: ClassVar[str] = "pinhole"
    kalibr_distortion_model: ClassVar[str]
    # whether the filter's compiled camera kernel (estimate/filter/kernels.camera_predict) projects this model
    has_compiled_projection: ClassVar[bool] = False

    def __init__(self, intrinsics, distortion):
        intr = np.array(intrinsics, dtype=float).reshape(-1)
        dist = np.array(distortion, dtype=float).reshape(-1)
        if intr.size != len(self.intrinsic_names):
            raise InputError(
                None,
                f"camera model {self.name} takes {len(self.intrinsic_names)} intrinsics "
                f"{list(self.intrinsic_names)}, got {intr.size}",
            )
        if dist.size != len(self.distortion_names):
            raise InputError(
                None,
                f"camera model {self.name} takes {len(self.distortion_names)} distortion "
                f"coefficients {list(self.distortion_names)}, got {dist.size}",
            )
        if not (np.all(np.isfinite(intr)) and np.all(np.isfinite(dist))):
            raise InputError(None, f"camera model {self.name}: parameters must be finite")
        intr.setflags(write=False)
        dist.setflags(write=False)
        self.intrinsics = intr
        self.distortion = dist

    # ----------------------------------------------------------------- parameter bookkeeping
    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        return cls.intrinsic_names + cls.distortion_names

    @classmethod
    def n_params(cls) -> int:
        return len(cls.intrinsic_names) + len(cls.distortion_names)

    @classmethod
    def from_params(cls, params) -> CameraModel:
        params = np.asarray(params, dtype=float)
        k = len(cls.intrinsic_names)
        return cls(params[:k], params[k:])

    @property
    def params(self) -> np.ndarray:
        return np.concatenate([self.intrinsics, self.distortion])

    def __repr__(self) -> str:
        return f"{type(self).__name__}(intrinsics={self.intrinsics.tolist()}, distortion={self.distortion.tolist()})"

    # ------------------------------------------------------------------ per-model pieces
    @classmethod
    @abstractmethod
    def _focal(cls, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(fx, fy)`` broadcastable to per-point arrays."""

    @classmethod
    @abstractmethod
    def _pinhole_param_jacobian(cls, m: np.ndarray) -> np.ndarray:
        """d(u, v) / d(intrinsics) at distorted normalised coordinates ``m`` -> (..., 2, K)."""

    @classmethod
    @abstractmethod
    def _distort(cls, dist: np.ndarray, p_C: np.ndarray, jacobians: bool, validity: bool = True):
        """``m, valid[, J_m_p (..., 2, 3), J_m_dist (..., 2, D)]`` for points ``p_C``
        (``valid`` is None when ``validity`` is False)."""

    @classmethod
    @abstractmethod
    def _undistort(cls, dist: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays ``(..., 3)`` and validity for distorted normalised coordinates ``m``."""

    # ------------------------------------------------------------------------ public API
    @classmethod
    def project_params(cls, params: np.ndarray, p_C: np.ndarray, jacobians: bool = False, validity: bool = True):
        """Project ``p_C (..., N, 3)`` with ``params (..., P)``.

        Returns ``uv (..., N, 2)`` and ``valid (..., N)``; with ``jacobians=True`` also
        ``J_point (..., N, 2, 3)`` and ``J_params (..., N, 2, P)``. Invalid points (behind the
        camera, or beyond the radius where the distortion stops being invertible) still get
        finite numbers, flagged by ``valid``; ``validity=False`` skips that check (``valid``
        is then None) for callers that evaluate many parameter sets at known-good points.
        """
        params = np.asarray(params, dtype=float)
        p_C = np.asarray(p_C, dtype=float)
        k = len(cls.intrinsic_names)
        fx, fy = cls._focal(params)
        cx, cy = _col(params, k - 2), _col(params, k - 1)
        dist = params[..., k:]
        out = cls._distort(dist, p_C, jacobians, validity)
        m, valid = out[0], out[1]
        uv = np.stack([fx * m[..., 0] + cx, fy * m[..., 1] + cy], axis=-1)
        if not jacobians:
            return uv, valid
        J_m_p, J_m_d = out[2], out[3]
        F = np.stack([fx, fy], axis=-1)[..., :, None]
        J_point = F * J_m_p
        J_params = np.concatenate([cls._pinhole_param_jacobian(m), F * J_m_d], axis=-1)
        return uv, valid, J_point, J_params

    def project(self, p_C: np.ndarray, jacobians: bool = False):
        """Project points ``p_C (N, 3)`` with this model's parameters (see :meth:`project_params`)."""
        return self.project_params(self.params, p_C, jacobians)

    def unproject(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays ``(N, 3)`` in the camera frame for pixels ``uv (N, 2)``, and validity.

        Inverts the pinhole stage exactly and the distortion by Newton iterations; a pixel
        whose ray lies outside the model's valid domain is flagged invalid.
        """
        uv = np.asarray(uv, dtype=float)
        k = len(self.intrinsic_names)
        fx, fy = self._focal(self.params)
        cx, cy = self.params[k - 2], self.params[k - 1]
        m = np.stack([(uv[..., 0] - cx) / fx[..., 0], (uv[..., 1] - cy) / fy[..., 0]], axis=-1)
        return self._undistort(self.distortion, m)


def monotone_up_to(slope, dist: np.ndarray, s: np.ndarray, samples: int = 16) -> np.ndarray:
    """True where the radial map's slope ``slope(dist, s')`` is positive for all ``s' in (0, s]``.

    A radial model ``r -> r * d(r)`` is invertible, hence valid, up to the first radius where
    its derivative (a polynomial in ``s = r**2`` with value 1 at 0) reaches zero. The check
    samples ``samples`` points of ``(0, s]`` per point (the last one is ``s`` itself, so the
    boundary is exact) and stays vectorised over points and parameter sets.
    """
    ok = slope(dist, s) > 0.0
    for j in range(1, samples):
        ok = ok & (slope(dist, s * (j / samples)) > 0.0)
    return ok


def first_positive_root(coeffs: list[float], cap: float) -> float:
    """Smallest positive root of ``1 + c_1 s + c_2 s**2 + ...`` (``coeffs = [c_1, ...]``),
    or ``cap`` when there is none below it: the edge of a radial model's valid domain in s."""
    c = [1.0] + [float(x) for x in coeffs]
    while len(c) > 1 and c[-1] == 0.0:
        c.pop()
    if len(c) == 1:
        return float(cap)
    roots = np.roots(c[::-1])
    real = roots[np.abs(roots.imag) < 1e-9 * np.maximum(1.0, np.abs(roots.real))].real
    pos = real[real > 0.0]
    return float(min(cap, pos.min())) if pos.size else float(cap)
