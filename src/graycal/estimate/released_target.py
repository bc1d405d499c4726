"""The target's corners as estimated points (object release): a printed target is not exactly
where its specification puts it, and a calibration that takes the nominal points as exact
puts the difference into the intrinsics, by an amount that depends on which poses were filmed.

**Model.** Corner ``i`` of the target sits at ``p_W,i + δ_i`` (target frame, metres), ``δ_i`` a
free 3-vector for every corner seen in at least ``min_frames`` frames (the others stay nominal).
A residual's derivative with respect to ``δ_i`` is its derivative with respect to the epoch's
translation times the epoch's rotation: ``∂r/∂δ_i = (∂r/∂t_e) R_e`` (``p_0 = R_e p_W + t_e``).

**Gauge.** A similarity of the whole target (3 rotations, 3 translations, one scale) changes
no projection: it moves into the poses (``R_e' = R_e Rᵀ``, ``t_e' = s t_e - R_e' t``) and the
camera-frame points scale by ``s``, which a projection does not see. The solve holds seven
coordinates to fix it: all of a corner ``a`` and a corner ``b`` far from it, and the normal
coordinate of a third corner ``c`` far from the line ``ab``. Afterwards the points are moved
by the similarity that best maps them onto the nominal ones (Umeyama's least squares, equal
weights), so the reported target is on average the nominal one, and every translation between
cameras scales by the same ``s`` (``t_n' = s t_n``). The intrinsics are gauge-invariant.

**When.** Releasing adds ``3 n - 7`` variables. It is kept only where the data ask for it: the
fit's cost must drop by more than its chi-square's mean plus ``z_min`` standard deviations,
``(C_nominal - C_released) / σ² > k + z_min √(2 k)``, ``k = 3 n - 7``, both costs over the
nominal fit's corners and in its corner variance ``σ²`` (a released target's own, smaller
``σ²`` would only make the statistic larger): a target as specified keeps its nominal points. Released points also take
up part of a detector's bias in pixels (every tag looking larger or smaller than it is, which
in metres grows with the distance), and move the lens with it; so the default does not try a
release where the nominal fit's tags look larger or smaller than predicted by more than
``max_tag_bias_px``: a print stretched by 0.1 % makes a 50-px tag 0.05 px larger.

This is Strobl and Hirzinger's object release (OpenCV's ``calibrateCameraRO``), with the
gauge fixed by seven coordinates rather than by fixing two points' distances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.errors import InputError


@dataclass(frozen=True)
class TargetReleaseOptions:
    mode: str = "auto"  # "auto": released when the test passes; "nominal": never; "released": always
    min_frames: int = 20  # a corner seen in fewer frames keeps its nominal position
    z_min: float = 10.0  # the test's margin in standard deviations of the chi-square
    max_tag_bias_px: float = 0.05  # "auto" keeps the nominal target where tags look this much larger or smaller

    def __post_init__(self):
        if self.mode not in RELEASE_MODES:
            raise InputError("target", f"unknown target-point mode {self.mode!r} (one of {', '.join(RELEASE_MODES)})")


RELEASE_MODES = ("auto", "nominal", "released")


@dataclass(frozen=True, eq=False)
class ReleasedColumns:
    """Which corner coordinates are variables: ``ids`` (sorted) with their nominal points, and
    per id and axis the variable's index (``-1``: held for the gauge, or not released)."""

    ids: np.ndarray  # (n,) corner ids
    nominal_m: np.ndarray  # (n, 3) nominal points, target frame
    columns: np.ndarray  # (n, 3) variable index or -1

    @property
    def size(self) -> int:
        return int(np.sum(self.columns >= 0))

    def offsets_m(self, z: np.ndarray) -> np.ndarray:
        """``δ`` (n, 3) from the variables ``z`` (the whole vector)."""
        out = np.zeros(self.columns.shape)
        m = self.columns >= 0
        out[m] = z[self.columns[m]]
        return out

    def rows(self, corner_id: np.ndarray) -> np.ndarray:
        """The row of ``ids`` of each corner id (all must be among ``ids``)."""
        return np.searchsorted(self.ids, corner_id)


