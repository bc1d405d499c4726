"""The self-check: a plausible, self-consistent result passes; each failure is caught on its own."""

import dataclasses as dc

import numpy as np
import pytest

from graycal.estimate.batch.observability import NullDirection
from graycal.estimate.batch.variance_components import GroupVariance
from graycal.estimate.diagnostics import (
    FilterDiagnostics,
    FilterEstimate,
    FixedBlockTest,
    NoiseIdDiagnostics,
    RefinementDiagnostics,
)
from graycal.estimate.init.initialize import DelayCandidate
from graycal.estimate.run_record import InitialisationRecord, RefinementCheck, RunDiagnostics
from graycal.estimate.self_check import SelfCheckOptions, self_check
from graycal.geometry import make_transform, so3
from graycal.models.imu import TriadIntrinsics
from graycal.models.params import (
    Calibration,
    CameraCalibration,
    CameraStd,
    ImuCalibration,
    ImuStd,
    NoiseParams,
    TriadStd,
)


def _groups(chi2: dict[str, float]) -> dict[str, GroupVariance]:
    return {k: GroupVariance(k, 1000, 900.0, v, 0.02) for k, v in chi2.items()}


def _initialisation(time_search_s: float, timeshift_cam_imu_s: float, candidates: list[dict]) -> InitialisationRecord:
    return InitialisationRecord(
        from_data=True,
        timeshift_cam_imu_s=timeshift_cam_imu_s,
        T_cam_imu=np.eye(4),
        intrinsics_rms_px=0.3,
        rotation_rms_deg=np.full(3, 20.0),
        frames_with_target=500,
        correlation_lag_s=np.zeros(0),
        correlation=np.zeros(0),
        time_search_s=time_search_s,
        delay_candidates=tuple(DelayCandidate(correlation=0.9, **c) for c in candidates),
        rotation_fit="linear",
    )


def _run(
    *,
    noise_at_bound=(),
    nis_mean=0.9,
    reprojection_rms_px=0.3,
    refine_groups=None,
    refine_frame_whiteness=0.5,
    filter_estimate=None,
    filter_check_estimate=None,
    filter_check_error=None,
    filter_from_refined_estimate=None,
    fixed_block_checks=(),
    refine_held=(),
    initialisation=None,
) -> RunDiagnostics:
    """A run record whose stages carry the given values (the rest: a consistent run's)."""
    filt = FilterDiagnostics(5000, 90000, 10, 60000, 0.4, nis_mean, 1.0, -1.0, [], {}, 1.0)
    refinement = RefinementDiagnostics(
        filter_estimate=filter_estimate,
        filter_check_estimate=filter_check_estimate,
        refine_cost=1.0,
        refine_chi2_per_dof=1.0,
        refine_iterations=5,
        refine_status="converged",
        refine_loss="huber",
        reprojection_rms_px=reprojection_rms_px,
        refine_variables=100,
        refine_residuals=1000,
        refine_imu_chi2_per_sample=1.0,
        refine_gyro_chi2_per_axis=1.0,
        refine_accel_chi2_per_axis=1.0,
        refine_knots_per_second=100.0,
        refine_groups=_groups(
            {"corners": 1.0, "gyro": 0.99, "accel": 1.01} if refine_groups is None else refine_groups
        ),
        refine_frame_whiteness=refine_frame_whiteness,
        refine_reweightings=1,
        refine_corners_rejected=0,
        refine_corners=90000,
        noise_variance_components=None,
        noise_filter={},
        fixed_block_checks=tuple(fixed_block_checks),
        refine_held=tuple(refine_held),
    )
    noise = NoiseIdDiagnostics(1.0, 10, True, list(noise_at_bound), [], [], None) if noise_at_bound else None
    init = initialisation or _initialisation(
        1.0, 0.0101, [{"timeshift_s": 0.0101, "residual": 0.004}, {"timeshift_s": 0.41, "residual": 0.03}]
    )
    check = RefinementCheck(refinement, filter_check_error, filter_from_refined_estimate)
    return RunDiagnostics(filt, "cam0", "test", noise_identification=noise, check=check, initialisation=init)


