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

import copy
from dataclasses import dataclass

import numpy as np

from graycal.data.recording import Recording
from graycal.estimate.batch.bspline import segment_polynomials
from graycal.estimate.batch.corner_kernels import (
    BROWN_MODELS,
    HAVE_NUMBA,
    corner_geometry,
    corner_local,
    fill_calibration_columns,
    project_brown,
)
from graycal.estimate.filter.calib_filter import FilterResult
from graycal.geometry import so3
from graycal.models.camera import camera_model_class
from graycal.models.rolling_shutter import row_time_s

CORNER_CHUNK = 16384  # corners per piece of the Jacobian (local_jacobian) and of a numpy projection (project)


def _row_times(t_cam: np.ndarray, uv: np.ndarray, c: dict) -> np.ndarray:
    """``row_time_s`` of each corner under the calibration view ``c``."""
    return row_time_s(t_cam, uv[:, 1], float(c["timeshift_cam_imu_s"][0]), float(c["line_delay_s"][0]))


@dataclass(frozen=True, eq=False)
class CameraCorners:
    """The corners of ``camera`` in the frames a filter run used: pixels, target points, frame
    and tag of each, its frame's stamp and the camera model."""

    camera: str
    uv: np.ndarray  # (N, 2) px
    p_W: np.ndarray  # (N, 3) m
    corner_frame: np.ndarray  # (N,) index into the filter run's frames
    corner_tag: np.ndarray  # (N,) tag of each corner (the corner-bias diagnostic); -1: no tags
    t_cam: np.ndarray  # (N,) its frame's stamp [s]
    camera_model: str

    @classmethod
    def of(cls, rec: Recording, camera: str, filt: FilterResult) -> CameraCorners:
        h = filt.history
        cam = rec.cameras[camera]
        obs = cam.corners
        rows = [np.arange(obs.offsets[f], obs.offsets[f + 1]) for f in h.frame_index]
        sel = np.concatenate(rows)
        corner_frame = np.concatenate([np.full(r.size, i) for i, r in enumerate(rows)])
        per_tag = getattr(rec.target, "corners_per_tag", 0)
        return cls(
            camera=camera,
            uv=obs.uv_px[sel],
            p_W=obs.p_W_m[sel],
            corner_frame=corner_frame,
            corner_tag=obs.corner_id[sel] // per_tag if per_tag else np.full(sel.size, -1),
            t_cam=cam.t_s[h.frame_index][corner_frame],
            camera_model=filt.calibration.cameras[camera].camera_model,
        )

    def row_times(self, c: dict) -> np.ndarray:
        """Each corner's exposure time under the calibration view ``c``."""
        return _row_times(self.t_cam, self.uv, c)


