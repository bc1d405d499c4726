"""Camera-to-camera transforms of a rig and their 1-sigma, from a joint refinement's estimate.

Kalibr's ``T_cn_cnm1`` maps camera ``n-1`` points into camera ``n``; with each camera's
``T_C_I = [R | t]`` (IMU points into the camera)

    T_cn_cnm1 = T_Cn_I T_Cm_I⁻¹:    R = R_n R_mᵀ,    t = t_n - R_n R_mᵀ t_m.

Its error is reported like ``T_C_I``'s: the right-perturbation rotation vector
``ε = log(R̂ᵀ R)`` and the translation, with covariance ``J Σ Jᵀ`` for ``Σ`` the joint
covariance of the two cameras' ``(δR, δt)`` and ``J`` by central differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.geometry import so3


@dataclass(frozen=True, eq=False)
class RigLink:
    """``T_cn_cnm1`` of camera ``camera`` (n) relative to ``previous`` (n-1), with 1-sigma."""

    camera: str
    previous: str
    T: np.ndarray  # 4x4
    rotation_std_rad: np.ndarray  # (3,) right-perturbation
    translation_std_m: np.ndarray  # (3,)
    baseline_m: float  # |t|
    baseline_std_m: float

    @property
    def rotation_deg(self) -> float:
        """The angle of the rotation between the two cameras."""
        return float(np.degrees(np.linalg.norm(so3.log(self.T[:3, :3]))))


def _relative(R_n, t_n, R_m, t_m) -> tuple[np.ndarray, np.ndarray]:
    R = R_n @ R_m.T
    return R, t_n - R @ t_m


def rig_link(
    camera: str, previous: str, R_n: np.ndarray, t_n: np.ndarray, R_m: np.ndarray, t_m: np.ndarray, cov: np.ndarray
) -> RigLink:
    """``T_cn_cnm1`` and its 1-sigma; ``cov`` (12x12): joint covariance of ``(δR_n, δt_n, δR_m,
    δt_m)`` (rotations as right perturbations ``R Exp(δ)``)."""
    R0, t0 = _relative(R_n, t_n, R_m, t_m)

    def err(d: np.ndarray) -> np.ndarray:
        R, t = _relative(so3.boxplus(R_n, d[:3]), t_n + d[3:6], so3.boxplus(R_m, d[6:9]), t_m + d[9:12])
        return np.concatenate([so3.log(R0.T @ R), t, [np.linalg.norm(t)]])

    h = 1e-6
    J = np.zeros((7, 12))
    for k in range(12):
        e = np.zeros(12)
        e[k] = h
        J[:, k] = (err(e) - err(-e)) / (2 * h)
    C = J @ cov @ J.T
    sd = np.sqrt(np.clip(np.diag(C), 0.0, None))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R0, t0
    return RigLink(camera, previous, T, sd[:3], sd[3:6], float(np.linalg.norm(t0)), float(sd[6]))


def rig_links(values: dict, cov: np.ndarray, index: dict, cameras: tuple[str, ...]) -> list[RigLink]:
    """Every consecutive pair's link. ``values``: camera -> ``(R_C_I, t_C_I)``; ``index``:
    camera -> the 6 covariance indices of its ``(δR_C_I, δt_C_I)``, -1 where held fixed (no
    uncertainty from that part)."""
    out = []
    for prev, cam in zip(cameras[:-1], cameras[1:]):
        C = np.zeros((12, 12))
        flat = np.concatenate([np.asarray(index[cam], dtype=int), np.asarray(index[prev], dtype=int)])
        ok = flat >= 0
        C[np.ix_(ok, ok)] = cov[np.ix_(flat[ok], flat[ok])]
        out.append(rig_link(cam, prev, *values[cam], *values[prev], C))
    return out