def _result(**run_changes) -> Calibration:
    R = so3.exp(np.array([0.3, -1.2, 2.0]))
    cam = CameraCalibration(
        "pinhole-radtan",
        (752, 480),
        np.array([458.0, 457.0, 367.0, 248.0]),
        np.array([-0.28, 0.07, 0.0, 0.0]),
        make_transform(R, np.array([0.06, -0.01, 0.0])),
        0.0104,
        0.0,
    )
    std = CameraStd(np.full(4, 0.1), np.full(4, 1e-4), None, np.full(3, 2e-4), np.full(3, 5e-4), 1e-5)
    triad = TriadStd(np.full(3, 3e-4), np.full(3, 3e-4), np.full(3, 1e-3))
    imu = ImuCalibration(
        TriadIntrinsics(np.array([1.002, 0.998, 1.001]), np.array([0.004, -0.01, 0.0]), np.zeros(3)),
        TriadIntrinsics(np.array([1.1, 1.0998, 1.1003]), np.array([0.03, 0.0302, 0.0299]), np.zeros(3)),
    )
    near = FilterEstimate(
        {
            "cam0": dc.replace(
                cam,
                T_C_I=make_transform(R @ so3.exp(np.array([1e-4, 0, 0])), np.array([0.061, -0.01, 0.0])),
                timeshift_cam_imu_s=0.0105,
            )
        },
        {"cam0": CameraStd(rotation_rad=np.full(3, 3e-4), translation_m=np.full(3, 1e-3), timeshift_cam_imu_s=2e-5)},
    )
    run = _run(**({"filter_estimate": near} | run_changes))
    return Calibration(
        {"cam0": cam},
        imu,
        NoiseParams(0.003, 1.9e-4, pixel_noise_std_px=0.3),
        {"cam0": std},
        ImuStd(triad, triad),
        {},
        run,
    )


def test_a_plausible_consistent_result_passes():
    check = self_check(_result(), "cam0")
    assert check.passed and check.reasons == ()
    assert check.to_json() == {"passed": True, "reasons": []}


def _with_imu(cal: Calibration, sensor: str, **triad) -> Calibration:
    t = dc.replace(getattr(cal.imu, sensor), **{k: np.asarray(v, float) for k, v in triad.items()})
    return dc.replace(cal, imu=dc.replace(cal.imu, **{sensor: t}))


def _far_filter(rot_deg=0.0, trans_m=0.0, dt_s=0.0):
    fe = _result().diagnostics.refinement.filter_estimate
    c = fe.cameras["cam0"]
    T = make_transform(c.R_C_I @ so3.exp(np.deg2rad([rot_deg, 0, 0])), c.t_C_I + [trans_m, 0, 0])
    far = dc.replace(c, T_C_I=T, timeshift_cam_imu_s=c.timeshift_cam_imu_s + dt_s)
    return FilterEstimate({"cam0": far}, fe.std)


CASES = [
    ("gyro scale", lambda: _with_imu(_result(), "gyroscope", scale=[0.63, 0.83, 1.0]), "gyro scale factors"),
    (
        "accel misalignment",
        lambda: _with_imu(_result(), "accelerometer", misalignment=[0.03, 0.09, 0.03]),
        "accelerometer misalignment",
    ),
    (
        "gyro density",
        lambda: dc.replace(_result(), noise=NoiseParams(0.003, 0.2, pixel_noise_std_px=0.3)),
        "gyro noise density",
    ),
    (
        "accel density",
        lambda: dc.replace(_result(), noise=NoiseParams(3.0, 1.9e-4, pixel_noise_std_px=0.3)),
        "accelerometer noise density",
    ),
    (
        "pixel noise",
        lambda: dc.replace(_result(), noise=NoiseParams(0.003, 1.9e-4, pixel_noise_std_px=8.0)),
        "corner noise",
    ),
    ("noise at bound", lambda: _result(noise_at_bound=["gyro_noise_density"]), "at its bound"),
    (
        "group chi2",
        lambda: _result(refine_groups={"corners": 1.0, "gyro": 0.016, "accel": 1.0}),
        "gyro residuals",
    ),
    ("filter NIS, the filter's answer", lambda: _result(nis_mean=53.0, refine_groups={}), "NIS"),
    ("reprojection", lambda: _result(reprojection_rms_px=1.6e119), "reprojection RMS"),
    ("whiteness", lambda: _result(refine_frame_whiteness=40.0), "correlated within frames"),
    ("stage rotation", lambda: _result(filter_estimate=_far_filter(rot_deg=5.0)), "disagree on the rotation"),
    ("stage translation", lambda: _result(filter_estimate=_far_filter(trans_m=0.2)), "disagree on the translation"),
    ("stage delay", lambda: _result(filter_estimate=_far_filter(dt_s=0.05)), "disagree on the time delay"),
    (
        "check filter failed as well",
        lambda: _result(
            filter_estimate=_far_filter(trans_m=0.2), filter_check_error="covariance is not positive definite"
        ),
        "disagree on the translation",
    ),
    (
        "delay at edge",
        lambda: _result(initialisation=_initialisation(1.0, -0.995, [])),
        "edge of the search range",
    ),
    (
        "delay ambiguous",
        lambda: _result(
            initialisation=_initialisation(
                1.0, 0.01, [{"timeshift_s": 0.01, "residual": 0.01}, {"timeshift_s": -0.15, "residual": 0.0105}]
            )
        ),
        "two time delays",
    ),
]