class CornerSet:
    """One camera's corners (:class:`CameraCorners`) as rows of a refinement problem, complete at
    construction: ``row0``, the first row of this set in the problem's residual vector;
    ``cols``, the sorted calibration columns (of the problem's border) of the blocks it reads,
    and ``slices`` their positions within ``cols`` by block name; the problem's trajectory
    ``spline`` and its reference attitude ``R_0``. ``corner_keep`` is the one thing the
    refinement changes afterwards (0 drops an outlying corner)."""

    def __init__(
        self,
        corners: CameraCorners,
        sigma_px: float,
        row0: int,
        cols: np.ndarray,
        slices: dict[str, slice],
        spline,
        R_0: np.ndarray,
    ):
        self.corners = corners
        self.camera = corners.camera
        self.uv, self.p_W, self.t_cam = corners.uv, corners.p_W, corners.t_cam
        self.corner_frame, self.corner_tag = corners.corner_frame, corners.corner_tag
        self.cam_cls = camera_model_class(corners.camera_model)
        self.sigma_px = float(sigma_px)
        self.corner_keep = np.ones(self.uv.shape[0])
        self.n_rows = 2 * self.uv.shape[0]
        self.row0 = int(row0)
        self.cols = cols
        self.slices = slices
        self.spline = spline
        self.R_0 = R_0

    def row_times(self, c: dict) -> np.ndarray:
        return _row_times(self.t_cam, self.uv, c)  # this set's own arrays (a chunk's in _chunks)

    def geometry(self, c_r, c_p, c: dict, local: bool = False):
        """Each corner in the camera frame at its row's time, ``p_C = R_C_I R(t_j)ᵀ (p_W - p(t_j))
        + t_C_I`` (N, 3); with ``local`` also ``{p_I, R, Jr = J_r(r), dpdt = dp_I/dt}`` and the
        spline weights ``(i, w)`` at ``t_j`` (``corner_kernels``: the compiled loop, or this
        numpy twin)."""
        t = self.row_times(c)
        sp, R_C_I, t_C_I = self.spline, np.asarray(c["R_C_I"], float), np.asarray(c["t_C_I"], float)
        if HAVE_NUMBA:
            N, k1 = t.size, sp.degree + 1
            n_loc = N if local else 0
            p_C, i, w = np.empty((N, 3)), np.empty(n_loc, np.int64), np.empty((n_loc, k1))
            p_I, R, Jr, dpdt = (
                np.empty((n_loc, 3)),
                np.empty((n_loc, 3, 3)),
                np.empty((n_loc, 3, 3)),
                np.empty((n_loc, 3)),
            )
            corner_geometry(
                t, sp.t0_s, sp.h_s, sp.n_segments, segment_polynomials(sp.degree),
                np.ascontiguousarray(c_r, float), np.ascontiguousarray(c_p, float), np.ascontiguousarray(self.R_0, float),
                self.p_W, np.ascontiguousarray(R_C_I), t_C_I, local, p_C, i, w, p_I, R, Jr, dpdt,
            )  # fmt: skip
            return (p_C, {"p_I": p_I, "R": R, "Jr": Jr, "dpdt": dpdt}, (i, w)) if local else p_C
        i, w = sp.weights(t)
        r, p = sp.evaluate(c_r, i, w), sp.evaluate(c_p, i, w)
        R = self.R_0 @ so3.exp(r)
        p_I = np.einsum("nji,nj->ni", R, self.p_W - p)
        p_C = p_I @ R_C_I.T + t_C_I
        if not local:
            return p_C
        Jr = so3.right_jacobian(r)
        i1, w1 = sp.weights(t, 1)
        omega = np.einsum("nij,nj->ni", Jr, sp.evaluate(c_r, i1, w1))
        dpdt = -np.cross(omega, p_I) - np.einsum("nji,nj->ni", R, sp.evaluate(c_p, i1, w1))
        return p_C, {"p_I": p_I, "R": R, "Jr": Jr, "dpdt": dpdt}, (i, w)

    def project(self, p_C: np.ndarray, c: dict, local: bool = False, keep: np.ndarray | None = None):
        """Whitened residuals (2 N,) of the points ``p_C``; with ``local`` also the projection's
        whitened Jacobians w.r.t. ``p_C`` (N, 2, 3) and the model parameters (N, 2, P).
        ``keep``: the 0/1 weight of each corner (default ``corner_keep``)."""
        params = np.concatenate([c["focal"], c["principal_point"], c["distortion"]])
        if HAVE_NUMBA and self.cam_cls.name in BROWN_MODELS:  # the model's formulas, compiled
            N, P = p_C.shape[0], params.size
            out = (np.empty((N, 2)), None, np.empty((N if local else 0, 2, 3)), np.empty((N if local else 0, 2, P)))
            project_brown(
                params, len(self.cam_cls.intrinsic_names) - 2, np.ascontiguousarray(p_C), local, out[0], out[2], out[3]
            )
        else:
            out = self._project_in_chunks(params, p_C, local)
        w = (self.corner_keep if keep is None else keep) / self.sigma_px
        res = ((out[0] - self.uv) * w[:, None]).reshape(-1)
        if not local:
            return res
        J_p, J_par = out[2], out[3]
        J_p *= w[:, None, None]  # fresh arrays of the model's: whitened in place, not copied
        J_par *= w[:, None, None]
        return res, J_p, J_par

    def _project_in_chunks(self, params: np.ndarray, p_C: np.ndarray, local: bool):
        """The model's numpy projection ``(uv, None, J_p, J_par)`` of ``p_C (N, 3)``,
        :data:`CORNER_CHUNK` corners at a time into whole-length outputs: the model's
        temporaries (a dozen arrays of N x 3 for the equidistant model) stay a few MB instead of
        growing with the recording."""
        N, P = p_C.shape[0], params.size
        uv, J_p, J_par = np.empty((N, 2)), np.empty((N if local else 0, 2, 3)), np.empty((N if local else 0, 2, P))
        for a in range(0, N, CORNER_CHUNK):
            b = min(N, a + CORNER_CHUNK)
            out = self.cam_cls.project_params(params, p_C[a:b], jacobians=local, validity=False)
            uv[a:b] = out[0]
            if local:
                J_p[a:b], J_par[a:b] = out[2], out[3]
        return uv, None, J_p, J_par

    def residuals(self, c_r, c_p, c: dict, local: bool = False, keep: np.ndarray | None = None):
        """Whitened residuals (2 N,); with ``local`` also their derivatives ``V = [∂res/∂r, ∂res/∂p]``
        (N, 2, 6) at each corner's time, that time's spline weights and the pieces the
        calibration columns reuse (``p_I``, the projection's Jacobians ``J_p``, ``J_par``,
        ``JRxp``: the rows of ``JR = J_p R_C_I`` crossed with ``p_I``, ``d_t = ∂res/∂t``).
        ``∂res/∂r = J_p R_C_I [p_I]× J_r(r)``, ``∂res/∂p = -J_p R_C_I R(t_j)ᵀ``,
        ``∂res/∂t = J_p R_C_I dp_I/dt`` (``corner_kernels``). ``keep``: as in :meth:`project`."""
        if not local:
            return self.project(self.geometry(c_r, c_p, c), c, keep=keep)
        p_C, g, iw = self.geometry(c_r, c_p, c, local=True)
        res, J_p, J_par = self.project(p_C, c, local=True, keep=keep)
        R_C_I, N = np.asarray(c["R_C_I"], float), p_C.shape[0]
        if HAVE_NUMBA:
            V, JR, JRxp, d_t = np.empty((N, 2, 6)), np.empty((N, 2, 3)), np.empty((N, 2, 3)), np.empty((N, 2))
            corner_local(J_p, np.ascontiguousarray(R_C_I), g["p_I"], g["R"], g["Jr"], g["dpdt"], V, JR, JRxp, d_t)
        else:
            JR = J_p @ R_C_I
            JRxp = np.cross(JR, g["p_I"][:, None, :])  # row a of JR [p]x is JR_a x p
            V = np.concatenate([JRxp @ g["Jr"], -JR @ np.swapaxes(g["R"], 1, 2)], axis=2)
            d_t = np.einsum("nij,nj->ni", JR, g["dpdt"])
        return res, V, iw, {"p_I": g["p_I"], "J_p": J_p, "J_par": J_par, "JRxp": JRxp, "d_t": d_t}

    def _chunks(self):
        """``(rows, part)`` over consecutive ranges of :data:`CORNER_CHUNK` corners: ``part`` is
        this set restricted to them (a shallow copy with views of its per-corner arrays, no
        copies). A per-corner array added to the set must be added to the names below."""
        N = self.uv.shape[0]
        for a in range(0, N, CORNER_CHUNK):
            rows = slice(a, min(N, a + CORNER_CHUNK))
            part = copy.copy(self)
            for name in ("uv", "p_W", "t_cam", "corner_keep", "corner_frame", "corner_tag"):
                setattr(part, name, getattr(self, name)[rows])
            part.n_rows = 2 * (rows.stop - rows.start)
            yield rows, part

    def local_jacobian(
        self, c_r, c_p, c: dict, tmap: dict, masked: bool = False, slices: dict | None = None, width: int | None = None
    ):
        """Every corner's ``V`` (N, 2, 6), spline weights ``(i, w)`` and calibration columns
        (N, 2, |cols|) (:meth:`residuals`, :meth:`calibration_columns`; ``slices``, ``width``
        as there), dropped corners' rows as they would be if kept unless ``masked``. Evaluated
        :data:`CORNER_CHUNK` corners at a time into the whole-length arrays, so the
        temporaries (the rotations, the projection's Jacobians, about 100 doubles per corner)
        stay a few MB instead of 100 on a long recording."""
        N, k1 = self.uv.shape[0], self.spline.degree + 1
        width = self.cols.size if width is None else width
        V, i, w, Jc = np.empty((N, 2, 6)), np.empty(N, np.int64), np.empty((N, k1)), np.empty((N, 2, width))
        for rows, part in self._chunks():
            keep = part.corner_keep if masked else np.ones_like(part.corner_keep)
            _, V[rows], (i[rows], w[rows]), at = part.residuals(c_r, c_p, c, local=True, keep=keep)
            Jc[rows] = part.calibration_columns(c, tmap, at, slices, width)
        return V, (i, w), Jc

    def chi2(self, c_r, c_p, c: dict) -> np.ndarray:
        """``|uv_model - uv|² / σ_px²`` of every corner, dropped ones included (N,)."""
        r = self.residuals(c_r, c_p, c, keep=np.ones_like(self.corner_keep)).reshape(-1, 2)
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
        self, c: dict, tmap: dict, at: dict, slices: dict | None = None, width: int | None = None
    ) -> np.ndarray:
        """``∂res/∂dz_cal`` on this camera's columns ``cols`` (N, 2, |cols|), analytic. With
        ``p_C = R_C_I p_I + t_C_I``: ``∂/∂δR_C_I = J_p (-R_C_I [p_I]×)`` (times the block's tangent
        map ``tmap``), ``∂/∂t_C_I = J_p``, the intrinsics' columns are the model's ``J_params``; the
        row time ``t_j = t_cam + Δt + v ℓ`` moves ``p_I`` by ``dp_I/dt = -ω × p_I - R(t_j)ᵀ ṗ(t_j)``
        (``ω = J_r(r) ṙ``), so ``∂/∂Δt = J_p R_C_I dp_I/dt`` and ``∂/∂ℓ = v ∂/∂Δt``. All whitened
        like the residuals. ``slices``, ``width``: other columns than this set's own (the
        refinement's test of fixed blocks asks for theirs)."""
        S, J_p, J_par = slices or self.slices, at["J_p"], at["J_par"]
        width = self.cols.size if width is None else width
        k = c["focal"].size
        if HAVE_NUMBA:
            out = np.empty((J_p.shape[0], 2, width))
            par_cols = np.full(J_par.shape[2], -1, dtype=np.int64)
            for name, cols in (
                ("focal", slice(0, k)),
                ("principal_point", slice(k, k + 2)),
                ("distortion", slice(k + 2, None)),
            ):
                if name in S:
                    par_cols[cols] = np.arange(width)[S[name]]
            start = {
                n: (S[n].start if n in S else -1) for n in ("R_C_I", "t_C_I", "timeshift_cam_imu_s", "line_delay_s")
            }
            tmap_R = np.ascontiguousarray(tmap["R_C_I"]) if "R_C_I" in S else np.zeros((3, 3))
            fill_calibration_columns(
                out, at["JRxp"], tmap_R, start["R_C_I"], J_p, start["t_C_I"], J_par, par_cols,
                at["d_t"], start["timeshift_cam_imu_s"], self.uv[:, 1].copy(), start["line_delay_s"],
            )  # fmt: skip
            return out
        out = np.zeros((J_p.shape[0], 2, width))
        if "R_C_I" in S:  # J_p R_C_I [p_I]x, row by row: (J_p R_C_I)_a x p_I
            out[:, :, S["R_C_I"]] = -at["JRxp"] @ tmap["R_C_I"]
        if "t_C_I" in S:
            out[:, :, S["t_C_I"]] = J_p
        for name, cols in (
            ("focal", slice(0, k)),
            ("principal_point", slice(k, k + 2)),
            ("distortion", slice(k + 2, None)),
        ):
            if name in S:
                out[:, :, S[name]] = J_par[:, :, cols]
        if "timeshift_cam_imu_s" in S:
            out[:, :, S["timeshift_cam_imu_s"]] = at["d_t"][:, :, None]
        if "line_delay_s" in S:
            out[:, :, S["line_delay_s"]] = (at["d_t"] * self.uv[:, 1:2])[:, :, None]
        return out
