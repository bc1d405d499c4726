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
whitened problem - reported after ``robust_covariance`` has inflated each 1-sigma by what the
residuals' correlation over ``correlation_window_s`` adds (never below the model's).

**Knots**: ``knots_per_second`` (default :func:`knots_for_rate`: half the IMU rate, at most 100).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from graycal.data.recording import Recording
from graycal.errors import EstimationError, InsufficientDataError
from graycal.estimate.batch.fixed_check import fixed_block_tests
from graycal.estimate.batch.normal_equations import BlockJacobian, NormalSystem
from graycal.estimate.batch.observability import NullDirection, null_directions, tangent_names
from graycal.estimate.batch.problem import RefineProblem, block_key, corner_group, knots_for_rate
from graycal.estimate.batch.residuals import RefineResiduals, refine_residuals
from graycal.estimate.batch.rig import rig_links
from graycal.estimate.batch.robust_covariance import CovarianceInflation, time_cluster_inflation, transpose_times
from graycal.estimate.batch.selected_inverse import exact_traces
from graycal.estimate.batch.sparse_lm import BandedBorderFactor, SingularBorder, levenberg_marquardt, robust_weights
from graycal.estimate.batch.variance_components import group_variances
from graycal.estimate.batch.walk_absorption import WalkCovarianceJob
from graycal.estimate.camera_pool import serial_map
from graycal.estimate.corner_bias import corner_bias
from graycal.estimate.diagnostics import CameraFit, SigmaInflation
from graycal.estimate.filter.calib_filter import FilterOptions, FilterResult, MotionPrior, run_calibration_filter
from graycal.estimate.state.calibration_blocks import (
    CALIBRATION_BLOCKS,
    PriorSigmas,
    calibration_from_state,
    widened_sigma,
)
from graycal.models.params import Calibration, CameraCalibration, NoiseParams

__all__ = ["RefineOptions", "RefineResult", "knots_for_rate", "refine", "refine_cameras", "tight_priors"]

VCE_GROUPS = ("corners", "gyro", "accel")  # the refinement's noise groups (variance components)


@dataclass(frozen=True)
class RefineOptions:
    loss: str = "linear"  # or "huber", "soft_l1", "cauchy" (robust to outlier corners)
    f_scale: float = 3.0  # robust loss scale, in sigmas
    max_iterations: int = 20  # Levenberg-Marquardt iterations (each one Jacobian and one sparse factorisation)
    first_iterations: int = (
        2  # LM steps of the first solve when reweighting passes follow (its weights are the start's)
    )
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
    reweight_iterations: int = 1  # Levenberg-Marquardt steps per pass while the weights still move
    max_weight_step: float = (
        3.0  # a pass changes a group's sigma by at most this factor (the trajectory must follow first)
    )
    walk_in_background: bool = True  # the random walk's probes through the fit in a forked process (WalkCovarianceJob)
    correlation_window_s: float = 1.0  # windows of the residual-correlation sandwich that inflates the 1-sigma
    # (robust_covariance; 0: off; not with a robust loss, whose IRLS covariance is reported as it is)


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
    frame_whiteness: float = float("nan")  # CornerSet.frame_whiteness at the solution (all cameras' frames)
    motion: MotionPrior | None = (
        None  # the motion densities the refined trajectory implies (RefineProblem.motion_densities)
    )
    per_camera: dict[str, CameraFit] | None = None  # each camera's corner fit
    rig: tuple = ()  # RigLink per consecutive camera pair (several cameras refined together)
    fixed_tests: tuple = ()  # fixed_check.fixed_block_tests: do the data contradict a fixed camera block?
    sigma_inflation: SigmaInflation | None = None  # _inflation_record: robust_covariance's 1-sigma factors, per block
    held: tuple = ()  # observability.NullDirection per direction the data left free, held at its prior
    residuals: RefineResiduals | None = None  # the final solution's residuals in measurement units

    @property
    def imu_chi2_per_sample(self) -> float:
        """Mean of ``r_g² + r_a²`` per sample / 6."""
        return 0.5 * (self.gyro_chi2_per_axis + self.accel_chi2_per_axis)


