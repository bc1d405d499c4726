"""The record of one camera-IMU calibration run, typed from the first stage to the file.

Each stage adds its own typed record (``estimate.diagnostics``): the filter's
(:class:`FilterDiagnostics`), the noise identification's, the refinement's with the self-check's
filter estimates (:class:`RefinementCheck`), the initialisation's (:class:`InitialisationRecord`)
and the self-check's verdict. :class:`RunDiagnostics` carries them to the end as
``Calibration.diagnostics``; the self-check, the report and the console summary read their
attributes, and only ``data/calibration_json.py`` turns them into JSON (through ``to_json``,
whose keys are the ``diagnostics`` of ``calibration.json``: the file format is the contract, so
a name there does not change without a format change).

A calibration read back from a file, a simulator's truth or a Kalibr file carries a plain dict
instead; :func:`run_of` says which.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from graycal.estimate.diagnostics import (
    FilterDiagnostics,
    FilterEstimate,
    NoiseIdDiagnostics,
    RefinementDiagnostics,
    SelfCheck,
)
from graycal.estimate.released_target import ReleasedPoints

if TYPE_CHECKING:
    from graycal.estimate.init.initialize import DelayCandidate
    from graycal.estimate.init.motion_density import MotionDensities
    from graycal.estimate.random_walk import RandomWalkEstimate
    from graycal.models.params import Calibration


@dataclass(frozen=True, eq=False)
class InitialisationRecord:
    """What the initialisation found (``estimate.init.initialize``), for the self-check's delay
    checks and the report's plots: the start's delay and extrinsics, the correlation curve
    (at most ~400 points), the delay candidates (with their residual at the result) and how the
    rotation was fitted. ``from_data``: False where the start was a given guess (``--initial``)."""

    from_data: bool
    timeshift_cam_imu_s: float
    T_cam_imu: np.ndarray
    intrinsics_rms_px: float
    rotation_rms_deg: np.ndarray
    frames_with_target: int
    correlation_lag_s: np.ndarray
    correlation: np.ndarray
    time_search_s: float
    delay_candidates: tuple[DelayCandidate, ...]
    rotation_fit: str

    def to_json(self) -> dict:
        return {
            "from": "data" if self.from_data else "--initial",
            "timeshift_cam_imu_s": self.timeshift_cam_imu_s,
            "T_cam_imu": self.T_cam_imu,
            "intrinsics_rms_px": self.intrinsics_rms_px,
            "rotation_rms_deg": self.rotation_rms_deg,
            "frames_with_target": self.frames_with_target,
            "correlation_lag_s": self.correlation_lag_s,
            "correlation": self.correlation,
            "time_search_s": self.time_search_s,
            "delay_candidates": list(self.delay_candidates),
            "rotation_fit": self.rotation_fit,
        }


@dataclass(frozen=True, eq=False)
class RefinementCheck:
    """The refinement's record for one camera with the filter runs the self-check compares it
    with (``pipeline.refinement_diagnostics``): the filter re-run at the identified weights failed
    (``filter_check_error``), or a third run from the refinement's answer (where both disagree:
    ``filter_from_refined`` or its error, and ``notes`` where it stays with the answer);
    ``runtime_s``: those filter runs' time."""

    refinement: RefinementDiagnostics
    filter_check_error: str | None = None
    filter_from_refined: FilterEstimate | None = None
    filter_from_refined_error: str | None = None
    notes: tuple[str, ...] = ()
    runtime_s: float = 0.0


@dataclass(frozen=True, eq=False)
class RunDiagnostics:
    """One camera-IMU run, stage by stage (module docstring). ``noise_mode`` says which stage
    gave the final densities; ``stages`` the stages that ran; ``timings_s`` their runtimes;
    ``warnings`` every stage's plain-words notes. Filled in by the pipeline as the stages end:
    ``initialisation`` and ``self_check`` last, ``rig`` on the first camera of a joint rig,
    ``per_camera`` and ``corners`` where several cameras are merged into one file,
    ``random_walks`` (the values the VIO files get) when the outputs are written, and
    ``target_points`` where the corners' target points were a cameras-only calibration's
    released ones (``released_target.with_target_points``)."""

    filter: FilterDiagnostics
    camera: str
    source: str
    noise_mode: str = "fixed"
    noise_identification: NoiseIdDiagnostics | None = None
    filter_restarts: tuple[str, ...] = ()
    motion_prior_from_imu: MotionDensities | None = None
    check: RefinementCheck | None = None
    random_walk_estimates: dict[str, RandomWalkEstimate] | None = None
    stages: tuple[str, ...] = ()
    timings_s: dict[str, float] = field(default_factory=dict)
    total_runtime_s: float = 0.0
    warnings: tuple[str, ...] = ()
    initialisation: InitialisationRecord | None = None
    self_check: SelfCheck | None = None
    rig: Any = None  # joint.RigRecord
    per_camera: dict[str, RunDiagnostics] | None = None
    corners: dict[str, str] | None = None  # per camera: given | cached | detected
    random_walks: Any = None  # workflow.RandomWalksUsed
    target_points: ReleasedPoints | None = None  # the target's released corners used (from a cameras-only --initial)

    @property
    def refinement(self) -> RefinementDiagnostics | None:
        return None if self.check is None else self.check.refinement

    @property
    def reprojection_rms_px(self) -> float:
        """The final answer's corner fit: the refinement's where one ran, else the filter's."""
        r = self.refinement
        return self.filter.reprojection_rms_px if r is None else r.reprojection_rms_px

    @property
    def noise_at_bound(self) -> list[str]:
        """Densities whose filter-likelihood search ended at its bound (none without one)."""
        return [] if self.noise_identification is None else list(self.noise_identification.noise_at_bound)

    def to_json(self) -> dict:
        """``calibration.json``'s ``diagnostics``: the stages' keys side by side, in the order
        the stages ran (entries that did not happen are left out)."""
        out = self.filter.to_json()
        if self.noise_identification is not None:
            out |= self.noise_identification.to_json()
        out["noise_mode"] = self.noise_mode
        if self.filter_restarts:
            out["filter_restarts"] = list(self.filter_restarts)
        out["motion_prior_from_imu"] = self.motion_prior_from_imu
        c = self.check
        if c is not None:
            if c.filter_check_error is not None:
                out["filter_check_error"] = c.filter_check_error
            out |= c.refinement.to_json()
            if c.filter_from_refined is not None:
                out["filter_from_refined_estimate"] = c.filter_from_refined
            if c.filter_from_refined_error is not None:
                out["filter_from_refined_error"] = c.filter_from_refined_error
            if c.notes:
                out["self_check_notes"] = list(c.notes)
        if self.random_walk_estimates is not None:
            out["random_walk_estimates"] = self.random_walk_estimates
        out |= {
            "stages": list(self.stages),
            "camera": self.camera,
            "source": self.source,
            "timings_s": self.timings_s,
            "total_runtime_s": self.total_runtime_s,
            "warnings": list(self.warnings),
        }
        optional = ("initialisation", "self_check", "rig", "per_camera", "corners", "random_walks", "target_points")
        return out | {k: getattr(self, k) for k in optional if getattr(self, k) is not None}


def run_of(cal: Calibration) -> RunDiagnostics:
    """``cal``'s run record; an error where ``cal`` did not come from a camera-IMU run of this
    process (a file read back carries its diagnostics as a plain dict)."""
    d = cal.diagnostics
    if not isinstance(d, RunDiagnostics):
        raise TypeError(f"not the result of a camera-IMU calibration run (diagnostics are a {type(d).__name__})")
    return d
