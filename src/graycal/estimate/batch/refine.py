"""Batch refinement: all calibration parameters re-estimated over the whole recording.

**Why a continuous-time trajectory, with the IMU samples as measurements.** The first version
of this stage preintegrated the raw samples between camera frames with the intrinsics
inside (``Δv = Σ ΔR A_a (y_a - b_a) δt``) and compared the result with per-frame velocities.
That puts the accelerometer's noise into the regressor that the scale multiplies, an
errors-in-variables setting whose joint maximum is biased (on the reference scenario:
accelerometer scales +0.0115 / +0.0104, about 3 σ, also when started at the truth). The
filter avoids it by modelling the motion and measuring it with both sensors; this stage does
the same in batch, like Kalibr: the motion is a spline and every IMU sample a measurement of it.

**Variables**: control points of two uniform B-splines of degree 5 (``bspline``, knot spacing
``1 / knots_per_second``), the IMU position ``p(t)`` in W and the rotation vector ``r(t)`` of
``R_W_I(t) = R_0 Exp(r(t))`` (``R_0``: the filter's attitude mid-recording; ``r`` unwrapped, so
it only has to stay away from |r| = 2π), and the calibration blocks the filter estimated
(same names, same ⊞). Started from a fit to the filter's per-frame motion and its calibration.

**Residuals** (each whitened; noise from the identified densities, ``σ_g = n_g √rate``,
``σ_a = n_a √rate``):

- every IMU sample ``y_g, y_a`` at ``t`` (IMU clock), with ``ω = J_r(r) ṙ`` and
  ``f = R(t)ᵀ (p̈(t) - g_W)``, ``g_W = |g| R_g e_z`` - the filter's measurement model:

      r_g = (y_g - S_g M_g ω - b_g) / σ_g,      r_a = (y_a - S_a M_a f - b_a) / σ_a

- corner j of frame k, exposed at ``t_j = t_cam + dt + v_j ℓ``:
  ``r = (π(R_C_I R(t_j)ᵀ (p_W - p(t_j)) + t_C_I) - uv_j) / σ_px``;
- the starting guess's prior on the calibration, ``(x ⊟ x_prior) / σ_prior`` (the same prior
  the filter started from; together the stage maximises the same posterior as the filter).

Biases are constant over the recording (random walks are not modelled here).

**Jacobian**: analytic for the spline control points through the local quantities, with
``∂f/∂r = [f]× J_r(r)``, ``∂f/∂p̈ = Rᵀ``, ``∂ω/∂ṙ = J_r(r)`` (``∂ω/∂r`` by central differences) and
``∂p_I/∂r = [p_I]× J_r(r)``, ``∂p_I/∂p = -Rᵀ`` for ``p_I = Rᵀ (p_W - p)``, each times the spline
weights; the calibration columns analytic too (``camera_calibration_columns``,
``imu_calibration_columns``; the prior's by forward differences). Variables are ordered
control point by control point, so the motion block of ``Jᵀ J`` is banded and the calibration
columns form a dense border; ``Jᵀ J`` and ``Jᵀ f`` are assembled directly in that form from the
Jacobian's row blocks (``normal_equations``) and solved by Levenberg-Marquardt with a banded
Cholesky and a Schur complement per step (``sparse_lm``), optionally with a robust loss for
outlying corners. The calibration covariance is the inverse of that Schur complement at
the solution - the calibration block of ``(Jᵀ J)⁻¹``, the Gauss-Newton information of the
whitened problem.

**Knots**: ``knots_per_second`` (default :func:`knots_for_rate`: half the IMU rate, at most 100).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from graycal._numba import njit
from graycal.data.recording import Recording
from graycal.errors import EstimationError, InputError, InsufficientDataError
from graycal.estimate.batch.bspline import UniformBSpline
from graycal.estimate.batch.normal_equations import (
    BlockJacobian,
    NormalSystem,
    RowBlocks,
    SplineRowBlocks,
    hutchinson_traces,
)
from graycal.estimate.batch.sparse_lm import BandedBorderFactor, levenberg_marquardt
from graycal.estimate.batch.variance_components import group_variances
from graycal.estimate.filter.calib_filter import FilterOptions, FilterResult, MotionPrior, run_calibration_filter
from graycal.estimate.state.calibration_blocks import (
    CALIBRATION_BLOCKS,
    CAMERA_BLOCKS,
    TIME_BLOCKS,
    TRIAD_PARTS,
    PriorSigmas,
    calibration_from_state,
)
from graycal.estimate.state.layout import StateLayout
from graycal.geometry import so3
from graycal.models.camera import camera_model_class
from graycal.models.imu import discretise_density, imu_measurement, specific_force, triad_matrix
from graycal.models.params import Calibration, CameraCalibration, NoiseParams
from graycal.models.rolling_shutter import row_time_s

VCE_GROUPS = ("corners", "gyro", "accel")  # the refinement's noise groups (variance components)
_SPLINE_MARGIN_S = 0.1  # spline domain beyond the first / last corner time


@dataclass(frozen=True)
class RefineOptions:
    loss: str = "linear"  # or "huber", "soft_l1", "cauchy" (robust to outlier corners)
    f_scale: float = 3.0  # robust loss scale, in sigmas
    max_iterations: int = 20  # Levenberg-Marquardt iterations (each one Jacobian and one sparse factorisation)
    ftol: float = 1e-6  # relative cost decrease that ends the iterations
    knots_per_second: float | None = (
        None  # trajectory spline knots; None: half the IMU rate, at most 100 (knots_for_rate)
    )
    variance_components: tuple[str, ...] = (
        VCE_GROUPS  # groups whose noise is re-estimated from the fit's residuals (VCE); () for none
    )
    outlier_chi2: float = (
        18.42  # a corner with |residual|²/σ_px² above this is dropped (2-dof chi-square, p = 1e-4); 0 keeps all
    )
    max_reweightings: int = 8  # VCE / outlier-rejection passes, each a warm-started solve
    reweight_tol: float = 0.02  # the passes end when every group's chi2 is within this of 1 and the kept corners settle
    reweight_iterations: int = 2  # Levenberg-Marquardt steps per pass while the weights still move
    max_weight_step: float = (
        3.0  # a pass changes a group's sigma by at most this factor (the trajectory must follow first)
    )


@dataclass(frozen=True, eq=False)
class RefineResult:
    calibration: Calibration
    cost: float
    n_residuals: int
    n_variables: int
    iterations: int  # Levenberg-Marquardt iterations (Jacobian evaluations)
    message: str
    reprojection_rms_px: float
    knots_per_second: float
    gyro_chi2_per_axis: float  # mean r_g² (1 for a consistent fit, less by the share the spline absorbs)
    accel_chi2_per_axis: float  # mean r_a²
    runtime_s: float
    noise: NoiseParams | None = None  # the weights of the final solve (VCE's when it ran)
    noise_std: dict | None = None  # 1-sigma of the VCE densities (empty without VCE)
    groups: dict | None = None  # name -> GroupVariance at the final solve (chi2 = Σ f² / redundancy)
    reweightings: int = 0  # VCE / outlier passes after the first solve
    corners_rejected: int = 0
    n_corners: int = 0
    frame_whiteness: float = float("nan")  # _Problem.frame_whiteness at the solution
    motion: MotionPrior | None = None  # the motion densities the refined trajectory implies (_Problem.motion_densities)

    @property
    def imu_chi2_per_sample(self) -> float:
        """Mean of ``r_g² + r_a²`` per sample / 6."""
        return 0.5 * (self.gyro_chi2_per_axis + self.accel_chi2_per_axis)


def knots_for_rate(imu_rate_hz: float) -> float:
    """Default knot density: half the IMU rate, at most 100 per second. A degree-5 spline with
    knot spacing ``h`` follows motion up to roughly ``1 / (6 h)`` Hz; at 20 knots/s hand-held
    recordings (EuRoC's) leave IMU residuals 50x their noise, at 100 knots/s they match it,
    and a smooth simulated motion gives the same estimates at 20 and 50 (docs/method.md).
    More than half the IMU rate leaves the spline undetermined between samples."""
    return float(min(round(0.5 * imu_rate_hz, 3), 100.0))


@njit(cache=True)
def _add_motion_columns(Jm, d, w, off):  # pragma: no cover - compiled
    """``Jm[n, a, 6 j + off + e] += d[n, a, e] w[n, j]`` (a local derivative spread over the
    spline's control points), in place."""
    N, R, E = d.shape
    k1 = w.shape[1]
    for n in range(N):
        for a in range(R):
            for j in range(k1):
                wj = w[n, j]
                for e in range(E):
                    Jm[n, a, 6 * j + off + e] += d[n, a, e] * wj


class _Problem:
    """The whitened residual vector ``[corners, IMU samples, prior]`` over ``z = [c_r, c_p, δx_cal]``."""

    def __init__(
        self,
        rec: Recording,
        camera: str,
        filt: FilterResult,
        noise: NoiseParams,
        prior: tuple[dict, np.ndarray] | None,
        knots_per_second: float | None,
    ):
        h = filt.history
        if h.frame_index is None or h.frame_index.size < 10:
            raise EstimationError("refinement needs the filter's per-frame motion (at least 10 frames)")
        L = filt.layout
        self.cal_layout = StateLayout(tuple(b for b in L.blocks if b.name in CALIBRATION_BLOCKS), L.fixed)
        self.x_cal0 = np.concatenate([filt.x[L.storage_slice(b.name)] for b in self.cal_layout.blocks])
        self.nc = self.cal_layout.tangent_size
        self.cam_idx = self.cal_layout.tangent_indices(CAMERA_BLOCKS)
        self.time_idx = self.cal_layout.tangent_indices(TIME_BLOCKS)
        self.imu_idx = np.setdiff1d(np.arange(self.nc), self.cam_idx)
        # step of the calibration columns' forward differences: 1e-4 of the filter's 1-sigma
        P_cal = filt.P[np.ix_(L.tangent_indices(self.cal_layout.names()), L.tangent_indices(self.cal_layout.names()))]
        self.fd_step = np.maximum(1e-4 * np.sqrt(np.clip(np.diag(P_cal), 0.0, None)), 1e-12)
        self.prior = None
        if prior is not None:
            values, sigma = prior
            self.prior = (self.cal_layout.pack(values), np.asarray(sigma, dtype=float))
        cam = rec.cameras[camera]
        obs = cam.corners
        rows = [np.arange(obs.offsets[f], obs.offsets[f + 1]) for f in h.frame_index]
        sel = np.concatenate(rows)
        self.uv = obs.uv_px[sel]
        self.p_W = obs.p_W_m[sel]
        self.corner_frame = np.concatenate([np.full(r.size, i) for i, r in enumerate(rows)])
        self.t_cam = cam.t_s[h.frame_index][self.corner_frame]
        self.cam_cls = camera_model_class(filt.calibration.cameras[camera].camera_model)
        self.gravity_m_s2 = float(np.linalg.norm(filt.calibration.imu.gravity_in_target))
        self.sigma_px = noise.pixel_noise_std_px
        self.corner_keep = np.ones(self.uv.shape[0])  # 0 drops an outlying corner (refine: outlier rejection)
        c0 = self.cal_layout.unpack(self.x_cal0)
        t_rows = self._row_times(c0)
        imu = rec.imu
        t_a = max(float(t_rows.min()) - _SPLINE_MARGIN_S, float(imu.t_s[0]))
        t_b = min(float(t_rows.max()) + _SPLINE_MARGIN_S, float(imu.t_s[-1]))
        keep = (imu.t_s >= t_a) & (imu.t_s <= t_b)
        self.t_imu, self.y_g, self.y_a = imu.t_s[keep], imu.gyro_rad_s[keep], imu.accel_m_s2[keep]
        rate = float(1.0 / np.median(np.diff(imu.t_s)))
        self.rate = rate
        self.sigma_g = discretise_density(noise.gyro_noise_density, rate)
        self.sigma_a = discretise_density(noise.accel_noise_density, rate)
        if knots_per_second is None:
            knots_per_second = knots_for_rate(rate)
        if knots_per_second > 0.5 * rate * (1 + 1e-6):
            raise InputError(
                "knots_per_second",
                f"{knots_per_second:g} is more than half the IMU rate ({rate:.0f} Hz): "
                f"the trajectory spline would not be determined between samples; use at most {0.5 * rate:g}",
            )
        self.knots_per_second = float(knots_per_second)
        self.spline = UniformBSpline.covering(t_a, t_b, knots_per_second)
        self.n = self.spline.n_control
        self.imu_w = [self.spline.weights(self.t_imu, d) for d in (0, 1, 2)]
        self.c_r0, self.c_p0 = self._initial_spline(h)
        self.n_cam = 2 * self.uv.shape[0]
        self.n_imu = 6 * self.t_imu.size
        self.n_prior = self.nc if self.prior is not None else 0
        self.n_motion = 6 * self.n

    # ------------------------------------------------------------------ set-up
    def _row_times(self, c: dict) -> np.ndarray:
        return row_time_s(self.t_cam, self.uv[:, 1], float(c["timeshift_cam_imu_s"][0]), float(c["line_delay_s"][0]))

    def _initial_spline(self, h) -> tuple[np.ndarray, np.ndarray]:
        """Control points fitted to the filter's per-frame attitude, position and velocity."""
        mid = h.t_s.size // 2
        self.R_0 = h.R_W_I[mid]
        r = so3.log(np.swapaxes(self.R_0, -1, -2) @ h.R_W_I)
        for k in range(1, r.shape[0]):  # unwrap: the equivalent rotation vector nearest the previous one
            th = np.linalg.norm(r[k])
            if th > 1e-9:
                cands = r[k] + np.outer(2.0 * np.pi * np.array([-1.0, 0.0, 1.0]), r[k] / th)
                r[k] = cands[np.argmin(np.linalg.norm(cands - r[k - 1], axis=1))]
        c_r = self.spline.fit(h.t_s, r)
        c_p = self.spline.fit(h.t_s, h.p_W_I, rate_t=h.t_s, rates=h.v_W_I)
        return c_r, c_p

    # ------------------------------------------------------------------ parameterisation
    def split(self, z: np.ndarray):
        n = self.n
        dm = z[: 6 * n].reshape(n, 6)  # control point i: columns 6 i .. 6 i + 5 = (δr, δp), a banded motion block
        c_r = self.c_r0 + dm[:, :3]
        c_p = self.c_p0 + dm[:, 3:]
        vals = self.cal_layout.unpack(self.cal_layout.boxplus(self.x_cal0, z[6 * n :]))
        return c_r, c_p, vals

    def _gravity(self, c: dict) -> np.ndarray:
        return self.gravity_m_s2 * c["gravity_dir"][:, 2]

    # ------------------------------------------------------------------ residual blocks
    def imu_residuals(self, c_r, c_p, c: dict, local: bool = False):
        """``(r_g, r_a)`` per sample -> (6 N,); with ``local`` also their derivatives w.r.t.
        ``r, ṙ, p̈`` at each sample (three (N, 6, 3) arrays) and the sample quantities the
        calibration columns reuse (``R``, ``ω``, ``f``)."""
        (i0, w0), (i1, w1), (i2, w2) = self.imu_w
        sp = self.spline
        r, rd, pdd = sp.evaluate(c_r, i0, w0), sp.evaluate(c_r, i1, w1), sp.evaluate(c_p, i2, w2)
        Jr = so3.right_jacobian(r)
        omega = np.einsum("nij,nj->ni", Jr, rd)
        R = self.R_0 @ so3.exp(r)
        f = specific_force(R, pdd, self._gravity(c))
        gyro, accel = (tuple(c[f"{s}_{k}"] for k in TRIAD_PARTS) for s in ("gyro", "accel"))
        y = imu_measurement(omega, f, gyro, accel)
        res = np.concatenate([(self.y_g - y[:, :3]) / self.sigma_g, (self.y_a - y[:, 3:]) / self.sigma_a], axis=1)
        if not local:
            return res.reshape(-1)
        Tg = triad_matrix(c["gyro_scale"], c["gyro_misalignment"]) / self.sigma_g
        Ta = triad_matrix(c["accel_scale"], c["accel_misalignment"]) / self.sigma_a
        N = r.shape[0]
        d_r, d_rd, d_pdd = (np.zeros((N, 6, 3)) for _ in range(3))
        eps = 1e-6
        for a in range(3):  # ∂ω/∂r by central differences
            e = np.zeros(3)
            e[a] = eps
            dw = (
                np.einsum("nij,nj->ni", so3.right_jacobian(r + e), rd)
                - np.einsum("nij,nj->ni", so3.right_jacobian(r - e), rd)
            ) / (2 * eps)
            d_r[:, :3, a] = -dw @ Tg.T
        d_rd[:, :3, :] = -np.einsum("ij,njk->nik", Tg, Jr)
        d_r[:, 3:, :] = -np.einsum("ij,njk,nkl->nil", Ta, so3.hat(f), Jr)
        d_pdd[:, 3:, :] = -np.einsum("ij,nkj->nik", Ta, R)
        return res.reshape(-1), d_r, d_rd, d_pdd, {"R": R, "omega": omega, "f": f}

    def corner_points(self, c_r, c_p, c: dict):
        """Each corner in the IMU frame at its row's time: ``p_I = R(t_j)ᵀ (p_W - p(t_j))``, with
        ``r(t_j)``, ``R(t_j)`` and the spline weights at ``t_j``."""
        i, w = self.spline.weights(self._row_times(c))
        r, p = self.spline.evaluate(c_r, i, w), self.spline.evaluate(c_p, i, w)
        R = self.R_0 @ so3.exp(r)
        return np.einsum("nji,nj->ni", R, self.p_W - p), r, R, (i, w)

    def project(self, p_I: np.ndarray, c: dict, local: bool = False):
        """Whitened corner residuals (2 N,) of the points ``p_I``; with ``local`` also the
        projection's whitened Jacobians w.r.t. ``p_C`` (N, 2, 3) and the model parameters (N, 2, P)."""
        p_C = p_I @ c["R_C_I"].T + c["t_C_I"]
        params = np.concatenate([c["focal"], c["principal_point"], c["distortion"]])
        out = self.cam_cls.project_params(params, p_C, jacobians=local, validity=False)
        w = self.corner_keep / self.sigma_px
        res = ((out[0] - self.uv) * w[:, None]).reshape(-1)
        return (res, out[2] * w[:, None, None], out[3] * w[:, None, None]) if local else res

    def corner_chi2(self, z: np.ndarray) -> np.ndarray:
        """``|uv_model - uv|² / σ_px²`` of every corner, dropped ones included (N,)."""
        keep, self.corner_keep = self.corner_keep, np.ones_like(self.corner_keep)
        try:
            c_r, c_p, c = self.split(z)
            r = self.camera_residuals(c_r, c_p, c).reshape(-1, 2)
        finally:
            self.corner_keep = keep
        return np.sum(r * r, axis=1)

    def frame_whiteness(self, f_cam: np.ndarray) -> float:
        """``W = mean_f n_f |m_f|² / 2`` over frames with at least 4 kept corners, ``m_f`` the mean
        whitened residual of frame ``f``: about 1 when the corners' errors are independent, large
        when each frame carries an offset the model does not explain."""
        r = f_cam.reshape(-1, 2)
        keep = self.corner_keep > 0
        n = np.bincount(self.corner_frame[keep], minlength=self.corner_frame.max() + 1).astype(float)
        s = np.stack([np.bincount(self.corner_frame[keep], r[keep, a], minlength=n.size) for a in range(2)], 1)
        use = n >= 4
        if not np.any(use):
            return float("nan")
        m = s[use] / n[use, None]
        return float(np.mean(n[use] * np.sum(m * m, axis=1)) / 2.0)

    def motion_densities(self, z: np.ndarray) -> tuple[float, float]:
        """The motion prior's densities that this trajectory implies: under the filter's model the
        jerk is a Wiener process, ``j(t + Δ) - j(t) ~ N(0, q² Δ)`` per axis, so
        ``q² = mean |Δj|² / (3 Δ)`` over the spline's third derivative sampled at its knots
        (position in W; the rotation vector's for the angular chain, which is the body's for the
        small rotations about ``R_0`` that matter here)."""
        c_r, c_p, _ = self.split(z)
        t = self.spline.t0_s + self.spline.h_s * np.arange(self.spline.n_segments + 1)
        t = t[(t >= self.t_imu[0]) & (t <= self.t_imu[-1])]
        i, w = self.spline.weights(t, 3)
        dt = self.spline.h_s

        def q(c):
            j = self.spline.evaluate(c, i, w)
            return float(np.sqrt(np.mean(np.sum(np.diff(j, axis=0) ** 2, axis=1)) / (3.0 * dt)))

        return q(c_p), q(c_r)

    def group_rows(self) -> dict[str, np.ndarray]:
        """Row indices of the residual vector per noise group: the kept corners' rows, the gyro's and
        the accelerometer's."""
        kept = np.flatnonzero(self.corner_keep > 0)
        imu = self.n_cam + 6 * np.arange(self.t_imu.size)[:, None]
        return {
            "corners": (2 * kept[:, None] + np.arange(2)).ravel(),
            "gyro": (imu + np.arange(3)).ravel(),
            "accel": (imu + 3 + np.arange(3)).ravel(),
        }

    def camera_residuals(self, c_r, c_p, c: dict, local: bool = False):
        """Whitened corner residuals (2 N,); with ``local`` also their derivatives w.r.t.
        ``r`` and ``p`` at each corner's time, that time's spline weights and the pieces the
        calibration columns reuse (``p_I``, ``r``, ``R``, ``J_r(r)``, the projection's Jacobians)."""
        p_I, r, R, iw = self.corner_points(c_r, c_p, c)
        if not local:
            return self.project(p_I, c)
        res, J_p, J_par = self.project(p_I, c, local=True)
        JR = J_p @ c["R_C_I"]
        Jr = so3.right_jacobian(r)
        d_r = np.cross(JR, p_I[:, None, :]) @ Jr  # JR [p_I]x J_r(r): row a of JR [p]x is JR_a x p
        d_p = -JR @ np.swapaxes(R, 1, 2)
        return res, d_r, d_p, iw, {"p_I": p_I, "r": r, "R": R, "Jr": Jr, "J_p": J_p, "JR": JR, "J_par": J_par}

    def prior_residuals(self, x_cal: np.ndarray) -> np.ndarray:
        if self.prior is None:
            return np.zeros(0)
        x_prior, sigma = self.prior
        return self.cal_layout.boxminus(x_cal, x_prior) / sigma

    def residuals(self, z: np.ndarray) -> np.ndarray:
        c_r, c_p, c = self.split(z)
        x_cal = self.cal_layout.boxplus(self.x_cal0, z[6 * self.n :])
        return np.concatenate(
            [self.camera_residuals(c_r, c_p, c), self.imu_residuals(c_r, c_p, c), self.prior_residuals(x_cal)]
        )

    # ------------------------------------------------------------------ Jacobian
    def _tangent_map(self, dz: np.ndarray) -> dict[str, np.ndarray]:
        """``∂(x_cal0 ⊞ dz)/∂dz`` per manifold block as the right-perturbation Jacobian: the
        tangent step ``J_r(dz_b)`` (``rot``: 3x3, ``dir``: 3x2) that a change of ``dz_b`` makes
        at the current value; identity for vector blocks (not listed)."""
        out = {}
        for b in self.cal_layout.blocks:
            if b.kind == "vec":
                continue
            d = np.zeros(3)
            d[: b.tangent] = dz[self.cal_layout.tangent_slice(b.name)]
            out[b.name] = so3.right_jacobian(d)[:, : b.tangent]
        return out

    def _compact(self, idx: np.ndarray):
        """``name -> slice`` of a calibration block's columns within the sorted column subset
        ``idx`` (the camera's or the IMU's; a block's columns are contiguous in it)."""

        def S(name: str) -> slice:
            sl = self.cal_layout.tangent_slice(name)
            pos = int(np.searchsorted(idx, sl.start))
            return slice(pos, pos + sl.stop - sl.start)

        return S

    def camera_calibration_columns(self, c_r, c_p, c: dict, dz: np.ndarray, at: dict) -> np.ndarray:
        """``∂res_cam/∂dz_cal`` on the camera's columns ``cam_idx`` (N, 2, |cam_idx|), analytic. With ``p_C = R_C_I p_I + t_C_I``:
        ``∂/∂δR_C_I = J_p (-R_C_I [p_I]×)``, ``∂/∂t_C_I = J_p``, the intrinsics' columns are the
        model's ``J_params``; the row time ``t_j = t_cam + Δt + v ℓ`` moves ``p_I`` by
        ``dp_I/dt = -ω × p_I - R(t_j)ᵀ ṗ(t_j)`` (``ω = J_r(r) ṙ``), so ``∂/∂Δt = J_p R_C_I dp_I/dt``
        and ``∂/∂ℓ = v ∂/∂Δt``. All whitened like the residuals."""
        L, p_I, J_p, J_par = self.cal_layout, at["p_I"], at["J_p"], at["J_par"]
        out = np.zeros((p_I.shape[0], 2, self.cam_idx.size))
        S = self._compact(self.cam_idx)
        tmap = self._tangent_map(dz)
        JR = at["JR"]  # ∂res/∂p_I
        if "R_C_I" in L:  # J_p R_C_I [p_I]x, row by row: (J_p R_C_I)_a x p_I
            out[:, :, S("R_C_I")] = -np.cross(JR, p_I[:, None, :]) @ tmap["R_C_I"]
        if "t_C_I" in L:
            out[:, :, S("t_C_I")] = J_p
        k = c["focal"].size
        for name, cols in (
            ("focal", slice(0, k)),
            ("principal_point", slice(k, k + 2)),
            ("distortion", slice(k + 2, None)),
        ):
            if name in L:
                out[:, :, S(name)] = J_par[:, :, cols]
        if "timeshift_cam_imu_s" in L or "line_delay_s" in L:
            i, w1 = self.spline.weights(self._row_times(c), 1)
            omega = np.einsum("nij,nj->ni", at["Jr"], self.spline.evaluate(c_r, i, w1))
            dp_dt = -np.cross(omega, p_I) - np.einsum("nji,nj->ni", at["R"], self.spline.evaluate(c_p, i, w1))
            d_t = np.einsum("nij,nj->ni", JR, dp_dt)
            if "timeshift_cam_imu_s" in L:
                out[:, :, S("timeshift_cam_imu_s")] = d_t[:, :, None]
            if "line_delay_s" in L:
                out[:, :, S("line_delay_s")] = (d_t * self.uv[:, 1:2])[:, :, None]
        return out

    def imu_calibration_columns(self, c: dict, dz: np.ndarray, at: dict) -> np.ndarray:
        """``∂res_imu/∂dz_cal`` on the IMU's columns ``imu_idx`` (M, 6, |imu_idx|), analytic, for ``y = S (M x) + b`` per triad
        (``x = ω`` for the gyro, ``f = Rᵀ (p̈ - g)`` for the accelerometer): ``∂y_i/∂s_i =
        (M x)_i``, ``∂y_0/∂m_0 = s_0 x_1``, ``∂y_0/∂m_1 = s_0 x_2``, ``∂y_1/∂m_2 = s_1 x_2``,
        ``∂y/∂b = I``, and gravity ``g = |g| R_g e_z`` moves ``f`` by ``-Rᵀ |g| [-R_g e_y, R_g e_x]``
        per unit of its 2-D tangent. Residuals are ``(y_meas - y) / σ``, hence the signs."""
        L, R = self.cal_layout, at["R"]
        xs = {"gyro": at["omega"], "accel": at["f"]}
        out = np.zeros((R.shape[0], 6, self.imu_idx.size))
        S = self._compact(self.imu_idx)
        for rows, s, sigma in ((slice(0, 3), "gyro", self.sigma_g), (slice(3, 6), "accel", self.sigma_a)):
            x, scale, m = xs[s], c[f"{s}_scale"], c[f"{s}_misalignment"]
            o = out[:, rows, :]
            if f"{s}_scale" in L:
                Mx = np.stack([x[:, 0] + m[0] * x[:, 1] + m[1] * x[:, 2], x[:, 1] + m[2] * x[:, 2], x[:, 2]], axis=1)
                j = S(f"{s}_scale").start
                for a in range(3):
                    o[:, a, j + a] = -Mx[:, a] / sigma
            if f"{s}_misalignment" in L:
                j = S(f"{s}_misalignment").start
                o[:, 0, j] = -scale[0] * x[:, 1] / sigma
                o[:, 0, j + 1] = -scale[0] * x[:, 2] / sigma
                o[:, 1, j + 2] = -scale[1] * x[:, 2] / sigma
            if f"{s}_bias" in L:
                j = S(f"{s}_bias").start
                for a in range(3):
                    o[:, a, j + a] = -1.0 / sigma
        if "gravity_dir" in L:
            Rg = c["gravity_dir"]
            dg = (
                self.gravity_m_s2
                * np.column_stack([-Rg[:, 1], Rg[:, 0]])
                @ self._tangent_map(dz)["gravity_dir"][:2, :2]
            )
            df = -np.einsum("nji,jk->nik", R, dg)  # (M, 3, 2)
            Ta = triad_matrix(c["accel_scale"], c["accel_misalignment"]) / self.sigma_a
            out[:, 3:, S("gravity_dir")] = -np.einsum("ij,njk->nik", Ta, df)
        return out

    def _motion_block(self, rot, pos) -> tuple[np.ndarray, np.ndarray]:
        """Row blocks' motion part: ``Σ_q ∂res/∂q(t) w_q,j`` on control points ``i + j`` as
        ``(start i (N,), Jm (N, R, 36))`` with columns ``6 j + (0..2: δr, 3..5: δp)``.
        ``rot``, ``pos``: ``(derivatives, weights)`` of the rotation and position splines, lists
        of (N, R, 3) local derivatives and of their spline weights ``(i, w)``."""
        (d_r, iw_r), (d_p, iw_p) = rot, pos
        i = (iw_r or iw_p)[0][0]
        N, R = (d_r or d_p)[0].shape[:2]
        k1 = self.spline.degree + 1
        Jm = np.zeros((N, R, 6 * k1))
        for derivs, weights, off in ((d_r, iw_r, 0), (d_p, iw_p, 3)):
            for d, (_, w) in zip(derivs, weights):
                _add_motion_columns(Jm, np.ascontiguousarray(d), np.ascontiguousarray(w), off)
        return i, Jm

    def jacobian(self, z: np.ndarray) -> BlockJacobian:
        """``∂f/∂z`` as row blocks (``normal_equations``): corners, gyro and accelerometer rows,
        the calibration columns analytic (:meth:`camera_calibration_columns`,
        :meth:`imu_calibration_columns`), the prior's by forward differences (a handful of rows)."""
        c_r, c_p, c = self.split(z)
        _, dc_r, dc_p, iw, at = self.camera_residuals(c_r, c_p, c, local=True)
        _, di_r, di_rd, di_pdd, at_imu = self.imu_residuals(c_r, c_p, c, local=True)
        dz = z[6 * self.n :]
        d_cam = self.camera_calibration_columns(c_r, c_p, c, dz, at)
        d_imu = self.imu_calibration_columns(c, dz, at_imu)
        V = np.concatenate([dc_r, dc_p], axis=2)  # one spline evaluation per corner: Jm = w ⊗ V
        groups = {"corners": [SplineRowBlocks(0, 2, 0, iw[0], iw[1], V, d_cam, self.cam_idx)]}
        for name, rows in (("gyro", slice(0, 3)), ("accel", slice(3, 6))):
            i_m, Jm = self._motion_block(
                ([di_r[:, rows], di_rd[:, rows]], self.imu_w[:2]), ([di_pdd[:, rows]], self.imu_w[2:])
            )
            groups[name] = [
                RowBlocks(self.n_cam, 6, rows.start, i_m, Jm, np.ascontiguousarray(d_imu[:, rows]), self.imu_idx)
            ]
        prior = None
        if self.prior is not None:
            base = self.prior_residuals(self.cal_layout.boxplus(self.x_cal0, dz))
            Jp = np.zeros((self.n_prior, self.nc))
            for col in range(self.nc):
                e = dz.copy()
                e[col] += self.fd_step[col]
                Jp[:, col] = (self.prior_residuals(self.cal_layout.boxplus(self.x_cal0, e)) - base) / self.fd_step[col]
            prior = (self.n_cam + self.n_imu, Jp)
        return BlockJacobian(6 * self.n, self.nc, self.n_cam + self.n_imu + self.n_prior, groups, prior)


def tight_priors(cal: Calibration, camera: str, factor: float = 3.0) -> PriorSigmas:
    """Prior 1-sigma around a converged estimate: ``factor`` times its own 1-sigma per block
    (the largest component), floored at small values. Used to re-run the filter so that the
    per-frame motion it leaves behind is consistent with the final calibration from the
    first frame on (the refinement's starting point)."""
    s = cal.camera_std[camera]
    i = cal.imu_std

    def mx(a, floor):
        a = np.asarray(a, dtype=float)
        a = a[np.isfinite(a)]
        return float(max(factor * a.max(), floor)) if a.size else floor

    f = cal.cameras[camera].intrinsics[0]
    return PriorSigmas(
        rotation_rad=mx(s.rotation_rad, 1e-4),
        translation_m=mx(s.translation_m, 1e-3),
        timeshift_s=mx([s.timeshift_cam_imu_s], 1e-4),
        focal_rel=mx(s.intrinsics[:1], 0.1) / f,
        principal_point_px=mx(s.intrinsics[1:], 0.5),
        distortion=mx(s.distortion, 1e-4),
        line_delay_s=mx([s.line_delay_s], 1e-7),
        gyro_scale=mx(i.gyroscope.scale, 1e-4),
        gyro_misalignment=mx(i.gyroscope.misalignment, 1e-4),
        gyro_bias_rad_s=mx(i.gyroscope.bias, 1e-4),
        accel_scale=mx(i.accelerometer.scale, 1e-4),
        accel_misalignment=mx(i.accelerometer.misalignment, 1e-4),
        accel_bias_m_s2=mx(i.accelerometer.bias, 1e-3),
        gravity_rad=mx(i.gravity_in_target, 1e-3) / float(np.linalg.norm(cal.imu.gravity_in_target)),
    )


def refine(
    rec: Recording,
    camera: str,
    filt: FilterResult,
    noise: NoiseParams,
    template: CameraCalibration,
    options: RefineOptions = RefineOptions(),
    motion: MotionPrior | None = None,
    prior: tuple[dict, np.ndarray] | None = None,
) -> RefineResult:
    """Batch refinement started from the filter run ``filt`` (module docstring).

    ``prior``: the starting guess's calibration block values and their tangent 1-sigma (the
    filter's own prior); None leaves the calibration without a prior. The filter is first
    re-run from its own result with :func:`tight_priors`, so that the per-frame motion the
    spline starts from is consistent with the calibration from the first frame on.
    """
    t0 = time.perf_counter()
    cal0 = filt.calibration
    fopts = FilterOptions(
        fixed=tuple(filt.layout.fixed), keep_S=False, priors=tight_priors(cal0, camera), motion=motion or MotionPrior()
    )
    try:
        filt = run_calibration_filter(rec, camera, cal0.cameras[camera], cal0.imu, noise, fopts)
    except InsufficientDataError as e:  # the data were fine for the first run: its estimate is not
        raise EstimationError(
            f"refinement: the filter's estimate does not explain the data ({e}); "
            "the filter diverged - check the noise densities"
        ) from None
    prob = _Problem(rec, camera, filt, noise, prior, options.knots_per_second)
    solve = lambda z0, iters=options.max_iterations: levenberg_marquardt(
        prob.residuals,
        prob.jacobian,
        z0,
        iters,
        options.ftol,  # noqa: E731
        options.loss,
        options.f_scale,
    )
    z0 = np.zeros(prob.n_motion + prob.nc)
    if (
        options.outlier_chi2 > 0
    ):  # gross outliers (a mislabelled frame) out before the first solve bends the trajectory to them
        prob.corner_keep = _inliers(prob.corner_chi2(z0) * prob.sigma_px**2, prob.sigma_px, options.outlier_chi2)
    sol = solve(z0)
    sol, factor, groups, passes, iterations = _reweight(prob, sol, solve, options)
    cov_cal = None if factor is None else factor.border_covariance()
    if cov_cal is None or not np.all(np.isfinite(cov_cal)) or np.any(np.diag(cov_cal) <= 0):
        raise EstimationError(
            "refinement information matrix is not positive definite (a calibration parameter is not observable)"
        )
    _, _, vals = prob.split(sol.x)
    # assemble a full-layout state to reuse the filter's result writer
    L = filt.layout
    x = filt.x.copy()
    for b in prob.cal_layout.blocks:
        x[L.storage_slice(b.name)] = np.asarray(vals[b.name]).reshape(-1)
    P = np.zeros((L.tangent_size, L.tangent_size))
    idx = L.tangent_indices(prob.cal_layout.names())
    P[np.ix_(idx, idx)] = 0.5 * (cov_cal + cov_cal.T)
    cal = calibration_from_state(L, x, P, template, prob.gravity_m_s2, camera)
    f = np.asarray(sol.fun)
    r_imu = f[prob.n_cam : prob.n_cam + prob.n_imu].reshape(-1, 6)
    kept = prob.corner_keep > 0
    rms = float(np.sqrt(np.mean((f[: prob.n_cam].reshape(-1, 2)[kept] * prob.sigma_px) ** 2)))
    # the estimates at the final solution (sigma · √chi2; within reweight_tol of the weights it was solved with)
    estimated = [g for g in _vce_groups(options) if g in groups]
    est = {g: (groups[g].factor if g in estimated else 1.0) for g in VCE_GROUPS}
    final_noise = replace(
        noise,
        accel_noise_density=prob.sigma_a * est["accel"] / np.sqrt(prob.rate),
        gyro_noise_density=prob.sigma_g * est["gyro"] / np.sqrt(prob.rate),
        pixel_noise_std_px=prob.sigma_px * est["corners"],
    )
    names = {"accel": "accel_noise_density", "gyro": "gyro_noise_density", "corners": "pixel_noise_std_px"}
    noise_std = {names[g]: getattr(final_noise, names[g]) * groups[g].relative_std for g in estimated}
    res_cal = Calibration(cal.cameras, cal.imu, final_noise, cal.camera_std, cal.imu_std, noise_std, {})
    return RefineResult(
        res_cal,
        float(sol.cost),
        int(f.size),
        int(sol.x.size),
        iterations,
        sol.message,
        rms,
        prob.knots_per_second,
        float(np.mean(r_imu[:, :3] ** 2)),
        float(np.mean(r_imu[:, 3:] ** 2)),
        time.perf_counter() - t0,
        final_noise,
        noise_std,
        groups,
        passes,
        int(np.sum(~kept)),
        int(kept.size),
        prob.frame_whiteness(f[: prob.n_cam]),
        MotionPrior(*prob.motion_densities(sol.x)),
    )


def _information_factor(information: NormalSystem) -> BandedBorderFactor:
    """The information's factor - for the redundancy traces and the calibration covariance -
    with a ridge of 1e-9 of the mean motion diagonal on the motion block: a spline control point
    that no measurement reaches (at the recording's ends) has a zero pivot, with which the
    Cholesky either fails ("not positive definite" although every calibration parameter is
    excited) or Hutchinson's probes pick up ``H⁻¹`` along that null direction as noise of any
    size. The ridge changes every determined direction by less than 1e-9 relative and leaves
    the calibration border alone, so an unobservable calibration parameter still fails."""
    ridge = np.r_[
        np.full(information.m, 1e-9 * float(np.mean(information.ab[-1]))),
        np.zeros(information.shape[0] - information.m),
    ]
    return BandedBorderFactor.from_system(information.plus_diagonal(ridge))


def _vce_groups(options: RefineOptions) -> tuple[str, ...]:
    """The groups whose noise is re-estimated: VCE needs the plain sum of squares (with a robust
    loss the residuals' weights are not the noise's)."""
    return tuple(options.variance_components) if options.loss == "linear" else ()


def _inliers(e2_px: np.ndarray, sigma_px: float, chi2: float) -> np.ndarray:
    """1 for the corners with ``|r|² <= chi2 · σ²``, else 0; ``σ`` is ``sigma_px`` or, while the
    fit still moves, the residuals' own robust spread ``1.4826 · median(|r| / √2)`` if larger."""
    robust = 1.4826 * float(np.median(np.sqrt(0.5 * e2_px)))
    return (e2_px <= chi2 * max(sigma_px, robust) ** 2).astype(float)


def _reweight(prob: _Problem, sol, solve, options: RefineOptions):
    """Variance components and outlier rejection, iterated with warm-started solves.

    Each pass: (1) factor the information at the current solution; (2) every group's
    ``chi2 = f_kᵀ f_k / ρ_k`` (``variance_components``); (3) if every chi2 is within
    ``reweight_tol`` of 1 and at most 0.1 % of the corners change side of the outlier threshold,
    stop - after one full solve if the last one was cut short, so the solution, its weights and
    its covariance belong together; (4) otherwise scale each group's σ by ``√chi2`` (VCE; at most
    ``max_weight_step`` per pass, so a trajectory that starts far off is fitted before a group
    it misfits is written off as noisy), drop
    the corners whose ``|r|²/σ_px²`` exceeds ``outlier_chi2`` (re-admitting those back inside),
    and take ``reweight_iterations`` Levenberg-Marquardt steps from the current solution (the
    weights still move, so converging each pass fully would be wasted work).
    Returns ``(solution, factor, groups, passes, LM iterations in all)``."""
    vce = set(_vce_groups(options))
    iterations, passes = sol.iterations, 0
    while True:
        try:
            factor = _information_factor(sol.information)
        except np.linalg.LinAlgError:
            return sol, None, {}, passes, iterations
        traces = hutchinson_traces(sol.jacobian.group_systems(sol.fun), factor.solve)
        groups = group_variances(sol.fun, None, prob.group_rows(), factor.solve, traces=traces)
        step = {
            k: float(np.clip(g.factor, 1.0 / options.max_weight_step, options.max_weight_step))
            for k, g in groups.items()
        }
        sigma_px = prob.sigma_px * step["corners"] if "corners" in vce else prob.sigma_px
        keep = prob.corner_keep
        if options.outlier_chi2 > 0:
            keep = _inliers(prob.corner_chi2(sol.x) * prob.sigma_px**2, sigma_px, options.outlier_chi2)
        changed = int(np.sum(keep != prob.corner_keep))
        settled = all(abs(groups[g].chi2 - 1.0) < options.reweight_tol for g in vce) and changed <= 1e-3 * keep.size
        if settled and not sol.converged:
            sol = solve(sol.x)
            iterations += sol.iterations
            continue
        if settled or passes >= options.max_reweightings:
            return sol, factor, groups, passes, iterations
        prob.sigma_px = sigma_px
        if "gyro" in vce:
            prob.sigma_g *= step["gyro"]
        if "accel" in vce:
            prob.sigma_a *= step["accel"]
        prob.corner_keep = keep
        sol = solve(
            sol.x, options.reweight_iterations if passes + 1 < options.max_reweightings else options.max_iterations
        )
        iterations += sol.iterations
        passes += 1
