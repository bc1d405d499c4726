"""Typed diagnostics of the estimator's stages: filter, noise identification, refinement, and
the records of a filter estimate and of the noise they carry.

Each stage returns one frozen record, carried to the end in ``run_record.RunDiagnostics``;
``to_json()`` gives the keys ``calibration.json`` carries under ``diagnostics`` (the file format
is the contract: other tools read those keys, so the names here do not change without a format
change). Nested records stay typed there too: ``data/calibration_json.py`` serialises them.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import TYPE_CHECKING

import numpy as np

from graycal.models.params import Calibration, CameraCalibration, CameraStd, NoiseParams

if TYPE_CHECKING:
    from graycal.estimate.batch.observability import NullDirection
    from graycal.estimate.batch.variance_components import GroupVariance
    from graycal.estimate.corner_bias import CornerBias


def _plain(v):
    """A field's value for the diagnostics: numpy scalars and arrays as Python floats and lists,
    other records as dicts, containers copied; a typed record with its own ``to_json`` (a
    :class:`FilterEstimate`, a ``CornerBias``) stays typed until ``calibration.json`` is written."""
    if hasattr(v, "to_json"):
        return v
    if is_dataclass(v) and not isinstance(v, type):
        return asdict(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return copy.deepcopy(v)


@dataclass(frozen=True)
class _Record:
    def to_json(self) -> dict:
        """The record as ``calibration.json``'s ``diagnostics`` keys."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class FilterDiagnostics(_Record):
    """One calibration-filter run (``run_calibration_filter``)."""

    frames_used: int
    corners_used: int
    corners_gated: int  # dropped by the innovation gate
    imu_samples_used: int
    reprojection_rms_px: float
    nis_mean: float  # camera NIS per degree of freedom (1 for consistent weights)
    imu_nis_mean: float
    neg_log_likelihood: float
    fixed: list
    motion_prior: dict  # snap_density, angular_snap_density
    filter_runtime_s: float
    stage: str = "filter"
    converged: bool = True


@dataclass(frozen=True)
class NoiseIdDiagnostics(_Record):
    """The filter-likelihood noise identification (``identify_noise``)."""

    noise_criterion: float
    noise_iterations: int
    noise_converged: bool
    noise_at_bound: list  # parameters that ended at a search bound
    noise_without_sigma: list  # parameters whose curvature gave no 1-sigma
    noise_evaluations: list  # one dict per criterion evaluation (parameters and criterion)
    motion_prior_identified: dict | None


@dataclass(frozen=True)
class RefinementDiagnostics(_Record):
    """The batch refinement (``refine``), beside the filter's own estimate and noise."""

    filter_estimate: FilterEstimate
    filter_check_estimate: FilterEstimate | None  # the filter re-run at the identified weights
    refine_cost: float
    refine_chi2_per_dof: float
    refine_iterations: int
    refine_status: str
    refine_loss: str
    reprojection_rms_px: float
    refine_variables: int
    refine_residuals: int
    refine_imu_chi2_per_sample: float
    refine_gyro_chi2_per_axis: float
    refine_accel_chi2_per_axis: float
    refine_knots_per_second: float
    refine_groups: dict[str, GroupVariance]  # in the file: group -> n, redundancy, chi2
    refine_frame_whiteness: float
    refine_reweightings: int
    refine_corners_rejected: int
    refine_corners: int
    noise_variance_components: dict | None
    noise_filter: dict
    fixed_block_checks: tuple[FixedBlockTest, ...] = ()  # score tests of the fixed camera blocks (fixed_check)
    refine_sigma_inflation: SigmaInflation | None = None  # robust_covariance: per block the 1-sigma factor
    refine_corner_bias: CornerBias | None = None  # a detector bias's structure in the corner residuals
    refine_held: tuple[NullDirection, ...] = ()  # observability: directions the data left free, held at the prior

    def to_json(self) -> dict:
        groups = {k: {"n": g.n, "redundancy": g.redundancy, "chi2": g.chi2} for k, g in self.refine_groups.items()}
        return super().to_json() | {"refine_groups": groups}


