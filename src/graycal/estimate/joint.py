"""Joint calibration of a multi-camera rig and its IMU: one trajectory, one refinement.

Stages: every camera is initialised from the data (or checked against ``--initial``) and run
through the calibration filter on its own - the first camera after noise identification when
asked, the others at the first camera's densities; the filters are only the initialisers.
Then one batch refinement (``batch.refine.refine_cameras``) estimates every camera's
intrinsics, distortion, line delay, ``T_C_I`` and time delay with the shared IMU intrinsics,
gravity and IMU noise, each camera's corners their own noise group, and the rig's
``T_cn_cnm1`` with its 1-sigma from the joint covariance. Each camera's result then gets the
single-camera checks: a filter run at the refinement's weights for the stage comparison and
the self-check. The cameras' filter runs go side by side (``camera_pool``; ``jobs = 1``: one
after the other, with the same results). Pure: reads nothing, writes nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from graycal.data.recording import Recording
from graycal.estimate.batch.refine import RefineResult, refine_cameras
from graycal.estimate.batch.rig import RigLink
from graycal.estimate.camera_pool import CameraPool
from graycal.estimate.diagnostics import CameraFit
from graycal.estimate.filter_stage import FilterStage, filter_stage
from graycal.estimate.pipeline import (
    CalibrateOptions,
    CameraOutcome,
    RefinedCamera,
    camera_record,
    prepare,
    refinement_diagnostics,
    refinement_prior,
    with_initialisation,
)
from graycal.estimate.random_walk import imu_random_walks
from graycal.estimate.run_record import run_of
from graycal.models.params import Calibration

ProgressFor = Callable[[str], Callable | None]


def calibrate_rig(
    rec: Recording,
    cameras: list[str],
    options: CalibrateOptions = CalibrateOptions(),
    initial: Calibration | None = None,
    camera_model: str | None = None,
    progress: ProgressFor = lambda label: None,
) -> list[CameraOutcome]:
    """Every camera of ``cameras`` and the IMU in one refinement (module docstring).

    Returns a :class:`CameraOutcome` per camera (the refinement's residuals, of every camera,
    shared by all): its calibration holds that
    camera (with the 1-sigma of ``T_cn_cnm1`` to the previous camera in its ``camera_std``) and
    the shared IMU and noise; its diagnostics are that camera's, plus ``rig`` (the links, the
    joint refinement's numbers) on the first."""
    if len(cameras) < 2:
        raise ValueError("calibrate_rig needs at least two cameras")
    with CameraPool(options.jobs, len(cameras)) as pool:
        prepared, stages = _first_runs(rec, cameras, options, initial, camera_model, progress, pool)
        rec = replace(rec, cameras=rec.cameras | {c: prepared[c].rec.cameras[c] for c in cameras})
        first = stages[cameras[0]]
        if options.refine is None:
            return [
                CameraOutcome(
                    c, with_initialisation(prepared[c], camera_record(rec, stages[c], None)), stages[c].result
                )
                for c in cameras
            ]
        ropts = options.refine_options()
        priors = {
            c: refinement_prior(
                stages[c].result, stages[c].template, prepared[c].start, stages[c].options.filter.priors
            )
            for c in cameras
        }
        t0 = time.perf_counter()
        rr = refine_cameras(
            rec,
            {c: stages[c].result for c in cameras},
            first.result.calibration.noise,
            {c: stages[c].template for c in cameras},
            ropts,
            first.options.motion,
            priors,
            pool.map,
        )
        runtime = time.perf_counter() - t0
        bare = replace(rr, residuals=None)  # the workers need no residuals (nor the probes' process)
        checks = pool.map(refinement_diagnostics, [(rec, stages[c], prepared[c].start, bare, c) for c in cameras])
    walks = imu_random_walks(rr.residuals.imu)
    out = []
    for c, check in zip(cameras, checks):
        refined = _camera_in_rig(stages[c], rr, runtime, check, walks)
        record = with_initialisation(prepared[c], camera_record(rec, stages[c], refined))
        out.append(CameraOutcome(c, record, stages[c].result, rr.residuals))
    first_cal = out[0].calibration
    rig = RigRecord.of(rr, runtime)
    out[0] = replace(out[0], calibration=replace(first_cal, diagnostics=replace(run_of(first_cal), rig=rig)))
    return out


def _on_first_call(progress: ProgressFor, label: str) -> Callable[[int, int], None]:
    """A progress callback whose bar (``progress(label)``) is made when the work first reports,
    not when the task is queued."""
    made: list = []

    def report(done: int, total: int) -> None:
        if not made:
            made.append(progress(label))
        if made[0] is not None:
            made[0](done, total)

    return report


