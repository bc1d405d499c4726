"""Batch refinement: all calibration parameters re-estimated over the whole recording.

**Variables**: for every frame k the filter used, the IMU pose ``R_k, p_k`` and velocity
``v_k`` at the frame's reference time ``t_k`` (kept from the filter run), and the calibration
blocks the filter estimated (same names, same ⊞). Started from the filter's estimates.

**Residuals** (each whitened by its standard deviation; noise from the identified densities):

- corner j of frame k, exposed at ``δ = t_cam + dt + v_j ℓ - t_k`` from the frame's time:
  ``r = (π(R_C_I R(δ)ᵀ (p_W - p(δ)) + t_C_I) - uv_j) / σ_px`` with
  ``R(δ) = R_k Exp(A_g (G(t_k + δ) - G(t_k) - b_g δ))`` (G: raw-gyro integral) and
  ``p(δ) = p_k + v_k δ + ½ (R_k f̄_k + g_W) δ²`` (f̄_k: corrected accelerometer averaged over
  ±20 ms);
- IMU between frames k and k+1 (Δ = t_k+1 - t_k), the IMU intrinsics applied inside the
  preintegration of the raw samples, ``ω = A_g (y_g - b_g)``, ``f = A_a (y_a - b_a)``,
  ``ΔR = Π Exp(ω̄ δt)``, ``Δv = Σ ΔR f̄ δt``, ``Δp = Σ (Δv δt + ½ ΔR f̄ δt²)``:

      r_R = Log(ΔRᵀ R_kᵀ R_k+1) / (σ_g √Δ)
      [r_p, r_v] = L⁻¹ [R_kᵀ (p_k+1 - p_k - v_k Δ - ½ g Δ²) - Δp,  R_kᵀ (v_k+1 - v_k - g Δ) - Δv]

  with ``L L ᵀ = σ_a² [[Δ³/3, Δ²/2], [Δ²/2, Δ]]`` per axis (white noise through a double
  integrator), and bias random-walk terms added to the rotation/velocity variances when given.

Solved by ``scipy.optimize.least_squares`` (trust-region reflective, LSMR, finite-difference
Jacobian on the known sparsity pattern: a frame's columns touch its corners and its two IMU
terms, calibration columns touch everything), optionally with a robust loss for outlying
corners. The calibration covariance is the calibration block of ``(Jᵀ J)⁻¹`` (Gauss-Newton
information of the whitened problem), obtained by sparse LU solves.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares
from scipy.sparse.linalg import splu

from graycal.data.recording import Recording
from graycal.errors import EstimationError
from graycal.estimate.calib_filter import FilterOptions, FilterResult, MotionPrior, run_calibration_filter
from graycal.estimate.calib_state import CALIBRATION_BLOCKS, PriorSigmas, calibration_from_state
from graycal.estimate.imu_track import ImuTrack
from graycal.estimate.state import StateLayout
from graycal.geometry import so3
from graycal.models.camera import camera_model_class
from graycal.models.imu import correct_triad
from graycal.models.params import Calibration, CameraCalibration, NoiseParams

_ACCEL_AVG_S = 0.02


@dataclass(frozen=True)
class RefineOptions:
    loss: str = "linear"  # or "huber", "soft_l1", "cauchy" (robust to outlier corners)
    f_scale: float = 3.0  # robust loss scale, in sigmas
    max_nfev: int = 20
    ftol: float = 1e-5  # relative cost change that ends the iterations (5e-6 of ~3e4 ~ 0.1)
    verbose: int = 0


@dataclass(frozen=True, eq=False)
class RefineResult:
    calibration: Calibration
    cost: float
    n_residuals: int
    n_variables: int
    nfev: int
    status: int
    message: str
    reprojection_rms_px: float
    runtime_s: float


class _Problem:
    def __init__(self, rec: Recording, camera: str, filt: FilterResult, noise: NoiseParams):
        h = filt.history
        if h.frame_index is None or h.frame_index.size < 10:
            raise EstimationError("refinement needs the filter's per-frame motion (at least 10 frames)")
        L = filt.layout
        self.cal_layout = StateLayout(tuple(b for b in L.blocks if b.name in CALIBRATION_BLOCKS), L.fixed)
        self.x_cal0 = np.concatenate([filt.x[L.storage_slice(b.name)] for b in self.cal_layout.blocks])
        self.nc = self.cal_layout.tangent_size
        self.F = h.frame_index.size
        self.t_k = h.t_s
        self.R0, self.p0, self.v0 = h.R_W_I, h.p_W_I, h.v_W_I
        self.imu = ImuTrack.from_samples(rec.imu)
        cam = rec.cameras[camera]
        obs = cam.corners
        self.frames = h.frame_index
        rows = [np.arange(obs.offsets[f], obs.offsets[f + 1]) for f in self.frames]
        self.corner_frame = np.concatenate([np.full(r.size, i) for i, r in enumerate(rows)])
        sel = np.concatenate(rows)
        self.uv = obs.uv_px[sel]
        self.p_W = obs.p_W_m[sel]
        self.t_cam = cam.t_s[self.frames][self.corner_frame]
        self.cam_cls = camera_model_class(filt.calibration.cameras[camera].camera_model)
        self.gravity_m_s2 = float(np.linalg.norm(filt.calibration.imu.gravity_in_target))
        self.sigma_px = noise.pixel_noise_std_px
        self.noise = noise
        # accelerometer averaged around each frame time (raw; corrected per evaluation)
        self.f_raw = np.array([self.imu.accel[(self.imu.t_s > t - _ACCEL_AVG_S) & (self.imu.t_s < t + _ACCEL_AVG_S)].mean(0) for t in self.t_k])
        self._prepare_imu_intervals()
        self.n_cam = 2 * self.uv.shape[0]
        self.n_imu = 9 * (self.F - 1)

    def _prepare_imu_intervals(self):
        """Nodes of each interval [t_k, t_k+1]: the ends and the samples between, padded."""
        t = self.imu.t_s
        nodes = []
        for a, b in zip(self.t_k[:-1], self.t_k[1:]):
            inner = t[(t > a) & (t < b)]
            nodes.append(np.concatenate([[a], inner, [b]]))
        K = max(n.size for n in nodes)
        self.K = K
        T = np.array([np.concatenate([n, np.full(K - n.size, n[-1])]) for n in nodes])  # pad: zero-length steps
        g, f = self.imu.interpolate(T)
        self.node_t, self.node_g, self.node_f = T, g, f
        self.dt_int = self.t_k[1:] - self.t_k[:-1]
        D = self.dt_int
        cov = np.stack([np.stack([D**3 / 3, D**2 / 2], -1), np.stack([D**2 / 2, D], -1)], -2)
        Lc = np.linalg.cholesky(cov) * self.noise.accel_noise_density
        self.W_pv = np.linalg.inv(Lc)  # (F-1, 2, 2)
        var_R = self.noise.gyro_noise_density**2 * D + self.noise.gyro_random_walk**2 * D**3 / 3
        self.w_R = 1.0 / np.sqrt(var_R)

    # ------------------------------------------------------------------ parameterisation
    def split(self, z: np.ndarray):
        m = z[: 9 * self.F].reshape(self.F, 9)
        R = self.R0 @ so3.exp(m[:, :3])
        p = self.p0 + m[:, 3:6]
        v = self.v0 + m[:, 6:9]
        vals = self.cal_layout.unpack(self.cal_layout.boxplus(self.x_cal0, z[9 * self.F :]))
        return R, p, v, vals

    def residuals(self, z: np.ndarray) -> np.ndarray:
        R, p, v, c = self.split(z)
        g = self.gravity_m_s2 * c["gravity_dir"][:, 2]
        gs, gm, gb = c["gyro_scale"], c["gyro_misalignment"], c["gyro_bias"]
        as_, am, ab = c["accel_scale"], c["accel_misalignment"], c["accel_bias"]
        # ---- camera
        k = self.corner_frame
        dt = float(c["timeshift_cam_imu_s"][0])
        ld = float(c["line_delay_s"][0])
        delta = self.t_cam + dt + self.uv[:, 1] * ld - self.t_k[k]
        dG = self.imu.gyro_integral(self.t_k[k] + delta) - self.imu.gyro_integral(self.t_k[k])
        phi = correct_triad(dG - gb * delta[:, None], gs, gm, np.zeros(3))
        R_rows = R[k] @ so3.exp(phi)
        f_bar = correct_triad(self.f_raw, as_, am, ab)
        a_k = np.einsum("kij,kj->ki", R, f_bar) + g
        d = delta[:, None]
        p_rows = p[k] + v[k] * d + 0.5 * a_k[k] * d * d
        p_I = np.einsum("nji,nj->ni", R_rows, self.p_W - p_rows)
        p_C = p_I @ c["R_C_I"].T + c["t_C_I"]
        params = np.concatenate([c["focal"], c["principal_point"], c["distortion"]])
        uv, _ = self.cam_cls.project_params(params, p_C, validity=False)
        r_cam = ((uv - self.uv) / self.sigma_px).reshape(-1)
        # ---- IMU preintegration with the intrinsics inside
        w = correct_triad(self.node_g, gs, gm, gb)
        f = correct_triad(self.node_f, as_, am, ab)
        n = self.F - 1
        dR = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        dv = np.zeros((n, 3))
        dp = np.zeros((n, 3))
        for i in range(self.K - 1):
            st = (self.node_t[:, i + 1] - self.node_t[:, i])[:, None]
            dR_next = dR @ so3.exp(0.5 * (w[:, i] + w[:, i + 1]) * st)
            acc = 0.5 * (np.einsum("nij,nj->ni", dR, f[:, i]) + np.einsum("nij,nj->ni", dR_next, f[:, i + 1]))
            dp = dp + dv * st + 0.5 * acc * st * st
            dv = dv + acc * st
            dR = dR_next
        D = self.dt_int[:, None]
        Rk, Rk1 = R[:-1], R[1:]
        r_R = so3.log(np.einsum("nji,njk->nik", dR, np.einsum("nji,njk->nik", Rk, Rk1))) * self.w_R[:, None]
        e_p = np.einsum("nji,nj->ni", Rk, p[1:] - p[:-1] - v[:-1] * D - 0.5 * g * D * D) - dp
        e_v = np.einsum("nji,nj->ni", Rk, v[1:] - v[:-1] - g * D) - dv
        pv = np.stack([e_p, e_v], axis=1)  # (n, 2, 3)
        r_pv = np.einsum("nab,nbc->nac", self.W_pv, pv).reshape(n, 6)
        return np.concatenate([r_cam, np.concatenate([r_R, r_pv], axis=1).reshape(-1)])

    def sparsity(self) -> sparse.csr_matrix:
        nf = 9 * self.F
        rows, cols = [], []
        # camera rows: own frame + all calibration
        ri = np.arange(self.n_cam)
        fr = np.repeat(self.corner_frame, 2)
        for j in range(9):
            rows.append(ri)
            cols.append(9 * fr + j)
        cal_cols = nf + np.arange(self.nc)
        rows.append(np.repeat(ri, self.nc))
        cols.append(np.tile(cal_cols, ri.size))
        # IMU rows: frames k, k+1 + IMU calibration blocks
        imu_blocks = [b.name for b in self.cal_layout.blocks if b.name.startswith(("gyro_", "accel_")) or b.name == "gravity_dir"]
        imu_cols = nf + np.concatenate([np.arange(self.cal_layout.tangent_slice(n).start, self.cal_layout.tangent_slice(n).stop) for n in imu_blocks])
        ri = self.n_cam + np.arange(self.n_imu)
        kk = np.repeat(np.arange(self.F - 1), 9)
        for j in range(18):
            rows.append(ri)
            cols.append(9 * kk + j)
        rows.append(np.repeat(ri, imu_cols.size))
        cols.append(np.tile(imu_cols, ri.size))
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        return sparse.csr_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(self.n_cam + self.n_imu, nf + self.nc))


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
        rotation_rad=mx(s.rotation_rad, 1e-4), translation_m=mx(s.translation_m, 1e-3), timeshift_s=mx([s.timeshift_cam_imu_s], 1e-4),
        focal_rel=mx(s.intrinsics[:1], 0.1) / f, principal_point_px=mx(s.intrinsics[1:], 0.5), distortion=mx(s.distortion, 1e-4),
        line_delay_s=mx([s.line_delay_s], 1e-7), gyro_scale=mx(i.gyroscope.scale, 1e-4), gyro_misalignment=mx(i.gyroscope.misalignment, 1e-4),
        gyro_bias_rad_s=mx(i.gyroscope.bias, 1e-4), accel_scale=mx(i.accelerometer.scale, 1e-4), accel_misalignment=mx(i.accelerometer.misalignment, 1e-4),
        accel_bias_m_s2=mx(i.accelerometer.bias, 1e-3), gravity_rad=mx(i.gravity_in_target, 1e-3) / float(np.linalg.norm(cal.imu.gravity_in_target)),
    )


def refine(rec: Recording, camera: str, filt: FilterResult, noise: NoiseParams, template: CameraCalibration, options: RefineOptions = RefineOptions(), motion: MotionPrior | None = None) -> RefineResult:
    """Batch refinement started from the filter run ``filt`` (module docstring).

    The filter is first re-run from its own result with :func:`tight_priors`, so that the
    starting per-frame motion is consistent with the calibration from the first frame on.
    """
    t0 = time.perf_counter()
    cal0 = filt.calibration
    fopts = FilterOptions(fixed=tuple(filt.layout.fixed), keep_S=False, priors=tight_priors(cal0, camera), motion=motion or MotionPrior())
    filt = run_calibration_filter(rec, camera, cal0.cameras[camera], cal0.imu, noise, fopts)
    prob = _Problem(rec, camera, filt, noise)
    z0 = np.zeros(9 * prob.F + prob.nc)
    sol = least_squares(
        prob.residuals, z0, jac_sparsity=prob.sparsity(), method="trf", tr_solver="lsmr", x_scale="jac",
        loss=options.loss, f_scale=options.f_scale, max_nfev=options.max_nfev, verbose=options.verbose,
        ftol=options.ftol, xtol=1e-8, gtol=1e-8,
    )
    J = sol.jac.tocsc()  # with a robust loss scipy returns it already loss-weighted
    JtJ = (J.T @ J).tocsc()
    n = JtJ.shape[0]
    nf = 9 * prob.F
    try:
        lu = splu(JtJ)
        E = np.zeros((n, prob.nc))
        E[nf + np.arange(prob.nc), np.arange(prob.nc)] = 1.0
        cov_cal = lu.solve(E)[nf:, :]
    except RuntimeError as e:
        raise EstimationError(f"refinement information matrix is singular ({e})") from None
    _, _, _, vals = prob.split(sol.x)
    # assemble a full-layout state to reuse the filter's result writer
    L = filt.layout
    x = filt.x.copy()
    for b in prob.cal_layout.blocks:
        x[L.storage_slice(b.name)] = np.asarray(vals[b.name]).reshape(-1)
    P = np.zeros((L.tangent_size, L.tangent_size))
    idx = np.concatenate([np.arange(L.tangent_slice(b.name).start, L.tangent_slice(b.name).stop) for b in prob.cal_layout.blocks])
    P[np.ix_(idx, idx)] = 0.5 * (cov_cal + cov_cal.T)
    cal = calibration_from_state(L, x, P, template, prob.gravity_m_s2, camera)
    r_cam = sol.fun[: prob.n_cam] * prob.sigma_px
    rms = float(np.sqrt(np.mean(r_cam**2)))
    res_cal = Calibration(cal.cameras, cal.imu, noise, cal.camera_std, cal.imu_std, {}, {})
    return RefineResult(res_cal, float(sol.cost), int(sol.fun.size), int(z0.size), int(sol.nfev), int(sol.status), str(sol.message), rms, time.perf_counter() - t0)