@pytest.mark.parametrize("name, make, message", CASES, ids=[c[0] for c in CASES])
def test_each_failure_is_caught_with_its_own_reason(name, make, message):
    check = self_check(make(), "cam0")
    assert not check.passed
    assert len(check.reasons) == 1 and message in check.reasons[0], check.reasons


def test_one_filter_run_that_confirms_the_refinement_is_enough():
    far = _result(filter_estimate=_far_filter(trans_m=0.2))
    near = _result().diagnostics.refinement.filter_estimate
    assert not self_check(far, "cam0").passed
    assert self_check(_result(filter_estimate=_far_filter(trans_m=0.2), filter_check_estimate=near), "cam0").passed
    both = _result(filter_estimate=_far_filter(trans_m=0.2), filter_check_estimate=_far_filter(rot_deg=3.0))
    assert not self_check(both, "cam0").passed


def test_bounds_are_overridable_for_odd_sensors():
    cal = _with_imu(_result(), "gyroscope", scale=[0.8, 0.8, 0.8])
    assert not self_check(cal, "cam0").passed
    assert self_check(cal, "cam0", SelfCheckOptions(scale_range=(0.75, 1.25))).passed


def test_a_true_scale_at_the_bound_is_not_a_failure_but_one_beyond_it_by_3_sigma_is():
    assert self_check(
        _with_imu(_result(), "accelerometer", scale=[1.1008, 1.1, 1.1]), "cam0"
    ).passed  # 2.7 sigma past 1.1
    assert not self_check(_with_imu(_result(), "accelerometer", scale=[1.1012, 1.1, 1.1]), "cam0").passed  # 4 sigma


def test_a_fixed_principal_point_the_data_contradict_fails_the_self_check():
    """pinhole-radial holds the principal point at the image centre; a lens whose centre is 4 px
    off is calibrated with small 1-sigma but wrong extrinsics. The refinement's score test of
    the fixed block catches it and points at the value the data prefer; the true centre passes."""
    from graycal.estimate.pipeline import CalibrateOptions, calibrate
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate

    off = REFERENCE.replace(duration_s=15.0, camera=dc.replace(REFERENCE.camera, intrinsics=(700.0, 636.0, 484.0)))
    opts = CalibrateOptions(jobs=1)
    for sc, contradicted in ((off, True), (REFERENCE.replace(duration_s=15.0), False)):
        rec, truth = simulate(sc, seed=4)
        cal, _ = calibrate(rec, opts)
        d = cal.diagnostics
        (t,) = d.refinement.fixed_block_checks
        assert t.block == "principal_point" and t.dof == 2 and t.value == (640.0, 480.0)
        reasons = [r for r in d.self_check.reasons if "fixed principal_point" in r]
        if contradicted:
            assert t.p_value < 1e-10 and len(reasons) == 1 and not d.self_check.passed, t
            assert t.shift["translation_mm"] > 1.0 or t.shift["rotation_deg"] > 0.05, t
            np.testing.assert_allclose(t.preferred, [636.0, 484.0], atol=1.5)
        else:
            assert t.p_value > 1e-3 and not reasons, t


def test_a_significant_but_negligible_fixed_block_passes():
    """EuRoC's global-shutter cam0 with --fix line_delay_s: 354k corners make the score test
    significant (chi2 25, p 5e-7) for a "preferred" 0.12 us/row whose freeing would move the
    extrinsics by 0.004 deg / 0.07 mm - not a reason to reject the result."""
    check = FixedBlockTest(
        camera="cam0",
        block="line_delay_s",
        value=(0.0,),
        chi2=25.1,
        dof=1,
        p_value=5.4e-7,
        preferred=(1.18e-7,),
        shift={"rotation_deg": 0.0038, "translation_mm": 0.07, "timeshift_ms": 0.03},
    )
    assert self_check(_result(fixed_block_checks=[check]), "cam0").passed
    moved = dc.replace(check, shift={"rotation_deg": 0.0038, "translation_mm": 2.5, "timeshift_ms": 0.03})
    (reason,) = self_check(_result(fixed_block_checks=[moved]), "cam0").reasons
    assert "fixed line_delay_s" in reason and "translation 2.5 mm" in reason