def release_columns(
    corner_id: np.ndarray, p_W_m: np.ndarray, frame: np.ndarray, first_column: int, min_frames: int
) -> ReleasedColumns | None:
    """The released coordinates of every corner id seen in at least ``min_frames`` distinct
    frames (``corner_id``, ``p_W_m``, ``frame``: one row per observation, all cameras), numbered
    from ``first_column``; None when fewer than four corners qualify (nothing to release)."""
    ids, first = np.unique(corner_id, return_index=True)
    nominal = np.asarray(p_W_m, float)[first]
    frames_seen = np.array([np.unique(frame[corner_id == i]).size for i in ids])
    ok = frames_seen >= min_frames
    if ok.sum() < 4:
        return None
    rows = np.flatnonzero(ok)
    pts = nominal[rows]
    a = rows[0]
    b = rows[int(np.argmax(np.linalg.norm(pts - nominal[a], axis=1)))]
    ab = nominal[b] - nominal[a]
    off_line = np.linalg.norm(np.cross(ab, pts - nominal[a]), axis=1)
    c = rows[int(np.argmax(off_line))]
    free = np.zeros((ids.size, 3), bool)
    free[rows] = True
    free[a] = free[b] = False
    normal = _plane_normal_axis(nominal)
    free[c, normal] = False
    columns = np.full((ids.size, 3), -1)
    columns[free] = first_column + np.arange(int(free.sum()))
    return ReleasedColumns(ids, nominal, columns)


def _plane_normal_axis(points: np.ndarray) -> int:
    """The axis along which a (planar) target's points vary least: its normal (z for every
    target graycal knows)."""
    return int(np.argmin(np.ptp(points, axis=0)))


def similarity_to(points: np.ndarray, reference: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, R, t)`` minimising ``Σ |s R p_i + t - q_i|²`` (Umeyama 1991): with the centred
    sets ``P``, ``Q`` and ``Σ = Qᵀ P / n = U D Vᵀ``, ``R = U S Vᵀ`` (``S`` makes ``det R = 1``),
    ``s = tr(D S) / (|P|² / n)``, ``t = q̄ - s R p̄``."""
    p, q = np.asarray(points, float), np.asarray(reference, float)
    pm, qm = p.mean(axis=0), q.mean(axis=0)
    P, Q = p - pm, q - qm
    U, D, Vt = np.linalg.svd(Q.T @ P / len(p))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / (np.sum(P**2) / len(p)))
    return s, R, qm - s * R @ pm


def release_threshold(dof: int, z_min: float) -> float:
    """The chi-square statistic above which the released target is kept (module docstring)."""
    return dof + z_min * np.sqrt(2.0 * dof)


@dataclass(frozen=True, eq=False)
class ReleasedPoints:
    """A released target's corners: ids, the estimated points (target frame, the nominal gauge),
    the nominal ones, and the gauge similarity's scale ``s``."""

    ids: np.ndarray
    points_m: np.ndarray
    nominal_m: np.ndarray
    scale: float

    def summary_mm(self) -> dict:
        """The offsets from the specification: rms in the target's plane and along its normal,
        and the largest, in millimetres."""
        d = (self.points_m - self.nominal_m) * 1e3
        normal = _plane_normal_axis(self.nominal_m)
        plane = [k for k in range(3) if k != normal]
        return {
            "rms_in_plane_mm": float(np.sqrt(np.mean(np.sum(d[:, plane] ** 2, axis=1)))),
            "rms_normal_mm": float(np.sqrt(np.mean(d[:, normal] ** 2))),
            "max_mm": float(np.max(np.linalg.norm(d, axis=1))),
        }

    def to_json(self) -> dict:
        return self.summary_mm() | {
            "scale": self.scale,
            "points_m": [[int(i), *map(float, p)] for i, p in zip(self.ids, self.points_m)],
        }