def _prepared_filter(rec: Recording, options: CalibrateOptions, initial, camera_model, progress):
    """One camera's initialisation and filter stage (module level: it may run in a worker)."""
    p = prepare(rec, options, initial, camera_model)
    return p, filter_stage(p.rec, p.start, p.options, progress)


def _first_runs(rec, cameras, options, initial, camera_model, progress: ProgressFor, pool: CameraPool):
    """Every camera's initialisation and first filter run, side by side in ``pool``. Cameras
    after the first run at the first camera's noise: with a filter-likelihood search they wait
    for it, otherwise it is ``options.noise.start`` and all start at once. Progress is shown for the cameras
    run in this process only."""

    def task(cam: str, opts: CalibrateOptions, here: bool) -> tuple:
        label = ("identifying noise" if opts.filter_likelihood else "filtering") + f" ({cam})"
        return (rec, opts, initial, camera_model, _on_first_call(progress, label) if here else None)

    def identified(noise):
        return options.noise.identified(noise, options.refine is not None)

    def others(noise, motion) -> list[tuple]:
        return [
            task(c, replace(options, camera=c, noise=identified(noise), motion=motion), not pool.parallel)
            for c in cameras[1:]
        ]

    head = task(cameras[0], replace(options, camera=cameras[0]), True)
    if options.filter_likelihood:  # the others need the identified densities
        runs = [_prepared_filter(*head)]
        first = runs[0][1]
        runs += pool.map(_prepared_filter, others(first.result.calibration.noise, first.options.motion))
    else:
        runs = pool.map(_prepared_filter, [head] + others(options.noise.start, options.motion))
    return {c: r[0] for c, r in zip(cameras, runs)}, {c: r[1] for c, r in zip(cameras, runs)}


def _camera_in_rig(st: FilterStage, rr: RefineResult, runtime: float, check, walks) -> RefinedCamera:
    """One camera's share of the joint refinement ``rr``: its camera and 1-sigma (with those of
    ``T_cn_cnm1`` to the previous camera), the shared IMU and noise, its own corner noise;
    ``check``: its :func:`refinement_diagnostics`; ``walks``: the shared IMU's random walks."""
    cam = st.options.camera
    std = rr.calibration.camera_std[cam]
    link = next((r for r in rr.rig if r.camera == cam), None)
    if link is not None:
        std = replace(std, T_cn_cnm1_rotation_rad=link.rotation_std_rad, T_cn_cnm1_translation_m=link.translation_std_m)
    pc = rr.per_camera[cam]
    return RefinedCamera(
        stage="joint refinement",
        runtime_s=runtime,
        calibration=Calibration(
            {cam: rr.calibration.cameras[cam]}, rr.calibration.imu, None, {cam: std}, rr.calibration.imu_std
        ),
        noise=rr.noise if rr.noise_std else None,
        noise_std=rr.noise_std or {},
        check=check,
        walks=walks,
        pixel_noise=(pc.pixel_noise_std_px, pc.pixel_noise_std_px_std),
    )


@dataclass(frozen=True, eq=False)
class RigRecord:
    """The rig's links (``T_cn_cnm1`` with 1-sigma, ``batch.rig.RigLink``), each camera's
    corner fit and the joint refinement's own numbers, for the diagnostics."""

    links: tuple[RigLink, ...]
    per_camera: dict[str, CameraFit]
    refine_chi2_per_dof: float
    refine_iterations: int
    refine_variables: int
    refine_residuals: int
    runtime_s: float

    @classmethod
    def of(cls, rr: RefineResult, runtime_s: float) -> RigRecord:
        return cls(
            links=tuple(rr.rig),
            per_camera=dict(rr.per_camera or {}),
            refine_chi2_per_dof=2.0 * rr.cost / max(rr.n_residuals - rr.n_variables, 1),
            refine_iterations=rr.iterations,
            refine_variables=rr.n_variables,
            refine_residuals=rr.n_residuals,
            runtime_s=runtime_s,
        )

    def to_json(self) -> dict:
        links = [
            {
                "camera": r.camera,
                "previous": r.previous,
                "T_cn_cnm1": r.T,
                "rotation_deg": r.rotation_deg,
                "rotation_std_rad": r.rotation_std_rad,
                "translation_std_m": r.translation_std_m,
                "baseline_m": r.baseline_m,
                "baseline_std_m": r.baseline_std_m,
            }
            for r in self.links
        ]
        numbers = ("refine_chi2_per_dof", "refine_iterations", "refine_variables", "refine_residuals", "runtime_s")
        return {"links": links, "per_camera": self.per_camera} | {k: getattr(self, k) for k in numbers}