def test_a_fixed_block_shift_well_inside_the_estimates_own_sigma_passes():
    """Rendered rolling-shutter images (0.017-px corners, residuals correlated in time, the
    1-sigma inflated 8.7x): the true principal point held fixed is "contradicted" (chi2 194)
    with a 1.01-mm shift of a translation known to 7 mm. Beyond the absolute limit but 0.15 of
    the 1-sigma: it passes; the same shift against a 1-mm 1-sigma fails."""
    check = FixedBlockTest(
        camera="cam0",
        block="principal_point",
        value=(320.0, 240.0),
        chi2=194.0,
        dof=2,
        p_value=8.9e-43,
        preferred=(320.0, 240.0),
        shift={"rotation_deg": 0.0031, "translation_mm": 1.01, "timeshift_ms": 0.03},
    )
    loose = _result(fixed_block_checks=[check])
    std = loose.camera_std["cam0"]
    loose = dc.replace(loose, camera_std={"cam0": dc.replace(std, translation_m=np.array([6.8e-3, 6.7e-3, 7.2e-3]))})
    assert self_check(loose, "cam0").passed
    tight = dc.replace(loose, camera_std={"cam0": dc.replace(std, translation_m=np.full(3, 1e-3))})
    (reason,) = self_check(tight, "cam0").reasons
    assert "fixed principal_point" in reason


def test_a_filter_that_stays_at_the_refined_answer_turns_a_disagreement_into_a_pass():
    """Both filter runs from the data's start far off, the third one (started from the
    refinement's answer) staying with it: the refinement is kept; drifting away too: it fails."""
    far = {"filter_estimate": _far_filter(trans_m=0.2), "filter_check_estimate": _far_filter(trans_m=0.15)}
    assert not self_check(_result(**far), "cam0").passed
    near = _result().diagnostics.refinement.filter_estimate
    assert self_check(_result(**far, filter_from_refined_estimate=near), "cam0").passed
    drifts = _result(**far, filter_from_refined_estimate=_far_filter(trans_m=0.1))
    check = self_check(drifts, "cam0")
    assert not check.passed and "disagree on the translation" in check.reasons[0]


def _ambiguous(residual_at_result):
    cands = [{"timeshift_s": 0.01, "residual": 0.01}, {"timeshift_s": -0.03, "residual": 0.0105}]
    for c, r, at in zip(cands, residual_at_result, (True, False)):
        c.update(residual_at_result=r, at_result=at)
    return _result(initialisation=_initialisation(1.0, 0.01, cands))


def test_two_delay_candidates_the_result_tells_apart_pass_and_those_it_cannot_fail():
    assert self_check(_ambiguous([0.002, 0.009]), "cam0").passed  # the calibrated gyro model rules -30 ms out
    check = self_check(_ambiguous([0.002, 0.0021]), "cam0")
    assert not check.passed and "two time delays" in check.reasons[0]


def test_the_calibrated_gyro_model_separates_delays_a_free_linear_fit_may_not():
    """On a simulated gentle recording the initialisation's PnP rates, with the true rotation and
    gyro intrinsics held, explain the gyro worse 40 ms away from the true delay by more than the
    self-check's ambiguity ratio, twice as badly 80 ms away, and best at the truth."""
    from graycal.estimate.init.initialize import initialize
    from graycal.sim.families import draw_scenario
    from graycal.sim.simulate import simulate

    sc = draw_scenario("gentle", 3).replace(duration_s=20.0)
    rec, truth = simulate(sc, seed=3)
    cam = truth.cameras["cam0"]
    init = initialize(rec, "cam0", cam.camera_model, cam.resolution)
    mid = cam.timeshift_cam_imu_s + 0.5 * cam.resolution[1] * cam.line_delay_s
    at_truth = init.gyro_residual(rec.imu, cam.R_C_I, truth.imu.gyroscope, mid)
    ratio = SelfCheckOptions().ambiguous_delay_ratio
    for off, factor in ((-0.04, ratio), (0.04, ratio), (-0.08, 2.0), (0.08, 2.0), (-0.01, 1.0), (0.01, 1.0)):
        assert init.gyro_residual(rec.imu, cam.R_C_I, truth.imu.gyroscope, mid + off) > factor * at_truth, off
    assert init.gyro_residual(rec.imu, cam.R_C_I, truth.imu.gyroscope, 15.0) == np.inf  # under half overlap


def test_a_first_filter_pass_with_a_high_nis_does_not_fail_a_refined_answer():
    assert self_check(_result(nis_mean=11.1), "cam0").passed  # the groups' chi2 judge the refined answer


def test_a_free_direction_with_a_camera_block_fails_and_one_of_the_imu_alone_is_a_note():
    from graycal.estimate.self_check import held_notes

    camera = _result(refine_held=[NullDirection(("cam0/t_C_I[2]", "gyro_scale[2]"), 0.0, (5, 40))])
    check = self_check(camera, "cam0")
    assert not check.passed and "does not determine cam0/t_C_I[2] + gyro_scale[2]" in check.reasons[0], check.reasons
    assert held_notes(camera.diagnostics.refinement.refine_held) == []
    imu = _result(refine_held=[NullDirection(("gyro_scale[0]",), 0.0, (38,))])
    assert self_check(imu, "cam0").passed
    (note,) = held_notes(imu.diagnostics.refinement.refine_held)
    assert "gyro_scale[0]" in note and "held at the starting guess" in note