@dataclass(frozen=True, eq=False)
class TargetPoints:
    """What the calibration did with the target's corners: the mode, the release test
    (statistic, its degrees of freedom and threshold; NaN where it did not run: too few corners
    seen often enough, or ``held_for`` says why), and the released points (None: the nominal
    target was kept)."""

    mode: str
    statistic: float
    dof: int
    threshold: float
    points: ReleasedPoints | None = None
    held_for: str = ""  # why an "auto" release was not tried (empty: it was, or the mode said no)

    @property
    def released(self) -> bool:
        return self.points is not None

    def note(self) -> str:
        """One line for the console and the report."""
        if self.points is None:
            if self.mode == "nominal":
                return "target corners held as specified (target-point mode nominal)"
            if self.held_for:
                return f"target corners kept as specified: {self.held_for}"
            if not np.isfinite(self.statistic):
                return "target corners kept as specified: too few are seen in enough frames to release them"
            return (
                f"target corners kept as specified: release statistic {self.statistic:.0f} "
                f"below its threshold {self.threshold:.0f}"
            )
        s = self.points.summary_mm()
        return (
            f"target corners released ({self.points.ids.size}): offsets from the specification rms "
            f"{s['rms_in_plane_mm']:.2f} mm in the plane, {s['rms_normal_mm']:.2f} mm along its normal, "
            f"largest {s['max_mm']:.2f} mm"
        )

    def to_json(self) -> dict:
        out = {
            "released": self.released,
            "mode": self.mode,
            "statistic": self.statistic,
            "dof": self.dof,
            "threshold": self.threshold,
        }
        if self.held_for:
            out["held_for"] = self.held_for
        return out if self.points is None else out | {"points": self.points}


def released_points_of(cal) -> ReleasedPoints | None:
    """The released target points a cameras-only calibration carries (``graycal
    calibrate-cameras``: its run record, or its ``calibration.json`` read back, whose points
    have no nominal ones beside them - those come from the recording, :func:`with_target_points`);
    None for any other calibration or a target kept as specified."""
    d = cal.diagnostics
    if not isinstance(d, dict):
        tp = getattr(d, "target_points", None)
        return tp.points if isinstance(tp, TargetPoints) else None
    tp = d.get("target_points") if d.get("mode") == "cameras only" else None
    if not isinstance(tp, dict) or not tp.get("released"):
        return None
    try:
        rows = np.array(tp["points"]["points_m"], float).reshape(-1, 4)
        scale = float(tp["points"].get("scale", 1.0))
    except (KeyError, TypeError, ValueError) as e:
        raise InputError("initial", f"its target_points are malformed ({e})") from None
    if not np.all(np.isfinite(rows)):
        raise InputError("initial", "its target_points are not all finite")
    return ReleasedPoints(rows[:, 0].astype(int), rows[:, 1:], np.full((rows.shape[0], 3), np.nan), scale)


MAX_RELEASE_OFFSET_M = 0.01  # released points further than this from the recording's nominal ones are another target's


def with_target_points(rec, cameras: list[str], points: ReleasedPoints):
    """``rec`` with the target points of ``cameras``' corners replaced by the released ones, by
    corner id (corners the release did not estimate keep theirs), and ``points`` with the
    recording's nominal points beside them. An :class:`InputError` naming ``initial`` where an
    id is unknown to the recording or a point lies more than ``MAX_RELEASE_OFFSET_M`` from its
    nominal one: the points belong to another target."""
    from dataclasses import replace

    order = np.argsort(points.ids)
    ids, pts = points.ids[order], points.points_m[order]
    nominal = np.full(pts.shape, np.nan)
    streams = dict(rec.cameras)
    for c in cameras:
        o = streams[c].corners
        if o is None:
            continue
        k = np.clip(np.searchsorted(ids, o.corner_id), 0, max(ids.size - 1, 0))
        hit = ids[k] == o.corner_id
        nominal[k[hit]] = o.p_W_m[hit]
        p_W = np.array(o.p_W_m, float)
        p_W[hit] = pts[k[hit]]
        streams[c] = replace(streams[c], corners=replace(o, p_W_m=p_W))
    seen = np.all(np.isfinite(nominal), axis=1)
    if not seen.any():
        raise InputError("initial", "its released target points share no corner id with this recording's target")
    far = np.linalg.norm(pts[seen] - nominal[seen], axis=1).max()
    if far > MAX_RELEASE_OFFSET_M:
        raise InputError(
            "initial",
            f"its released target points lie up to {1e3 * far:.1f} mm from this recording's target: another target",
        )
    return replace(rec, cameras=streams), ReleasedPoints(ids[seen], pts[seen], nominal[seen], points.scale)