def tight_priors(cal: Calibration, camera: str, factor: float = 3.0) -> PriorSigmas:
    """Prior 1-sigma around a converged estimate: ``factor`` times its own 1-sigma per block
    (the largest component), floored at small values. Used to re-run the filter so that the
    per-frame motion it leaves behind is consistent with the final calibration from the
    first frame on (the refinement's starting point)."""
    s = cal.camera_std[camera]
    i = cal.imu_std

    f = cal.cameras[camera].intrinsics[0]
    return PriorSigmas(
        rotation_rad=widened_sigma(s.rotation_rad, 1e-4, factor),
        translation_m=widened_sigma(s.translation_m, 1e-3, factor),
        timeshift_s=widened_sigma([s.timeshift_cam_imu_s], 1e-4, factor),
        focal_rel=widened_sigma(s.intrinsics[:1], 0.1, factor) / f,
        principal_point_px=widened_sigma(s.intrinsics[1:], 0.5, factor),
        distortion=widened_sigma(s.distortion, 1e-4, factor),
        line_delay_s=widened_sigma([s.line_delay_s], 1e-7, factor),
        gyro_scale=widened_sigma(i.gyroscope.scale, 1e-4, factor),
        gyro_misalignment=widened_sigma(i.gyroscope.misalignment, 1e-4, factor),
        gyro_bias_rad_s=widened_sigma(i.gyroscope.bias, 1e-4, factor),
        accel_scale=widened_sigma(i.accelerometer.scale, 1e-4, factor),
        accel_misalignment=widened_sigma(i.accelerometer.misalignment, 1e-4, factor),
        accel_bias_m_s2=widened_sigma(i.accelerometer.bias, 1e-3, factor),
        gravity_rad=widened_sigma(i.gravity_in_target, 1e-3, factor) / float(np.linalg.norm(cal.imu.gravity_in_target)),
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
    """Batch refinement of one camera and the IMU started from the filter run ``filt``
    (module docstring; :func:`refine_cameras` with one camera).

    ``prior``: the starting guess's calibration block values and their tangent 1-sigma (the
    filter's own prior); None leaves the calibration without a prior."""
    priors = None if prior is None else {camera: prior}
    return refine_cameras(rec, {camera: filt}, noise, {camera: template}, options, motion, priors)


def _rerun_filters(
    rec: Recording, filters: dict, noise: NoiseParams, motion: MotionPrior | None, map_cameras: Callable = serial_map
) -> dict:
    """Each camera's filter again from its own result with :func:`tight_priors`, so that the
    per-frame motion the spline starts from is consistent with the calibration from the first
    frame on. (Every camera's: a second camera's first run, at the conservative starting
    weights, can carry a gyro scale far enough off that the joint solve starting from its
    motion and calibration converges elsewhere. One camera needs it too: started from its first
    run as it is, runs with delays of a few hundred ms can end with an information matrix that
    is not positive definite; docs/performance.md.) ``map_cameras``:
    ``camera_pool.CameraPool.map`` runs the cameras side by side."""
    runs = map_cameras(_rerun_one, [(rec, cam, filt, noise, motion) for cam, filt in filters.items()])
    return dict(zip(filters, runs))


def _rerun_one(rec: Recording, cam: str, filt: FilterResult, noise: NoiseParams, motion: MotionPrior | None):
    """One camera's run for :func:`_rerun_filters` (module level: it may run in a worker)."""
    cal0 = filt.calibration
    fopts = FilterOptions(
        fixed=tuple(filt.layout.fixed), keep_S=False, priors=tight_priors(cal0, cam), motion=motion or MotionPrior()
    )
    try:
        return run_calibration_filter(rec, cam, cal0.cameras[cam], cal0.imu, noise, fopts)
    except InsufficientDataError as e:  # the data were fine for the first run: its estimate is not
        raise EstimationError(
            f"refinement: the filter's estimate of {cam} does not explain the data ({e}); "
            "the filter diverged - check the noise densities"
        ) from None


def refine_cameras(
    rec: Recording,
    filters: dict[str, FilterResult],
    noise: NoiseParams,
    templates: dict[str, CameraCalibration],
    options: RefineOptions = RefineOptions(),
    motion: MotionPrior | None = None,
    priors: dict | None = None,
    map_cameras: Callable = serial_map,
) -> RefineResult:
    """Batch refinement of every camera in ``filters`` and the IMU on one trajectory (module
    docstring): each camera its own intrinsics, distortion, line delay, ``T_C_I`` and time
    delay; the IMU intrinsics, gravity and the IMU noise shared; each camera's corners their
    own noise group (``corners/camN``; ``corners`` for one camera). Started from the filter
    runs (re-run first with :func:`tight_priors`); ``priors``: camera -> the starting guess's
    block values and tangent 1-sigma, or None. Several cameras also give the rig's
    ``T_cn_cnm1`` with its 1-sigma (``RefineResult.rig``). ``map_cameras``: how the cameras'
    filter re-runs are mapped (``camera_pool.CameraPool.map``: side by side)."""
    t0 = time.perf_counter()
    filters = _rerun_filters(rec, filters, noise, motion, map_cameras)
    prob = RefineProblem(rec, filters, noise, priors, options.knots_per_second)
    solve = lambda z0, iters=options.max_iterations, jac0=None: levenberg_marquardt(  # noqa: E731
        prob.residuals, prob.jacobian, z0, iters, options.ftol, options.loss, options.f_scale, jacobian0=jac0
    )
    z0 = np.zeros(prob.n_motion + prob.nc)
    if (
        options.outlier_chi2 > 0
    ):  # gross outliers (a mislabelled frame) out before the first solve bends the trajectory to them
        for s, e2 in zip(prob.sets, prob.corner_chi2(z0)):
            s.corner_keep = _inliers(e2 * s.sigma_px**2, s.sigma_px, options.outlier_chi2)
    # the first solve goes straight in: a name for it here would keep its Jacobian (130 MB on
    # EuRoC) alive through every pass
    sol, factor, groups, passes, iterations = _reweight(prob, solve(z0, _first_iterations(options)), solve, options)
    held: list[NullDirection] = []  # directions the data leave free, held at their prior and solved again
    while (cov_cal := _calibration_covariance(factor)) is None:
        free = _free_directions(prob, sol, factor)
        if not free or len(held) >= _MAX_HOLDS:
            raise EstimationError(
                "refinement information matrix is not positive definite although the unobservable "
                "calibration directions were held at their prior (a bug: please report it)"
            )
        held += free
        prob.hold(np.unique(np.concatenate([np.asarray(d.indices) for d in free])))
        x = sol.x
        sol = factor = None  # free the last solve's Jacobian before the next
        sol, factor, groups, more_passes, more_iterations = _reweight(prob, solve(x), solve, options)
        passes, iterations = passes + more_passes, iterations + more_iterations
    f = np.asarray(sol.fun)
    inflation = None
    if options.correlation_window_s > 0 and options.loss == "linear" and isinstance(sol.jacobian, BlockJacobian):
        inflation = time_cluster_inflation(sol.jacobian, f, factor, prob.knots_per_second, options.correlation_window_s)
        cov_cal = inflation.apply(cov_cal)
    weights = None if options.loss == "linear" else robust_weights(f, options.loss, options.f_scale)
    fixed_tests = tuple(fixed_block_tests(prob, sol.x, f, sol.jacobian, factor, weights))
    _, _, vals = prob.split(sol.x)
    cal = _calibration(prob, filters, templates, vals, cov_cal)
    biases = _corner_biases(prob, f, cal, sol.jacobian, factor, cov_cal)
    walks = None
    if factor is not None and isinstance(sol.jacobian, BlockJacobian):
        walks = WalkCovarianceJob(prob, sol.jacobian, factor, options.walk_in_background)
    factor = None
    r_imu = f[prob.n_cam : prob.n_cam + prob.n_imu].reshape(-1, 6)
    per_camera, rms_all, white = _camera_stats(prob, f, groups, options, biases)
    final_noise, noise_std = _final_noise(prob, noise, groups, options)
    res_cal = Calibration(cal.cameras, cal.imu, final_noise, cal.camera_std, cal.imu_std, noise_std, {})
    return RefineResult(
        res_cal,
        float(sol.cost),
        int(f.size),
        int(sol.x.size),
        iterations,
        sol.message,
        rms_all,
        prob.knots_per_second,
        float(np.mean(r_imu[:, :3] ** 2)),
        float(np.mean(r_imu[:, 3:] ** 2)),
        time.perf_counter() - t0,
        final_noise,
        noise_std,
        groups,
        passes,
        sum(v.corners_rejected for v in per_camera.values()),
        sum(v.corners for v in per_camera.values()),
        white,
        MotionPrior(*prob.motion_densities(sol.x)),
        per_camera,
        tuple(_rig(prob, vals, cov_cal)) if len(prob.cameras) > 1 else (),
        fixed_tests,
        None if inflation is None else _inflation_record(prob, inflation),
        tuple(held),
        refine_residuals(prob, f, walks),
    )


def _inflation_record(prob: RefineProblem, inflation: CovarianceInflation) -> SigmaInflation:
    """``window_s``, ``clusters``, ``probes`` and per calibration block (the refinement layout's
    keys) the largest factor its 1-sigma was multiplied by."""
    L, d = prob.cal_layout, inflation.sigma_factor
    factors = {b.key: float(np.max(d[L.tangent_slice(b.key)])) for b in L.blocks}
    return SigmaInflation(inflation.window_s, inflation.clusters, inflation.probes, factors)


def _calibration(prob: RefineProblem, filters: dict, templates: dict, vals: dict, cov: np.ndarray) -> Calibration:
    """Records of every camera (and the IMU, from the first) with 1-sigma: each camera's filter
    layout filled with the joint estimate and its part of the joint covariance."""
    cameras, camera_std, imu, imu_std = {}, {}, None, None
    for cam, filt in filters.items():
        L = filt.layout
        x = filt.x.copy()
        names = [n for n in L.names() if n in CALIBRATION_BLOCKS]
        for n in names:
            x[L.storage_slice(n)] = np.asarray(vals[block_key(cam, n)]).reshape(-1)
        P = np.zeros((L.tangent_size, L.tangent_size))
        idx, jdx = L.tangent_indices(names), prob.tangent_maps[cam]
        P[np.ix_(idx, idx)] = cov[np.ix_(jdx, jdx)]
        c = calibration_from_state(L, x, P, templates[cam], prob.gravity_m_s2, cam)
        cameras[cam], camera_std[cam] = c.cameras[cam], c.camera_std[cam]
        if imu is None:
            imu, imu_std = c.imu, c.imu_std
    return Calibration(cameras, imu, None, camera_std, imu_std)


def _rig(prob: RefineProblem, vals: dict, cov: np.ndarray):
    """``T_cn_cnm1`` of every consecutive camera pair with its 1-sigma (``rig.rig_links``)."""
    L = prob.cal_layout
    values, index = {}, {}
    for cam in prob.cameras:
        kR, kt = block_key(cam, "R_C_I"), block_key(cam, "t_C_I")
        values[cam] = (vals[kR], vals[kt])
        index[cam] = np.concatenate(
            [np.arange(L.tangent_size)[L.tangent_slice(k)] if k in L else np.full(3, -1) for k in (kR, kt)]
        )
    return rig_links(values, cov, index, prob.cameras)


def _corner_biases(prob: RefineProblem, f: np.ndarray, cal: Calibration, J, factor, cov_cal) -> dict:
    """Per camera the structure a detector bias leaves in its kept corners' residuals
    (``corner_bias``, about ``cal``'s principal point); a flagged bias's ``shift_sigma`` from the
    solution's factor, ``(JᵀJ)⁻¹ Jᵀ δ`` on the displacement whitened as the residual rows are,
    in the calibration's (inflated) 1-sigma."""
    out = {}
    sigma = np.sqrt(np.diag(cov_cal))
    usable = factor is not None and isinstance(J, BlockJacobian)
    for s in prob.sets:
        kept = np.flatnonzero(s.corner_keep > 0)
        rows = (s.row0 + 2 * kept[:, None] + np.arange(2)).ravel()

        def shift_of(delta_px, rows=rows, w=1.0 / s.sigma_px):
            v = np.zeros((J.n_rows, 1))
            v[rows, 0] = (delta_px * w).ravel()
            return factor.solve(transpose_times(J, v))[J.n_motion :, 0] / sigma

        e = -f[rows].reshape(-1, 2) * s.sigma_px  # observed minus model
        intr = cal.cameras[s.camera].intrinsics
        args = (e, s.uv[kept], s.corner_frame[kept], s.corner_tag[kept], intr[-2:])
        out[s.camera] = corner_bias(*args, shift_of if usable else None)
    return out


def _camera_stats(prob: RefineProblem, f: np.ndarray, groups: dict, options: RefineOptions, biases: dict):
    """Per camera: reprojection RMS of the kept corners, frame whiteness, corners kept and
    rejected, the final corner noise, the corner-bias record (``biases``, :func:`_corner_biases`);
    and the RMS and whiteness over all cameras."""
    per, sq, n_all, w_sum, w_frames = {}, 0.0, 0, 0.0, 0
    for s in prob.sets:
        r = f[s.row0 : s.row0 + s.n_rows]
        kept = s.corner_keep > 0
        e = r.reshape(-1, 2)[kept] * s.sigma_px
        white, frames = s.frame_whiteness(r)
        g = groups.get(corner_group(s.camera, prob.cameras))
        vce = "corners" in _vce_groups(options) and g is not None
        per[s.camera] = CameraFit(
            corner_bias=biases[s.camera],
            reprojection_rms_px=float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
            frame_whiteness=white,
            corners=int(kept.size),
            corners_rejected=int(np.sum(~kept)),
            pixel_noise_std_px=float(s.sigma_px * (g.factor if vce else 1.0)),
            pixel_noise_std_px_std=float(s.sigma_px * g.factor * g.relative_std) if vce else None,
        )
        sq, n_all = sq + float(np.sum(e**2)), n_all + e.size
        if np.isfinite(white):
            w_sum, w_frames = w_sum + white * frames, w_frames + frames
    white_all = w_sum / w_frames if w_frames else float("nan")
    return per, float(np.sqrt(sq / max(n_all, 1))), white_all


def _final_noise(prob: RefineProblem, noise: NoiseParams, groups: dict, options: RefineOptions):
    """The densities at the final solution (``σ · √chi2``, within ``reweight_tol`` of the weights it
    was solved with) and their 1-sigma; the corner noise is the first camera's."""
    vce = _vce_groups(options)
    first = prob.sets[0]
    g_c = corner_group(first.camera, prob.cameras)
    est = {g: (groups[g].factor if g in vce and g in groups else 1.0) for g in ("gyro", "accel")}
    est["corners"] = groups[g_c].factor if "corners" in vce and g_c in groups else 1.0
    final = replace(
        noise,
        accel_noise_density=prob.sigma_a * est["accel"] / np.sqrt(prob.rate),
        gyro_noise_density=prob.sigma_g * est["gyro"] / np.sqrt(prob.rate),
        pixel_noise_std_px=first.sigma_px * est["corners"],
    )
    names = {"accel": "accel_noise_density", "gyro": "gyro_noise_density", "corners": "pixel_noise_std_px"}
    std = {}
    for g in vce:
        key = g_c if g == "corners" else g
        if key in groups:
            std[names[g]] = getattr(final, names[g]) * groups[key].relative_std
    return final, std


def _information_factor(information: NormalSystem) -> BandedBorderFactor:
    """The information's factor - for the redundancy traces and the calibration covariance -
    with a ridge of 1e-9 of the mean motion diagonal on the motion block: a spline control point
    that no measurement reaches (at the recording's ends) has a zero pivot, with which the
    Cholesky either fails ("not positive definite" although every calibration parameter is
    excited) or the traces pick up ``H⁻¹`` along that null direction. The ridge changes every determined direction by less than 1e-9 relative and leaves
    the calibration border alone, so an unobservable calibration parameter still fails."""
    ridge = np.r_[
        np.full(information.m, 1e-9 * float(np.mean(information.ab[-1]))),
        np.zeros(information.shape[0] - information.m),
    ]
    return BandedBorderFactor.from_system(information, ridge)


_MAX_HOLDS = 12  # directions held before an information that stays singular is our bug


def _calibration_covariance(factor: BandedBorderFactor | None) -> np.ndarray | None:
    """The calibration block of the inverse information, or None if there is no factor or its
    diagonal is not finite and positive (a direction the data do not determine)."""
    cov = None if factor is None else factor.border_covariance()
    if cov is None or not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
        return None
    return 0.5 * (cov + cov.T)


def _free_directions(prob: RefineProblem, sol, factor: BandedBorderFactor | None) -> list[NullDirection]:
    """The calibration directions the information at ``sol`` leaves free
    (``observability.null_directions`` of its border Schur complement)."""
    if factor is not None:
        S = factor.schur
    else:
        try:
            S = _information_factor(sol.information).schur
        except SingularBorder as e:
            S = e.schur
        except np.linalg.LinAlgError:
            raise EstimationError(
                "refinement: the trajectory itself is not determined by the data (the motion block of the "
                "information is singular); a gap without IMU samples?"
            ) from None
    return null_directions(S, tangent_names(prob.cal_layout))


def _first_iterations(options: RefineOptions) -> int:
    """LM steps of the first solve. When reweighting passes follow (variance components or
    outlier rejection), its weights are the starting guess's and the passes change them, so
    converging it is wasted work: ``first_iterations`` steps, after which every pass takes its
    own and the last solve runs to convergence (:func:`_reweight`). Without passes it is the
    only solve: ``max_iterations``."""
    passes = options.max_reweightings > 0 and (_vce_groups(options) or options.outlier_chi2 > 0)
    return min(options.first_iterations, options.max_iterations) if passes else options.max_iterations


def _vce_groups(options: RefineOptions) -> tuple[str, ...]:
    """The groups whose noise is re-estimated: VCE needs the plain sum of squares (with a robust
    loss the residuals' weights are not the noise's)."""
    return tuple(options.variance_components) if options.loss == "linear" else ()


def _inliers(e2_px: np.ndarray, sigma_px: float, chi2: float) -> np.ndarray:
    """1 for the corners with ``|r|² <= chi2 · σ²``, else 0; ``σ`` is ``sigma_px`` or, while the
    fit still moves, the residuals' own robust spread ``1.4826 · median(|r| / √2)`` if larger."""
    robust = 1.4826 * float(np.median(np.sqrt(0.5 * e2_px)))
    return (e2_px <= chi2 * max(sigma_px, robust) ** 2).astype(float)


def _reweighted_start(prob: RefineProblem, sol, sigma_px: list, keep: list, imu_step: dict):
    """The Jacobian at ``sol.x`` under a pass's new weights, from ``sol``'s by reweighting its
    rows (:meth:`BlockJacobian.reweighted`): a corner's rows are ``e · keep / σ_px``, an IMU
    sample's ``e / σ`` (``σ`` times ``imu_step``) - the Jacobian the next solve would otherwise
    evaluate first. None when it is not in row blocks. ``sol.jacobian`` is reweighted in place
    (one copy of ``J`` in memory, not two) and must not be used afterwards."""
    if not isinstance(sol.jacobian, BlockJacobian):
        return None
    scales, masks = {}, {}
    for s, sp, k in zip(prob.sets, sigma_px, keep):
        g = corner_group(s.camera, prob.cameras)
        scales[g], masks[g] = s.sigma_px / sp, k
    for g, st in imu_step.items():
        scales[g] = 1.0 / st
    return sol.jacobian.reweighted(scales, masks)


def _reweight(prob: RefineProblem, sol, solve, options: RefineOptions):
    """Variance components and outlier rejection, iterated with warm-started solves.

    Each pass: (1) factor the information at the current solution; (2) every group's
    ``chi2 = f_kᵀ f_k / ρ_k`` (``variance_components``; ``corners`` stands for every camera's
    corner group); (3) if every chi2 is within ``reweight_tol`` of 1 and at most 0.1 % of the
    corners change side of the outlier threshold, stop - after one full solve if the last one
    was cut short, so the solution, its weights and its covariance belong together; (4)
    otherwise scale each group's σ by ``√chi2`` (VCE; at most ``max_weight_step`` per pass, so
    a trajectory that starts far off is fitted before a group it misfits is written off as
    noisy), drop the corners whose ``|r|²/σ_px²`` exceeds ``outlier_chi2`` (re-admitting those
    back inside), and take ``reweight_iterations`` Levenberg-Marquardt steps from the current
    solution (the weights still move, so converging each pass fully would be wasted work).
    Returns ``(solution, factor, groups, passes, LM iterations in all)``."""
    vce = set(_vce_groups(options))
    cgroup = {s.camera: corner_group(s.camera, prob.cameras) for s in prob.sets}
    vce_groups = {g for g in vce if g != "corners"} | (set(cgroup.values()) if "corners" in vce else set())
    iterations, passes = sol.iterations, 0
    while True:
        try:
            factor = _information_factor(sol.information)
        except np.linalg.LinAlgError:
            return sol, None, {}, passes, iterations
        sol = replace(sol, information=None)  # the factor holds what is needed of it (18 MB on the fisheye stand-in)
        traces = exact_traces(sol.jacobian.group_systems(sol.fun), factor)
        groups = group_variances(sol.fun, None, prob.group_rows(), factor.solve, traces=traces)
        step = {
            k: float(np.clip(g.factor, 1.0 / options.max_weight_step, options.max_weight_step))
            for k, g in groups.items()
        }
        sigma_px = [s.sigma_px * (step[cgroup[s.camera]] if "corners" in vce else 1.0) for s in prob.sets]
        keep = [s.corner_keep for s in prob.sets]
        if options.outlier_chi2 > 0:
            keep = [
                _inliers(e2 * s.sigma_px**2, sp, options.outlier_chi2)
                for s, e2, sp in zip(prob.sets, prob.corner_chi2(sol.x), sigma_px)
            ]
        changed = sum(int(np.sum(k != s.corner_keep)) for k, s in zip(keep, prob.sets))
        n_corners = sum(k.size for k in keep)
        settled = (
            all(abs(groups[g].chi2 - 1.0) < options.reweight_tol for g in vce_groups) and changed <= 1e-3 * n_corners
        )
        if settled and not sol.converged:
            x, jac0 = sol.x, [sol.jacobian]
            sol = factor = None  # the solve holds the only reference to the Jacobian
            sol = solve(x, jac0=jac0)
            iterations += sol.iterations
            continue
        if settled or passes >= options.max_reweightings:
            return sol, factor, groups, passes, iterations
        imu_step = {g: step[g] for g in ("gyro", "accel") if g in vce}
        start, x = _reweighted_start(prob, sol, sigma_px, keep, imu_step), sol.x
        sol = factor = None  # free the superseded Jacobian and factor before the solve
        start = None if start is None else [start]  # the solve holds the only reference
        for s, sp, k in zip(prob.sets, sigma_px, keep):
            s.sigma_px, s.corner_keep = sp, k
        if "gyro" in vce:
            prob.sigma_g *= step["gyro"]
        if "accel" in vce:
            prob.sigma_a *= step["accel"]
        sol = solve(
            x, options.reweight_iterations if passes + 1 < options.max_reweightings else options.max_iterations, start
        )
        iterations += sol.iterations
        passes += 1
