"""The calibration pipeline: from a recording and a starting guess to a :class:`Calibration`.

Stages: noise identification (each evaluation a whole filter run, in parallel) or fixed noise
-> calibration filter (UKF) at that noise -> batch refinement (on by default). Pure: reads nothing, writes
nothing; the CLI does I/O and reporting around it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from graycal.data.recording import Recording
from graycal.errors import GraycalError, InputError
from graycal.estimate.batch.refine import refine
from graycal.estimate.batch.residuals import RefineResiduals
from graycal.estimate.diagnostics import (
    FilterEstimate,
    RefinementDiagnostics,
    SigmaInflation,
    noise_record,
)
from graycal.estimate.filter.calib_filter import FilterOptions, FilterResult, run_calibration_filter
from graycal.estimate.filter.motion_init import PLANAR_TOLERANCE
from graycal.estimate.filter_stage import FilterStage, filter_stage, select_initial_camera
from graycal.estimate.options import CalibrateOptions
from graycal.estimate.random_walk import RandomWalkEstimate, imu_random_walks, with_random_walk_estimates
from graycal.estimate.run_record import InitialisationRecord, RefinementCheck, RunDiagnostics, run_of
from graycal.estimate.run_warnings import corner_bias_notes, inflation_warnings, initial_guess_warnings, result_warnings
from graycal.estimate.self_check import SelfCheckOptions, held_notes, self_check, stage_disagreement
from graycal.estimate.state.calibration_blocks import (
    CALIBRATION_BLOCKS,
    INITIALISATION_HOLDS,
    PriorSigmas,
    prior_sigma_vector,
    values_from_calibration,
    widened_sigma,
)
from graycal.models.params import Calibration, CameraCalibration, NoiseParams

if TYPE_CHECKING:
    from graycal.estimate.init.initialize import DelayCandidate, InitResult


def checked_corners(rec: Recording, camera: str, resolution: tuple[int, int] | None) -> tuple[Recording, list[str]]:
    """The recording with ``camera``'s corners checked: object points that are not a planar
    board in metres are an input error (a board wider than 10 m is in mm; the points must lie
    within ``PLANAR_TOLERANCE`` of its span off z = 0: a printed board, its corners released or not); corners outside the image (more than 2 px beyond
    its border) are dropped with a warning - a detector's or a file's mistake, not a measurement."""
    stream = rec.cameras[camera]
    obs = stream.corners
    if obs is None or obs.uv_px.shape[0] == 0:
        return rec, []
    span = float(np.max(np.ptp(obs.p_W_m[:, :2], axis=0)))
    if span > 10.0:
        raise InputError(
            f"{rec.source} ({camera} corners)",
            f"the target's points span {span:.3g} along the board: "
            "object points must be in metres (these look like mm)",
        )
    if float(np.max(np.abs(obs.p_W_m[:, 2]))) > PLANAR_TOLERANCE * max(span, 1e-3):
        raise InputError(
            f"{rec.source} ({camera} corners)", "object points are not on the plane z = 0 of the target frame"
        )
    warnings = []
    if resolution is not None:
        w, h = resolution
        uv = obs.uv_px
        inside = (uv[:, 0] >= -2.0) & (uv[:, 0] <= w + 2.0) & (uv[:, 1] >= -2.0) & (uv[:, 1] <= h + 2.0)
        if not inside.all():
            n = int(np.sum(~inside))
            warnings.append(f"{n} corner(s) of {camera} lie outside the {w}x{h} image and were dropped")
            cams = dict(rec.cameras)
            cams[camera] = replace(stream, corners=obs.select(inside))
            rec = replace(rec, cameras=cams)
    return rec, warnings


@dataclass(frozen=True, eq=False)
class Prepared:
    """One camera's initialisation: the recording with its corners checked, the starting guess
    (from the data, or ``--initial``), the options with the data's priors, the warnings."""

    rec: Recording
    start: Calibration
    options: CalibrateOptions
    warnings: list
    init: InitResult
    runtime_s: float
    from_data: bool


