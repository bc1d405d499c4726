"""The self-check after every calibration: does the result look like a calibration of a real
camera and MEMS IMU that explains its own data? A failed check never hides the result (the
outputs are written) but turns the run's exit code into 3 and puts the reasons first.

Each check reads the result record (:class:`~graycal.models.params.Calibration` and its
run record, ``run_record.RunDiagnostics``) and nothing else; its threshold is a field of :class:`SelfCheckOptions`
(docs/method.md, "Self-check", lists them with the measurements behind them):

1. **IMU intrinsics plausible**: every scale factor in ``scale_range`` and every
   misalignment within ``±max_misalignment``, each up to 3 of its own 1-sigma (a gyro scale of
   0.7 is a wrong calibration, not a sensor; odd sensors widen the bounds).
2. **Noise plausible for a MEMS IMU**: densities inside ``accel_density_range`` /
   ``gyro_density_range``, corner noise below ``max_pixel_noise_px``, and no density at the
   noise search's bound.
3. **Residuals match their weights**: every refinement group's ``chi2 = f_kᵀ f_k / ρ_k``
   inside ``chi2_range`` (after variance components it is 1 unless they did not settle; with
   fixed noise it tests the given densities), the filter's camera NIS per degree of freedom
   (only where the answer is the filter's, ``--no-refine``: a refined answer is judged by its
   own groups, and a first filter pass that lags wild motion is no failure of it)
   below ``max_nis_per_dof``, the reprojection RMS below ``max_reprojection_rms_px``.
4. **Residuals white within a frame**: ``W = mean_f n_f |m_f|² / 2`` over frames, ``m_f`` the mean
   whitened corner residual of frame ``f`` (``W ≈ 1`` when the corners' errors are independent;
   a wrong delay, rotation or lens leaves a per-frame offset) below ``max_frame_whiteness``.
5. **Filter and refinement agree**: rotation, translation and time delay of the refinement
   within ``max_stage_sigmas`` of the combined 1-sigma, or within an absolute floor (half the
   accuracy a usable calibration needs: 0.5 deg, 20 mm, 2.5 ms), of at least one of two filter
   runs: the first (conservative starting weights, the default motion prior;
   ``diagnostics.filter_estimate``) and one at the weights the refinement identified (its noise
   densities and the motion densities of its trajectory; ``filter_check_estimate``). Each filter
   can be biased on some motions - the first lags hand-held rotation (EuRoC), the second is too
   stiff for smooth sinusoids (the gentle family) - but a refinement that neither confirms did not
   converge, unless a third filter run, started from the refinement's answer with priors of 3
   of its 1-sigma, stays with it (``filter_from_refined_estimate``): under wild motion both runs
   from the data's start can end tens of millimetres off while the refinement is right, and the
   disagreement is then a warning.
6. **Time delay determined**: not within ``delay_edge_margin_s`` of the initialisation's search
   bound, and no second delay candidate almost as good (``diagnostics.initialisation.
   delay_candidates``, ratio of gyro-model residuals below ``ambiguous_delay_ratio``) unless the
   result resolves them: with its rotation and gyro intrinsics held, the candidate it sits at
   explains the gyro better than each other one by that ratio (``residual_at_result``).
7. **No corner-detector bias that matters**: no flagged bin of ``diagnostics.refine_corner_bias``
   (per-tag scale by tag size, radial by image radius; ``estimate.corner_bias``) when the
   bias they describe moved a calibration parameter by more than 3 of its 1-sigma (to first
   order; below that they are warnings).
8. **Every parameter of interest determined**: no direction the refinement found free
   (``batch.observability``; ``diagnostics.refine_held``) involves a camera block - intrinsics,
   extrinsics, delays. One in the IMU's intrinsics or gravity alone is held at the start and
   noted as a warning: the camera-IMU answer does not depend on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from graycal.estimate.diagnostics import FilterEstimate, SelfCheck
from graycal.estimate.run_record import run_of
from graycal.geometry import so3
from graycal.models.params import Calibration, CameraStd

if TYPE_CHECKING:
    from graycal.estimate.batch.observability import NullDirection
    from graycal.estimate.init.initialize import DelayCandidate
    from graycal.estimate.run_record import RunDiagnostics


@dataclass(frozen=True)
class SelfCheckOptions:
    scale_range: tuple[float, float] = (0.9, 1.1)
    max_misalignment: float = 0.05
    accel_density_range: tuple[float, float] = (1e-5, 1.0)  # m/s^2/sqrt(Hz)
    gyro_density_range: tuple[float, float] = (1e-6, 0.05)  # rad/s/sqrt(Hz)
    max_pixel_noise_px: float = 3.0
    chi2_range: tuple[float, float] = (0.7, 1.4)
    max_nis_per_dof: float = 5.0
    max_reprojection_rms_px: float = 5.0
    max_frame_whiteness: float = 4.0
    max_stage_sigmas: float = 6.0
    stage_floor_rotation_deg: float = 0.5
    stage_floor_translation_m: float = 0.02
    stage_floor_timeshift_s: float = 2.5e-3
    delay_edge_margin_s: float = 0.02
    ambiguous_delay_ratio: float = 1.15
    fixed_block_p_value: float = 1e-4  # a fixed camera block whose score test falls below this contradicts the data
    # ... and matters if freeing it would move the extrinsics or the delay by more than these
    fixed_shift_rotation_deg: float = 0.05
    fixed_shift_translation_mm: float = 1.0
    fixed_shift_timeshift_ms: float = 0.2
    fixed_shift_sigmas: float = 0.5  # ... and by more than this many of the estimate's own 1-sigma


def _imu_reasons(cal: Calibration, o: SelfCheckOptions) -> list[str]:
    """A scale or misalignment beyond its bound by more than 3 of its own 1-sigma (a true value
    at the bound - the reference simulation's scale 1.1 - is not a failure)."""
    out = []
    lo, hi = o.scale_range
    stds = cal.imu_std
    for name, attr in (("gyro", "gyroscope"), ("accelerometer", "accelerometer")):
        triad = getattr(cal.imu, attr)
        std = getattr(stds, attr) if stds is not None else None
        s, m = np.asarray(triad.scale, dtype=float), np.asarray(triad.misalignment, dtype=float)
        ss = (
            np.nan_to_num(np.asarray(std.scale, dtype=float), nan=0.0)
            if std is not None and std.scale is not None
            else np.zeros(3)
        )
        sm = (
            np.nan_to_num(np.asarray(std.misalignment, dtype=float), nan=0.0)
            if std is not None and std.misalignment is not None
            else np.zeros(3)
        )
        if np.any((s < lo - 3 * ss) | (s > hi + 3 * ss)) or not np.all(np.isfinite(s)):
            out.append(
                f"{name} scale factors {np.round(s, 3).tolist()} outside [{lo:g}, {hi:g}]: not a plausible MEMS {name} "
                "(a wrong time delay, rotation or noise weight usually causes this)"
            )
        if np.any(np.abs(m) > o.max_misalignment + 3 * sm) or not np.all(np.isfinite(m)):
            out.append(f"{name} misalignment {np.round(m, 3).tolist()} beyond +-{o.max_misalignment:g}")
    return out


def _noise_reasons(cal: Calibration, d: RunDiagnostics, o: SelfCheckOptions) -> list[str]:
    out: list[str] = []
    n = cal.noise
    if n is None:
        return out
    for label, v, (lo, hi), unit in (
        ("accelerometer noise density", n.accel_noise_density, o.accel_density_range, "m/s^2/sqrt(Hz)"),
        ("gyro noise density", n.gyro_noise_density, o.gyro_density_range, "rad/s/sqrt(Hz)"),
    ):
        if not (lo <= v <= hi):
            out.append(f"{label} {v:.3g} {unit} outside the MEMS range [{lo:g}, {hi:g}]")
    if not (n.pixel_noise_std_px <= o.max_pixel_noise_px):
        out.append(
            f"corner noise {n.pixel_noise_std_px:.3g} px above {o.max_pixel_noise_px:g} px: the model does not explain the corners"
        )
    for name in d.noise_at_bound:
        out.append(f"the noise search ended at its bound for {name}")
    return out


def _residual_reasons(d: RunDiagnostics, o: SelfCheckOptions) -> list[str]:
    out = []
    lo, hi = o.chi2_range
    refinement = d.refinement
    groups = {} if refinement is None else refinement.refine_groups
    for name, g in groups.items():
        if not (lo <= g.chi2 <= hi):
            out.append(
                f"refinement {name} residuals have chi2 per redundancy {g.chi2:.3g} outside [{lo:g}, {hi:g}]: their noise weights do not fit"
            )
    nis = d.filter.nis_mean
    refined = bool(groups)  # the answer is the refinement's, judged by its own groups
    if not refined and nis is not None and np.isfinite(nis) and nis > o.max_nis_per_dof:
        out.append(f"filter camera NIS per degree of freedom {nis:.3g} above {o.max_nis_per_dof:g}")
    rms = d.reprojection_rms_px
    if rms is not None and not (rms <= o.max_reprojection_rms_px):
        out.append(f"reprojection RMS {rms:.3g} px above {o.max_reprojection_rms_px:g} px")
    w = None if refinement is None else refinement.refine_frame_whiteness
    if w is not None and not (w <= o.max_frame_whiteness):
        out.append(
            f"corner residuals are correlated within frames (whiteness {w:.3g}, expected ~1, limit {o.max_frame_whiteness:g}): "
            "a per-frame offset the model does not explain (time delay, rotation, lens or a wrong corner order)"
        )
    return out


def _stage_gaps(cal: Calibration, camera: str, fe: FilterEstimate | None, o: SelfCheckOptions) -> list[str]:
    """Reasons for one filter estimate ``fe``: a gap beyond ``max_stage_sigmas`` of the combined
    1-sigma ``√(σ_filter² + σ_refined²)`` and beyond the absolute floor."""
    if fe is None:
        return []
    f = fe.cameras.get(camera)
    std = cal.camera_std.get(camera)
    if f is None or std is None or camera not in cal.cameras:
        return []
    fs = fe.std.get(camera) or CameraStd()
    c = cal.cameras[camera]
    out = []
    checks = (
        (
            "rotation",
            float(np.linalg.norm(so3.boxminus(f.R_C_I, c.R_C_I))),
            std.rotation_rad,
            fs.rotation_rad,
            np.deg2rad(o.stage_floor_rotation_deg),
            np.rad2deg,
            "deg",
        ),
        (
            "translation",
            float(np.linalg.norm(f.t_C_I - c.t_C_I)),
            std.translation_m,
            fs.translation_m,
            o.stage_floor_translation_m,
            lambda x: 1e3 * x,
            "mm",
        ),
        (
            "time delay",
            abs(float(f.timeshift_cam_imu_s) - c.timeshift_cam_imu_s),
            std.timeshift_cam_imu_s,
            fs.timeshift_cam_imu_s,
            o.stage_floor_timeshift_s,
            lambda x: 1e3 * x,
            "ms",
        ),
    )
    for name, diff, sigma, sigma_f, floor, show, unit in checks:
        if sigma is None:
            continue
        s2 = float(np.sum(np.nan_to_num(np.atleast_1d(np.asarray(sigma, dtype=float))) ** 2))
        if sigma_f is not None:
            s2 += float(np.sum(np.nan_to_num(np.atleast_1d(np.asarray(sigma_f, dtype=float))) ** 2))
        s = float(np.sqrt(s2))
        if diff > floor and s > 0 and diff > o.max_stage_sigmas * s:
            out.append(
                f"filter and refinement disagree on the {name} by {show(diff):.3g} {unit} ({diff / s:.0f} sigma): one of them did not converge"
            )
    return out


def stage_disagreement(
    cal: Calibration, camera: str, first: FilterEstimate | None, check: FilterEstimate | None, o: SelfCheckOptions
) -> list[str]:
    """The refinement against the filter runs from the data's start: the first one (conservative
    starting weights) and the one at the weights the refinement identified (``check``). Either
    agreeing is enough - each can be biased on some motions (module docstring) - so there are
    reasons only where both disagree (or one disagrees and the other failed)."""
    gaps = _stage_gaps(cal, camera, first, o)
    if not gaps:
        return []
    if check is not None and not _stage_gaps(cal, camera, check, o):
        return []
    return gaps  # the second run disagrees too, or failed (diagnostics.filter_check_error)


def _stage_reasons(cal: Calibration, camera: str, d: RunDiagnostics, o: SelfCheckOptions) -> list[str]:
    """:func:`stage_disagreement`, unless a filter started from the refinement's own answer
    (``diagnostics.filter_from_refined_estimate``, run by the pipeline only where both runs
    disagree) stays with it: then the refinement is a fixed point of the filter too, and the
    runs from the data's start did not converge on this motion (a note, not a failure)."""
    r = d.refinement
    if r is None or d.check is None:
        return []
    reasons = stage_disagreement(cal, camera, r.filter_estimate, r.filter_check_estimate, o)
    third = d.check.filter_from_refined
    if reasons and third is not None and not _stage_gaps(cal, camera, third, o):
        return []
    return reasons


def _delay_reasons(d: RunDiagnostics, o: SelfCheckOptions) -> list[str]:
    init = d.initialisation
    if init is None:
        return []
    out = []
    bound, dt = init.time_search_s, init.timeshift_cam_imu_s
    if abs(dt) > bound - o.delay_edge_margin_s:
        out.append(
            f"the initial time delay {dt * 1e3:.0f} ms is at the edge of the search range (+-{bound * 1e3:.0f} ms)"
        )
    cands = init.delay_candidates
    if _delay_resolved(cands, o):
        return out
    if len(cands) >= 2 and cands[1].residual < o.ambiguous_delay_ratio * cands[0].residual:
        out.append(
            f"two time delays explain the gyro almost equally well ({cands[0].timeshift_s * 1e3:.1f} ms and "
            f"{cands[1].timeshift_s * 1e3:.1f} ms): the motion is too periodic to tell them apart"
        )
    return out


def _delay_resolved(cands: tuple[DelayCandidate, ...], o: SelfCheckOptions) -> bool:
    """Whether the result tells its delay from the other candidates: with the result's rotation
    and gyro intrinsics held, the candidate it sits at explains the gyro better than every other
    by more than ``ambiguous_delay_ratio`` (a free linear fit can match a periodic motion at a
    shifted delay; the calibrated model cannot)."""
    at = [c for c in cands if c.at_result]
    if len(cands) < 2 or len(at) != 1:
        return False
    best = at[0].residual_at_result
    if best is None or not np.isfinite(best):
        return False
    return all((c.residual_at_result or 0.0) >= o.ambiguous_delay_ratio * best for c in cands if c is not at[0])


def _fixed_reasons(cal: Calibration, d: RunDiagnostics, o: SelfCheckOptions) -> list[str]:
    """A block held fixed (by the camera model's default or ``--fix``) that the refinement's
    residuals contradict (``batch.fixed_check``: p-value below ``fixed_block_p_value``) and whose
    freeing would move the extrinsics or the delay by a practical amount (the ``fixed_shift_*``
    limits) that is also more than ``fixed_shift_sigmas`` of the estimate's own reported
    1-sigma (the smallest of its components): the result is then biased beyond what its
    1-sigma admits. (A shift well inside the 1-sigma is not: the score test uses the
    white-noise information, which overstates ``chi2`` when the residuals are correlated in
    time, and a 1-mm shift of a translation known to 7 mm changes nothing a user can see.)"""
    out = []
    limits = {
        "rotation_deg": o.fixed_shift_rotation_deg,
        "translation_mm": o.fixed_shift_translation_mm,
        "timeshift_ms": o.fixed_shift_timeshift_ms,
    }
    for t in () if d.refinement is None else d.refinement.fixed_block_checks:
        shift = t.shift or {k: float("inf") for k in limits}
        sigma = _extrinsic_sigmas(cal, t.camera)
        if t.p_value < o.fixed_block_p_value and any(
            shift[k] > max(v, o.fixed_shift_sigmas * sigma[k]) for k, v in limits.items()
        ):
            fmt = lambda v: ", ".join(f"{x:.4g}" for x in v)  # noqa: E731
            moved = ", ".join(f"{k.rsplit('_', 1)[0]} {shift[k]:.3g} {k.rsplit('_', 1)[1]}" for k in limits)
            out.append(
                f"the data contradict the fixed {t.block} [{fmt(t.value)}] (score test chi2 "
                f"{t.chi2:.3g} on {t.dof} dof, p = {t.p_value:.2g}); they prefer about [{fmt(t.preferred)}], "
                f"which would move {moved} - estimate it (--fix none, or --fix without {t.block})"
            )
    return out


def _extrinsic_sigmas(cal: Calibration, camera) -> dict[str, float]:
    """The smallest reported 1-sigma of the camera's rotation [deg], translation [mm] and delay
    [ms] (0 where unknown or fixed, so that only the absolute limits apply)."""
    std = cal.camera_std.get(camera) if camera is not None else None

    def smallest(x, scale):
        x = None if x is None else np.asarray(x, dtype=float)
        return 0.0 if x is None or not np.all(np.isfinite(x)) else float(scale * np.min(x))

    if std is None:
        return {"rotation_deg": 0.0, "translation_mm": 0.0, "timeshift_ms": 0.0}
    return {
        "rotation_deg": smallest(std.rotation_rad, 180.0 / np.pi),
        "translation_mm": smallest(std.translation_m, 1e3),
        "timeshift_ms": smallest(std.timeshift_cam_imu_s, 1e3),
    }


def _held(held: tuple[NullDirection, ...]) -> tuple[list[NullDirection], list[NullDirection]]:
    """The refinement's held directions (``refine_held``), split into those with a camera block
    (the user's parameters of interest) and those in the IMU's and gravity's blocks only."""
    return [h for h in held if h.cameras], [h for h in held if not h.cameras]


def _held_reasons(d: RunDiagnostics) -> list[str]:
    held = () if d.refinement is None else d.refinement.refine_held
    return [
        f"the recording does not determine {' + '.join(h.parameters)} (a direction without information): "
        "held at the starting guess with the first filter pass's 1-sigma - record motion that excites it"
        for h in _held(held)[0]
    ]


def held_notes(held: tuple[NullDirection, ...]) -> list[str]:
    """Warnings for held directions of the IMU's own blocks: the camera-IMU answer stands, those
    IMU intrinsics are the starting guess's."""
    return [
        f"the recording does not determine {' + '.join(h.parameters)}: held at the starting guess "
        "(its reported 1-sigma is the first filter pass's)"
        for h in _held(held)[1]
    ]


def _corner_bias_reasons(d: RunDiagnostics) -> list[str]:
    bias = None if d.refinement is None else d.refinement.refine_corner_bias
    return [] if bias is None else bias.reasons()


def self_check(cal: Calibration, camera: str, options: SelfCheckOptions = SelfCheckOptions()) -> SelfCheck:
    """All checks of the module docstring on one camera-IMU result."""
    d = run_of(cal)
    reasons = (
        _imu_reasons(cal, options)
        + _noise_reasons(cal, d, options)
        + _residual_reasons(d, options)
        + _stage_reasons(cal, camera, d, options)
        + _delay_reasons(d, options)
        + _fixed_reasons(cal, d, options)
        + _corner_bias_reasons(d)
        + _held_reasons(d)
    )
    return SelfCheck(not reasons, tuple(reasons))