@dataclass(frozen=True)
class FixedBlockTest:
    """The score test of one fixed block of ``camera``: its fixed ``value``, the statistic
    ``chi2`` on ``dof`` and its ``p_value``, the ``preferred`` value (fixed + δ_f) and the
    ``shift`` freeing it would give the extrinsics and the delay (``rotation_deg``,
    ``translation_mm``, ``timeshift_ms``: the largest component of each)."""

    camera: str
    block: str
    value: tuple[float, ...]
    chi2: float
    dof: int
    p_value: float
    preferred: tuple[float, ...]
    shift: dict[str, float]

    def to_json(self) -> dict:
        return {
            "camera": self.camera,
            "block": self.block,
            "value": list(self.value),
            "chi2": self.chi2,
            "dof": self.dof,
            "p_value": self.p_value,
            "preferred": list(self.preferred),
            "shift": dict(self.shift),
        }


@dataclass(frozen=True)
class SelfCheck:
    """The self-check's verdict (``self_check.self_check``): passed, or the reasons it did not."""

    passed: bool
    reasons: tuple[str, ...]

    def to_json(self) -> dict:
        return {"passed": self.passed, "reasons": list(self.reasons)}


@dataclass(frozen=True, eq=False)
class SigmaInflation:
    """How the residuals' correlation over time inflated the 1-sigma (``robust_covariance``):
    the window, the number of windows (clusters) and probes, and per block the largest factor
    a 1-sigma was multiplied by (the refinement: block key -> factor, plain names once one
    camera's share is taken; the cameras-only calibration: camera -> block -> factor)."""

    window_s: float
    clusters: int
    probes: int
    factors: dict

    def to_json(self) -> dict:
        return {"window_s": self.window_s, "clusters": self.clusters, "probes": self.probes, "factors": self.factors}


@dataclass(frozen=True, eq=False)
class CameraFit:
    """One camera's corners in the refinement's final solution: the reprojection RMS of the kept
    corners, the frame whiteness, corners kept and rejected, the final corner noise and its
    1-sigma (None unless variance components estimated it), the corner-bias record."""

    corner_bias: CornerBias
    reprojection_rms_px: float
    frame_whiteness: float
    corners: int
    corners_rejected: int
    pixel_noise_std_px: float
    pixel_noise_std_px_std: float | None

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True, eq=False)
class FilterEstimate:
    """A filter run's camera estimates and their 1-sigma, which the self-check compares the
    refinement with (``diagnostics.filter_estimate`` and its siblings); ``weights``: how the run
    was weighted where that is not the first run's (``noise``, ``motion``). Kept typed in the
    diagnostics; ``to_json`` is what ``calibration.json`` carries."""

    cameras: dict[str, CameraCalibration]
    std: dict[str, CameraStd]
    weights: dict = field(default_factory=dict)

    @classmethod
    def of(cls, cal: Calibration, **weights) -> FilterEstimate:
        return cls(dict(cal.cameras), dict(cal.camera_std), weights)

    def to_json(self) -> dict:
        return {
            "cameras": {
                k: {
                    "intrinsics": v.intrinsics.tolist(),
                    "T_cam_imu": v.T_C_I.tolist(),
                    "timeshift_cam_imu_s": v.timeshift_cam_imu_s,
                    "line_delay_s": v.line_delay_s,
                    "std": _camera_std_record(self.std.get(k)),
                }
                for k, v in self.cameras.items()
            }
        } | self.weights


def _camera_std_record(s) -> dict | None:
    """Extrinsic 1-sigma of a filter estimate (for the self-check's stage comparison)."""
    if s is None:
        return None
    as_list = lambda a: None if a is None else np.asarray(a, dtype=float).tolist()  # noqa: E731
    return {
        "rotation_rad": as_list(s.rotation_rad),
        "translation_m": as_list(s.translation_m),
        "timeshift_cam_imu_s": s.timeshift_cam_imu_s,
    }


def noise_record(noise: NoiseParams, std: dict) -> dict:
    """The three densities and their 1-sigma (None where there is none), for the diagnostics."""
    keys = ("accel_noise_density", "gyro_noise_density", "pixel_noise_std_px")
    return {k: float(getattr(noise, k)) for k in keys} | {
        f"{k}_std": (float(std[k]) if k in std else None) for k in keys
    }