def prepare(
    rec: Recording, options: CalibrateOptions, initial: Calibration | None = None, camera_model: str | None = None
) -> Prepared:
    """Initialise ``options.camera`` from the data (or check ``initial`` against it)."""
    from graycal.estimate.init.initialize import InitOptions, initialize

    stream = rec.camera(options.camera)
    model = camera_model or (
        initial.cameras[options.camera].camera_model
        if initial is not None and options.camera in initial.cameras
        else None
    )
    model = model or stream.camera_model or "pinhole-radtan"
    t0 = time.perf_counter()
    rec, corner_warnings = checked_corners(rec, options.camera, stream.resolution)
    held = tuple(b for b in (options.fixed or ()) if b in INITIALISATION_HOLDS)
    init = initialize(rec, options.camera, model, stream.resolution, InitOptions(fixed=held))
    warnings = corner_warnings + list(init.warnings)
    if initial is None:
        start, opts = init.calibration, options.with_priors(init.priors)
    elif _from_cameras_only(initial):
        start, opts = _with_camera_intrinsics(init, initial, options)
    else:
        start, opts = initial, options
        given = select_initial_camera(initial, options.camera)
        data = init.calibration.cameras[options.camera]
        warnings += initial_guess_warnings(given, data, init)
    return Prepared(rec, start, opts, warnings, init, time.perf_counter() - t0, initial is None)


def _from_cameras_only(cal: Calibration) -> bool:
    """Whether ``cal`` is a cameras-only calibration (``graycal calibrate-cameras``; read back
    from its file, or the record of a run in this process)."""
    d = cal.diagnostics
    return (d.get("mode") if isinstance(d, dict) else getattr(d, "mode", None)) == "cameras only"


def _with_camera_intrinsics(init, initial: Calibration, options: CalibrateOptions):
    """The data's start with a cameras-only calibration's intrinsics and distortion (``graycal
    calibrate-cameras``; its extrinsics relate the cameras, not the IMU, so they are not used)
    and priors of 3x their 1-sigma (floored at 1e-4 relative focal, 0.3 px, 1e-3)."""
    cam = options.camera
    given = select_initial_camera(initial, cam)
    data = init.calibration.cameras[cam]
    if given.camera_model != data.camera_model or tuple(given.resolution) != tuple(data.resolution):
        raise InputError("initial", f"{cam}: the cameras-only calibration is for another camera model or resolution")
    s = initial.camera_std.get(cam)
    k = len(given.intrinsics) - 2
    priors = init.priors
    if s is not None:
        priors = replace(
            priors,
            focal_rel=widened_sigma(s.intrinsics[:k], 1e-4 * given.intrinsics[0]) / given.intrinsics[0],
            principal_point_px=widened_sigma(s.intrinsics[k:], 0.3),
            distortion=widened_sigma(s.distortion, 1e-3),
        )
    camera = replace(data, intrinsics=np.asarray(given.intrinsics), distortion=np.asarray(given.distortion))
    start = replace(init.calibration, cameras={cam: camera})
    return start, options.with_priors(priors)


def calibrate(
    rec: Recording,
    options: CalibrateOptions = CalibrateOptions(),
    initial: Calibration | None = None,
    camera_model: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Calibration, FilterResult]:
    """The whole pipeline: initialise from the data (or check ``initial`` against it), then
    noise identification / filter / refinement as in :func:`calibrate_from_initial`."""
    out = calibrate_camera(rec, options, initial, camera_model, progress)
    return out.calibration, out.filter


@dataclass(frozen=True, eq=False)
class CameraOutcome:
    """One camera's run: its calibration record, its filter run and the final refinement's
    residuals (None without a refinement)."""

    camera: str
    calibration: Calibration
    filter: FilterResult
    residuals: RefineResiduals | None = None


