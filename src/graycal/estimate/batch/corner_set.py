"""One camera's corners in the batch refinement: the data, the whitened residuals and their
Jacobians (motion and calibration columns).

Corner ``j`` of frame ``k`` is exposed at ``t_j = t_cam + Δt + v_j ℓ`` (``row_time_s``) and
predicted as ``π(R_C_I R(t_j)ᵀ (p_W - p(t_j)) + t_C_I)``, with ``R(t) = R_0 Exp(r(t))`` and
``p(t)`` the IMU trajectory splines of the problem. Every camera of a rig has its own set; the
trajectory and the IMU are shared, so a set reads its calibration blocks from a *view*
``c`` with the table's plain names (``R_C_I``, ``focal``, ...) that the problem builds from
the joint values (``problem.RefineProblem.camera_view``).
"""

from __future__ import annotations

import numpy as np

from graycal.data.recording import Recording
from graycal.estimate.filter.calib_filter import FilterResult
from graycal.geometry import so3
from graycal.models.camera import camera_model_class
from graycal.models.rolling_shutter import row_time_s


class CornerSet:
    """The corners of ``camera`` in the frames the filter run ``filt`` used.

    ``row0``: the first row of this set in the problem's residual vector; ``cols``: the sorted
    calibration columns (of the problem's border) of the blocks it reads, and ``slices(name)``
    their positions within ``cols`` - both set by the problem once its layout exists."""

    def __init__(self, rec: Recording, camera: str, filt: FilterResult, sigma_px: float):
        h = filt.history
        cam = rec.cameras[camera]
        obs = cam.corners
        rows = [np.arange(obs.offsets[f], obs.offsets[f + 1]) for f in h.frame_index]
        sel = np.concatenate(rows)
        self.camera = camera
        self.uv = obs.uv_px[sel]
        self.p_W = obs.p_W_m[sel]
        self.corner_frame = np.concatenate([np.full(r.size, i) for i, r in enumerate(rows)])
        self.t_cam = cam.t_s[h.frame_index][self.corner_frame]
        self.cam_cls = camera_model_class(filt.calibration.cameras[camera].camera_model)
        self.sigma_px = float(sigma_px)
        self.corner_keep = np.ones(self.uv.shape[0])  # 0 drops an outlying corner (refine: outlier rejection)
        self.n_rows = 2 * self.uv.shape[0]
        self.row0 = 0
        self.cols = np.zeros(0, dtype=int)
        self.slices: dict[str, slice] = {}
        self.spline = None
        self.R_0 = np.eye(3)

    def row_times(self, c: dict) -> np.ndarray:
        return row_time_s(self.t_cam, self.uv[:, 1], float(c["timeshift_cam_imu_s"][0]), float(c["line_delay_s"][0]))

    def points_in_imu(self, c_r, c_p, c: dict):
        """Each corner in the IMU frame at its row's time: ``p_I = R(t_j)ᵀ (p_W - p(t_j))``, with
        ``r(t_j)``, ``R(t_j)`` and the spline weights at ``t_j``."""
        i, w = self.spline.weights(self.row_times(c))
        r, p = self.spline.evaluate(c_r, i, w), self.spline.evaluate(c_p, i, w)
        R = self.R_0 @ so3.exp(r)
        return np.einsum("nji,nj->ni", R, self.p_W - p), r, R, (i, w)

    def project(self, p_I: np.ndarray, c: dict, local: bool = False):
        """Whitened residuals (2 N,) of the points ``p_I``; with ``local`` also the projection's
        whitened Jacobians w.r.t. ``p_C`` (N, 2, 3) and the model parameters (N, 2, P)."""
        p_C = p_I @ c["R_C_I"].T + c["t_C_I"]
        params = np.concatenate([c["focal"], c["principal_point"], c["distortion"]])
        out = self.cam_cls.project_params(params, p_C, jacobians=local, validity=False)
        w = self.corner_keep / self.sigma_px
        res = ((out[0] - self.uv) * w[:, None]).reshape(-1)
        return (res, out[2] * w[:, None, None], out[3] * w[:, None, None]) if local else res

    def residuals(self, c_r, c_p, c: dict, local: bool = False):
        """Whitened residuals (2 N,); with ``local`` also their derivatives w.r.t. ``r`` and ``p``
        at each corner's time, that time's spline weights and the pieces the calibration
        columns reuse (``p_I``, ``r``, ``R``, ``J_r(r)``, the projection's Jacobians).
        ``∂res/∂r = J_p R_C_I [p_I]× J_r(r)``, ``∂res/∂p = -J_p R_C_I R(t_j)ᵀ``."""
        p_I, r, R, iw = self.points_in_imu(c_r, c_p, c)
        if not local:
            return self.project(p_I, c)
        res, J_p, J_par = self.project(p_I, c, local=True)
        JR = J_p @ c["R_C_I"]
        Jr = so3.right_jacobian(r)
        d_r = np.cross(JR, p_I[:, None, :]) @ Jr  # JR [p_I]x J_r(r): row a of JR [p]x is JR_a x p
        d_p = -JR @ np.swapaxes(R, 1, 2)
        return res, d_r, d_p, iw, {"p_I": p_I, "r": r, "R": R, "Jr": Jr, "J_p": J_p, "JR": JR, "J_par": J_par}

    def chi2(self, c_r, c_p, c: dict) -> np.ndarray:
        """``|uv_model - uv|² / σ_px²`` of every corner, dropped ones included (N,)."""
        keep, self.corner_keep = self.corner_keep, np.ones_like(self.corner_keep)
        try:
            r = self.residuals(c_r, c_p, c).reshape(-1, 2)
        finally:
            self.corner_keep = keep
        return np.sum(r * r, axis=1)

    def frame_whiteness(self, f_cam: np.ndarray) -> tuple[float, int]:
        """``W = mean_f n_f |m_f|² / 2`` over frames with at least 4 kept corners, ``m_f`` the mean
        whitened residual of frame ``f``: about 1 when the corners' errors are independent, large
        when each frame carries an offset the model does not explain. Returns ``(W, frames)``."""
        r = f_cam.reshape(-1, 2)
        keep = self.corner_keep > 0
        if not np.any(keep):
            return float("nan"), 0
        n = np.bincount(self.corner_frame[keep], minlength=self.corner_frame.max() + 1).astype(float)
        s = np.stack([np.bincount(self.corner_frame[keep], r[keep, a], minlength=n.size) for a in range(2)], 1)
        use = n >= 4
        if not np.any(use):
            return float("nan"), 0
        m = s[use] / n[use, None]
        return float(np.mean(n[use] * np.sum(m * m, axis=1)) / 2.0), int(np.sum(use))

    def calibration_columns(
        self, c_r, c_p, c: dict, tmap: dict, at: dict, slices: dict | None = None, width: int | None = None
    ) -> np.ndarray:
        """``∂res/∂dz_cal`` on this camera's columns ``cols`` (N, 2, |cols|), analytic. With
        ``p_C = R_C_I p_I + t_C_I``: ``∂/∂δR_C_I = J_p (-R_C_I [p_I]×)`` (times the block's tangent
        map ``tmap``), ``∂/∂t_C_I = J_p``, the intrinsics' columns are the model's ``J_params``; the
        row time ``t_j = t_cam + Δt + v ℓ`` moves ``p_I`` by ``dp_I/dt = -ω × p_I - R(t_j)ᵀ ṗ(t_j)``
        (``ω = J_r(r) ṙ``), so ``∂/∂Δt = J_p R_C_I dp_I/dt`` and ``∂/∂ℓ = v ∂/∂Δt``. All whitened
        like the residuals. ``slices``, ``width``: other columns than this set's own (the
        refinement's test of fixed blocks asks for theirs)."""
        S, p_I, J_p, J_par = slices or self.slices, at["p_I"], at["J_p"], at["J_par"]
        out = np.zeros((p_I.shape[0], 2, self.cols.size if width is None else width))
        JR = at["JR"]  # ∂res/∂p_I
        if "R_C_I" in S:  # J_p R_C_I [p_I]x, row by row: (J_p R_C_I)_a x p_I
            out[:, :, S["R_C_I"]] = -np.cross(JR, p_I[:, None, :]) @ tmap["R_C_I"]
        if "t_C_I" in S:
            out[:, :, S["t_C_I"]] = J_p
        k = c["focal"].size
        for name, cols in (
            ("focal", slice(0, k)),
            ("principal_point", slice(k, k + 2)),
            ("distortion", slice(k + 2, None)),
        ):
            if name in S:
                out[:, :, S[name]] = J_par[:, :, cols]
        if "timeshift_cam_imu_s" in S or "line_delay_s" in S:
            i, w1 = self.spline.weights(self.row_times(c), 1)
            omega = np.einsum("nij,nj->ni", at["Jr"], self.spline.evaluate(c_r, i, w1))
            dp_dt = -np.cross(omega, p_I) - np.einsum("nji,nj->ni", at["R"], self.spline.evaluate(c_p, i, w1))
            d_t = np.einsum("nij,nj->ni", JR, dp_dt)
            if "timeshift_cam_imu_s" in S:
                out[:, :, S["timeshift_cam_imu_s"]] = d_t[:, :, None]
            if "line_delay_s" in S:
                out[:, :, S["line_delay_s"]] = (d_t * self.uv[:, 1:2])[:, :, None]
        return out
