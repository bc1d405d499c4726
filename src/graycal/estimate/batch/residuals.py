"""The final refinement's residuals in measurement units, as typed records for the report.

The refinement works on whitened residuals (``batch.problem``): a corner row is
``(π(p_C) - uv) · keep / σ_px``, an IMU row ``(y - h(x)) / σ`` with the per-sample 1-sigma
``σ = density · √rate``. :func:`refine_residuals` undoes the whitening at the final solution,
so the report's numbers are the ones the console prints (the RMS of the kept corners is the
refinement's ``reprojection_rms_px``). Every residual here is *measured minus predicted*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.estimate.batch.walk_absorption import WalkCovarianceJob

__all__ = ["CornerResiduals", "ImuResiduals", "RefineResiduals", "refine_residuals"]


@dataclass(frozen=True, eq=False)
class CornerResiduals:
    """One camera's corners at the final solution."""

    camera: str
    t_s: np.ndarray  # (N,) stamp of each corner's frame, camera clock [s]
    uv_px: np.ndarray  # (N, 2) detected corner [px]
    residual_px: np.ndarray  # (N, 2) detected minus predicted [px]; 0 where rejected
    kept: np.ndarray  # (N,) bool, False for corners the outlier rule dropped
    sigma_px: float  # the corner 1-sigma of the final solve [px]

    @property
    def rms_px(self) -> float:
        """RMS per coordinate of the kept corners' residuals."""
        e = self.residual_px[self.kept]
        return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")

    @property
    def n_rejected(self) -> int:
        return int(np.sum(~self.kept))


@dataclass(frozen=True, eq=False)
class ImuResiduals:
    """The IMU samples inside the refined trajectory's span."""

    t_s: np.ndarray  # (N,) IMU clock [s]
    gyro_rad_s: np.ndarray  # (N, 3) measured minus predicted angular rate [rad/s], IMU axes
    accel_m_s2: np.ndarray  # (N, 3) measured minus predicted specific force [m/s²], IMU axes
    gyro_sigma_rad_s: float  # per-sample 1-sigma the final solve weighted them with
    accel_sigma_m_s2: float
    walk: WalkCovarianceJob | None = None  # how a random walk shows in these residuals (.result())


@dataclass(frozen=True, eq=False)
class RefineResiduals:
    corners: dict  # camera -> CornerResiduals
    imu: ImuResiduals


def refine_residuals(prob, f: np.ndarray, walk: WalkCovarianceJob | None = None) -> RefineResiduals:
    """The residuals of the whitened vector ``f`` of ``prob`` (a ``RefineProblem`` at its final
    weights) in measurement units; ``walk`` (``batch.walk_absorption``) kept beside them."""
    corners = {}
    for s in prob.sets:
        r = f[s.row0 : s.row0 + s.n_rows].reshape(-1, 2)
        kept = s.corner_keep > 0
        corners[s.camera] = CornerResiduals(
            s.camera, np.asarray(s.t_cam, float), np.asarray(s.uv, float), -r * s.sigma_px, kept, float(s.sigma_px)
        )
    r_imu = f[prob.n_cam : prob.n_cam + prob.n_imu].reshape(-1, 6)
    imu = ImuResiduals(
        np.asarray(prob.t_imu, float),
        r_imu[:, :3] * prob.sigma_g,
        r_imu[:, 3:] * prob.sigma_a,
        float(prob.sigma_g),
        float(prob.sigma_a),
        walk,
    )
    return RefineResiduals(corners, imu)