def calibrate_camera(
    rec: Recording,
    options: CalibrateOptions = CalibrateOptions(),
    initial: Calibration | None = None,
    camera_model: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> CameraOutcome:
    """:func:`calibrate` with every record of the run (:class:`CameraOutcome`)."""
    p = prepare(rec, options, initial, camera_model)
    out = _calibrate_from_initial(p.rec, p.start, p.options, progress)
    return replace(out, calibration=with_initialisation(p, out.calibration))


def with_initialisation(p: Prepared, cal: Calibration) -> Calibration:
    """``cal`` with the initialisation's warnings, timing and record in its diagnostics, and
    the self-check of ``p.options.camera``."""
    init, camera = p.init, p.options.camera
    run = run_of(cal)
    start = init.calibration.cameras[camera]
    record = InitialisationRecord(
        from_data=p.from_data,
        timeshift_cam_imu_s=start.timeshift_cam_imu_s,
        T_cam_imu=start.T_C_I,
        intrinsics_rms_px=init.intrinsics_rms_px,
        rotation_rms_deg=np.asarray(init.rotation_rms_deg),
        frames_with_target=init.frames_with_target,
        correlation_lag_s=init.correlation_lag_s[:: max(1, init.correlation_lag_s.size // 400)],
        correlation=init.correlation[:: max(1, init.correlation.size // 400)],
        time_search_s=init.time_search_s,
        delay_candidates=_candidates_at_result(p, cal),
        rotation_fit=init.rotation_fit,
    )
    run = replace(
        run,
        warnings=tuple(p.warnings) + run.warnings,
        timings_s=run.timings_s | {"initialisation_s": p.runtime_s},
        initialisation=record,
    )
    return with_self_check(replace(cal, diagnostics=run), camera, p.options.self_check)


def with_self_check(cal: Calibration, camera: str, options: SelfCheckOptions) -> Calibration:
    """``cal`` with the self-check of ``camera`` in its run record."""
    return replace(cal, diagnostics=replace(run_of(cal), self_check=self_check(cal, camera, options)))


def _candidates_at_result(p: Prepared, cal: Calibration) -> tuple[DelayCandidate, ...]:
    """The initialisation's delay candidates, where there are several each with
    ``residual_at_result``: the gyro model's residual at that delay with the result's rotation
    and gyro intrinsics held (``InitResult.gyro_residual``), and ``at_result`` marking the one
    the result's delay sits at (its middle row's time, as the candidates are found)."""
    cands = p.init.delay_candidates
    cam = cal.cameras.get(p.options.camera)
    if len(cands) < 2 or cam is None:
        return cands
    mid = cam.timeshift_cam_imu_s + 0.5 * cam.resolution[1] * cam.line_delay_s
    near = int(np.argmin([abs(c.timeshift_s - mid) for c in cands]))
    return tuple(
        replace(
            c,
            residual_at_result=p.init.gyro_residual(p.rec.imu, cam.R_C_I, cal.imu.gyroscope, c.timeshift_s),
            at_result=i == near,
        )
        for i, c in enumerate(cands)
    )


def refinement_prior(
    result: FilterResult, cam0: CameraCalibration, initial: Calibration, priors: PriorSigmas
) -> tuple[dict, np.ndarray]:
    """The filter's own prior on the calibration blocks: starting values and tangent 1-sigma
    (none on the gravity direction, which the filter initialises from the data)."""
    values = values_from_calibration(cam0, initial.imu)
    names = [n for n in result.layout.names() if n in CALIBRATION_BLOCKS]
    sigma = prior_sigma_vector(result.layout, values, priors)
    if "gravity_dir" in result.layout:  # the filter starts gravity from the data (motion_init), not from the guess
        sigma[result.layout.tangent_slice("gravity_dir")] = np.inf
    return values, sigma[result.layout.tangent_indices(names)]


def calibrate_from_initial(
    rec: Recording,
    initial: Calibration,
    options: CalibrateOptions = CalibrateOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Calibration, FilterResult]:
    """Run the pipeline on one camera-IMU pair from a starting guess, with its self-check."""
    out = calibrate_camera_from_initial(rec, initial, options, progress)
    return out.calibration, out.filter


def calibrate_camera_from_initial(
    rec: Recording,
    initial: Calibration,
    options: CalibrateOptions = CalibrateOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> CameraOutcome:
    """:func:`calibrate_from_initial` with every record of the run (:class:`CameraOutcome`)."""
    out = _calibrate_from_initial(rec, initial, options, progress)
    return replace(out, calibration=with_self_check(out.calibration, options.camera, options.self_check))


def noise_mode(identify_noise: bool, groups: set[str]) -> str:
    if {"gyro", "accel"} <= groups:
        return "variance components" + (" (after filter-likelihood identification)" if identify_noise else "")
    if groups == {"corners"}:
        return "fixed IMU densities, corner noise from variance components"
    return f"variance components of {', '.join(sorted(groups))}"


def _filter_at_identified_weights(
    rec, options: CalibrateOptions, cam0, initial: Calibration, fopts: FilterOptions, rr
) -> FilterEstimate | str:
    """The independent estimate the self-check compares the refinement with: the filter again,
    from the same start, at the weights the refinement identified (its noise densities and the
    motion densities of its trajectory). Returns its estimate, or the error that stopped it."""
    motion = rr.motion.clipped()
    try:
        cal = run_calibration_filter(
            rec, options.camera, cam0, initial.imu, rr.noise, replace(fopts, motion=motion)
        ).calibration
    except GraycalError as e:
        return str(e)
    weights = {"snap_density": motion.snap_density, "angular_snap_density": motion.angular_snap_density}
    return FilterEstimate.of(cal, noise="variance components", motion=weights)


def _refinement_record(
    rr, cal: Calibration, options: CalibrateOptions, noise_std: dict, check: FilterEstimate | None, camera=None
) -> RefinementDiagnostics:
    """Diagnostics of the refinement ``rr`` started from the filter's ``cal`` (the filter's own
    estimate and noise kept beside it; ``check``: the filter re-run at the identified weights).
    ``camera``: that camera's corner numbers and groups only (a joint refinement of several)."""
    groups = rr.groups or {}
    rms, white, n_corners, rejected = rr.reprojection_rms_px, rr.frame_whiteness, rr.n_corners, rr.corners_rejected
    cam = camera or options.camera
    if camera is not None:
        pc = rr.per_camera[camera]
        rms, white, n_corners, rejected = pc.reprojection_rms_px, pc.frame_whiteness, pc.corners, pc.corners_rejected
        groups = {k: g for k, g in groups.items() if not k.startswith("corners/") or k == f"corners/{camera}"}
    fit = (rr.per_camera or {}).get(cam)
    return RefinementDiagnostics(
        filter_estimate=FilterEstimate.of(cal),
        filter_check_estimate=check,
        refine_cost=rr.cost,
        refine_chi2_per_dof=2.0 * rr.cost / max(rr.n_residuals - rr.n_variables, 1),
        refine_iterations=rr.iterations,
        refine_status=rr.message,
        refine_loss=options.refine.loss,
        reprojection_rms_px=rms,
        refine_variables=rr.n_variables,
        refine_residuals=rr.n_residuals,
        refine_imu_chi2_per_sample=rr.imu_chi2_per_sample,
        refine_gyro_chi2_per_axis=rr.gyro_chi2_per_axis,
        refine_accel_chi2_per_axis=rr.accel_chi2_per_axis,
        refine_knots_per_second=rr.knots_per_second,
        refine_groups=dict(groups),
        refine_frame_whiteness=white,
        refine_reweightings=rr.reweightings,
        refine_corners_rejected=rejected,
        refine_corners=n_corners,
        noise_variance_components=noise_record(rr.noise, rr.noise_std) if rr.noise_std else None,
        noise_filter=noise_record(cal.noise, noise_std),
        fixed_block_checks=tuple(t for t in rr.fixed_tests if camera is None or t.camera == camera),
        refine_sigma_inflation=_inflation_of(rr.sigma_inflation, cam),
        refine_corner_bias=None if fit is None else fit.corner_bias,
        refine_held=tuple(d for d in rr.held if d.involves(cam)),
    )


def _inflation_of(record: SigmaInflation | None, camera: str) -> SigmaInflation | None:
    """The refinement's 1-sigma inflation record with ``camera``'s blocks (``(camera, name)``
    keys) and the shared ones, under the table's plain names."""
    if record is None:
        return None
    factors = {}
    for key, v in record.factors.items():
        cam, name = key if isinstance(key, tuple) else (None, key)
        if cam in (None, camera):
            factors[name] = v
    return replace(record, factors=factors)


def refinement_diagnostics(
    rec: Recording, st: FilterStage, initial: Calibration, rr, camera: str | None = None
) -> RefinementCheck:
    """The check filter at the refinement's weights and the refinement's record for one camera
    (``camera``: its numbers from a joint refinement's ``per_camera``), with the third filter
    run where both filter runs disagree with the refinement."""
    options = st.options
    t_check = time.perf_counter()
    check: FilterEstimate | str | None = None
    if rr.noise_std and {"gyro", "accel"} <= set(options.variance_components):
        check = _filter_at_identified_weights(rec, options, st.template, initial, st.fopts, rr)
    estimate = check if isinstance(check, FilterEstimate) else None
    record = _refinement_record(rr, st.result.calibration, options, st.noise_std, estimate, camera)
    out = RefinementCheck(record, filter_check_error=check if isinstance(check, str) else None)
    cam = camera or options.camera
    gaps = stage_disagreement(rr.calibration, cam, record.filter_estimate, estimate, options.self_check)
    if gaps:
        out = _filter_from_refined(rec, st, rr, cam, options.self_check, gaps, out)
    return replace(out, runtime_s=time.perf_counter() - t_check)


def _filter_from_refined(
    rec: Recording, st: FilterStage, rr, camera: str, o, gaps: list[str], out: RefinementCheck
) -> RefinementCheck:
    """The third filter run of the self-check (its item 5): from the refinement's answer, at its
    weights, with priors of 3 of its 1-sigma on the extrinsics and the delay (at least the
    self-check's absolute floors); ``out`` with its estimate, and a note if it stays."""
    cal, std = rr.calibration, rr.calibration.camera_std.get(camera)
    if std is None:
        return out
    priors = replace(
        st.fopts.priors,
        rotation_rad=widened_sigma(std.rotation_rad, np.deg2rad(o.stage_floor_rotation_deg)),
        translation_m=widened_sigma(std.translation_m, o.stage_floor_translation_m),
        timeshift_s=widened_sigma([std.timeshift_cam_imu_s], o.stage_floor_timeshift_s),
    )
    motion = rr.motion.clipped()
    fopts = replace(st.fopts, priors=priors, motion=motion)
    try:
        res = run_calibration_filter(rec, camera, cal.cameras[camera], cal.imu, rr.noise, fopts).calibration
    except GraycalError as e:
        return replace(out, filter_from_refined_error=str(e))
    estimate = FilterEstimate.of(res)
    out = replace(out, filter_from_refined=estimate)
    probe = Calibration(cal.cameras, cal.imu, cal.noise, cal.camera_std)
    if not stage_disagreement(probe, camera, estimate, None, o):
        out = replace(
            out,
            notes=(
                f"{gaps[0].split(':')[0]} from the data's start; a filter started from the refinement's answer stays "
                "with it, so the refinement is kept (the first filter runs did not converge on this motion)",
            ),
        )
    return out


def finish_stage(
    st: FilterStage,
    cal: Calibration,
    final_noise,
    noise_std: dict,
    run: RunDiagnostics,
) -> Calibration:
    """The result record of one camera: ``run`` with the total runtime and every stage's warnings."""
    corners_identified = "pixel_noise_std_px" in noise_std  # the refinement's corner weight replaced the filter's
    refinement = run.refinement
    notes = () if run.check is None else run.check.notes
    warnings = (
        list(st.restarts)
        + list(notes)
        + result_warnings(
            st.result,
            st.noise_identification,
            st.options.noise.start.pixel_noise_std_px,
            nis_warning=not corners_identified,
        )
        + inflation_warnings(None if refinement is None else refinement.refine_sigma_inflation)
        + corner_bias_notes(None if refinement is None else refinement.refine_corner_bias)
        + held_notes(() if refinement is None else refinement.refine_held)
    )
    run = replace(run, total_runtime_s=time.perf_counter() - st.t0, warnings=tuple(warnings))
    return Calibration(cal.cameras, cal.imu, final_noise, cal.camera_std, cal.imu_std, noise_std, run)


@dataclass(frozen=True, eq=False)
class RefinedCamera:
    """What a refinement gave one camera, alone (``stage="refinement"``) or in a rig (``"joint
    refinement"``): the camera's record (its camera, the IMU, their 1-sigma), the refinement's
    identified noise (None without variance components), a rig camera's own corner noise, its
    :func:`refinement_diagnostics` and the random walks of the IMU residuals."""

    stage: str
    runtime_s: float
    calibration: Calibration
    noise: NoiseParams | None
    noise_std: dict
    check: RefinementCheck
    walks: dict[str, RandomWalkEstimate]
    pixel_noise: tuple[float, float | None] | None = None  # (value, 1-sigma) of this camera's corners in a rig


def camera_record(rec: Recording, st: FilterStage, refined: RefinedCamera | None) -> Calibration:
    """One camera's result record from its filter stage and, when one ran, its refinement (the
    refined camera, IMU and noise replace the filter's; the filter's stay in the diagnostics)."""
    cal = st.result.calibration
    final_noise, noise_std = cal.noise, dict(st.noise_std)
    run = RunDiagnostics(
        filter=st.result.diagnostics,
        camera=st.options.camera,
        source=rec.source,
        noise_mode="identified" if st.noise_identification is not None else "fixed",
        noise_identification=st.noise_identification,
        filter_restarts=st.restarts,
        motion_prior_from_imu=st.motion_prior_from_imu,
        stages=(("noise_identification",) if st.options.filter_likelihood else ()) + ("filter",),
        timings_s=dict(st.timings),
    )
    if refined is not None:
        timings = {refined.stage.replace(" ", "_") + "_s": refined.runtime_s, "filter_check_s": refined.check.runtime_s}
        run = replace(run, stages=run.stages + (refined.stage,), check=refined.check, timings_s=run.timings_s | timings)
        cal = refined.calibration
        if refined.noise is not None:  # the final weights are the refinement's own (variance components)
            final_noise, noise_std = refined.noise, dict(refined.noise_std)
            run = replace(run, noise_mode=noise_mode(st.options.filter_likelihood, set(st.options.variance_components)))
        if refined.pixel_noise is not None:
            final_noise = replace(final_noise, pixel_noise_std_px=refined.pixel_noise[0])
            if refined.pixel_noise[1] is not None:
                noise_std["pixel_noise_std_px"] = refined.pixel_noise[1]
        final_noise, noise_std = with_random_walk_estimates(final_noise, noise_std, refined.walks)
        run = replace(run, random_walk_estimates=dict(refined.walks))
    return finish_stage(st, cal, final_noise, noise_std, run)


def _calibrate_from_initial(
    rec: Recording, initial: Calibration, options: CalibrateOptions, progress: Callable[[int, int], None] | None
) -> CameraOutcome:
    """:func:`calibrate_from_initial` without the self-check (the caller adds it last)."""
    st = filter_stage(rec, initial, options, progress)
    options, result = st.options, st.result
    if options.refine is None:
        return CameraOutcome(options.camera, camera_record(rec, st, None), result)
    prior = refinement_prior(result, st.template, initial, options.filter.priors)
    noise = result.calibration.noise
    rr = refine(rec, options.camera, result, noise, st.template, options.refine_options(), options.motion, prior=prior)
    refined = RefinedCamera(
        stage="refinement",
        runtime_s=rr.runtime_s,
        calibration=rr.calibration,
        noise=rr.noise if rr.noise_std else None,
        noise_std=rr.noise_std or {},
        check=refinement_diagnostics(rec, st, initial, rr),
        walks=imu_random_walks(rr.residuals.imu),
    )
    return CameraOutcome(options.camera, camera_record(rec, st, refined), result, rr.residuals)
