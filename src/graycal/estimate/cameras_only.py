"""Cameras only: every camera's intrinsics and the camera-to-camera extrinsics from the target
alone (Kalibr's ``kalibr_calibrate_cameras``), with 1-sigma. No IMU, no motion model: a
bundle adjustment over the target's poses.

**Epochs.** Frames of different cameras whose stamps lie within ``sync_tolerance_s`` of each
other were exposed together (a synchronised rig); each such group is an epoch ``e`` with one
target pose ``T_C0_W(e) = [R_e | t_e]`` in camera 0's frame (also for an epoch camera 0 did
not see). Camera ``n`` sees the target at epoch ``e`` through ``T_Cn_C0 = [R_n | t_n]``
(identity for camera 0):

    p_0 = R_e p_W + t_e,     p_n = R_n p_0 + t_n,     r = (π_n(p_n) - uv) / σ_n.

The rolling shutter is not modelled (stills, or slow motion); a moving rolling-shutter camera
belongs in the joint camera-IMU calibration.

The bundle adjustment's variables, residuals and Jacobian: ``cameras_only_problem``.
With ``options.target`` the target's corners become variables too (``released_target``).

**Start**: each camera's intrinsics from OpenCV (``initialize.intrinsics_from_corners``), its
per-frame poses by PnP, ``T̄_Cn_C0`` the chordal mean over the epochs both cameras saw.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from graycal.data.recording import CameraStream
from graycal.errors import InputError, InsufficientDataError
from graycal.estimate.batch.rig import RigLink, rig_links
from graycal.estimate.batch.robust_covariance import CovarianceInflation
from graycal.estimate.batch.sparse_lm import levenberg_marquardt
from graycal.estimate.cameras_only_problem import CamerasOnlyProblem, epoch_inflation
from graycal.estimate.corner_bias import CornerBias, corner_bias
from graycal.estimate.diagnostics import SelfCheck, SigmaInflation
from graycal.estimate.filter.motion_init import pnp_pose
from graycal.estimate.init.initialize import intrinsics_from_corners
from graycal.estimate.lens_symmetry import LensSymmetry, LensSymmetryOptions, decentering_columns, decentering_test
from graycal.estimate.released_target import (
    ReleasedPoints,
    TargetPoints,
    TargetReleaseOptions,
    release_threshold,
    similarity_to,
)
from graycal.estimate.state.calibration_blocks import (
    DEFAULT_FIXED,
    LENS_BLOCKS,
    check_fixed_names,
    lens_parameter_blocks,
)
from graycal.models.camera import make_camera
from graycal.models.params import Calibration, CameraCalibration, CameraStd


@dataclass(frozen=True)
class CamerasOnlyOptions:
    max_epochs: int = 400  # epochs used, evenly spread over the recording (each adds 6 variables)
    sync_tolerance_s: float = 1e-3  # frames of two cameras this close in time were exposed together
    min_corners: int = 8  # a frame with fewer target corners is not used
    fixed: tuple[str, ...] | None = None  # lens blocks held at their start; None: the camera model's default
    outlier_chi2: float = 18.42  # a corner with |r|²/σ² above this is dropped (2 dof, p = 1e-4)
    passes: int = 3  # solve / reweight passes
    correlation_window_s: float = 1.0  # windows of the sandwich that inflates the 1-sigma (robust_covariance); 0: off
    target: TargetReleaseOptions = TargetReleaseOptions()  # the target's corners as estimated points (released_target)
    lens_symmetry: LensSymmetryOptions = LensSymmetryOptions()  # the decentering test (lens_symmetry)


@dataclass(frozen=True, eq=False)
class CameraFitOnly:
    """One camera's fit in the cameras-only calibration: frames used, corners kept and
    rejected, the reprojection RMS of the kept ones, the corner noise, the corner-bias record
    (None until it is computed) and the decentering test (``lens_symmetry``; None for a model
    with tangential terms)."""

    frames: int
    corners: int
    rejected: int
    reprojection_rms_px: float
    pixel_noise_px: float
    corner_bias: CornerBias | None = None
    lens_symmetry: LensSymmetry | None = None

    def to_json(self) -> dict:
        out = {k: getattr(self, k) for k in ("frames", "corners", "rejected", "reprojection_rms_px", "pixel_noise_px")}
        for k in ("corner_bias", "lens_symmetry"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out


@dataclass(frozen=True, eq=False)
class CamerasOnlyDiagnostics:
    """The cameras-only run's record in ``Calibration.diagnostics``: the camera whose frame the
    extrinsics are relative to, each camera's fit (``CamerasOnlyResult.per_camera``), the epochs
    used, the runtime, warnings, the self-check (only where a corner bias matters: None means
    passed) and the 1-sigma inflation for the residuals' correlation over time."""

    reference_frame: str
    per_camera: dict[str, CameraFitOnly]
    epochs: int
    runtime_s: float
    warnings: tuple[str, ...] | None = None  # None: no corner-bias diagnostic ran
    self_check: SelfCheck | None = None
    sigma_inflation: SigmaInflation | None = None
    target_points: TargetPoints | None = None
    mode: str = "cameras only"

    def to_json(self) -> dict:
        out = {
            "mode": self.mode,
            "reference_frame": self.reference_frame,
            "per_camera": self.per_camera,
            "epochs": self.epochs,
            "runtime_s": self.runtime_s,
        }
        if self.warnings is not None:
            out["warnings"] = list(self.warnings)
        if self.self_check is not None:
            out["self_check"] = self.self_check
        if self.sigma_inflation is not None:
            out["sigma_inflation"] = self.sigma_inflation
        if self.target_points is not None:
            out["target_points"] = self.target_points
        return out


@dataclass(frozen=True, eq=False)
class CamerasOnlyResult:
    calibration: Calibration  # T_C_I of each camera is T_Cn_C0 (camera 0's frame stands in for the IMU's)
    links: tuple[RigLink, ...]
    per_camera: dict[str, CameraFitOnly]
    epochs: int
    runtime_s: float

    @property
    def diagnostics(self) -> CamerasOnlyDiagnostics:
        """The run's record (``calibration.diagnostics``)."""
        d = self.calibration.diagnostics
        assert isinstance(d, CamerasOnlyDiagnostics), "calibrate_cameras sets it"
        return d


def _frames(stream: CameraStream, min_corners: int):
    obs = stream.corners
    if obs is None:
        raise InsufficientDataError(stream.name, "no corner detections")
    return [k for k in range(obs.n_frames) if obs.counts()[k] >= min_corners]


def _start(stream: CameraStream, model: str, options: CamerasOnlyOptions):
    """OpenCV intrinsics and PnP poses ``{frame: (R_C_W, t_C_W)}`` of one camera."""
    frames = _frames(stream, options.min_corners)
    if len(frames) < 3:
        raise InsufficientDataError(stream.name, f"only {len(frames)} frames see >= {options.min_corners} corners")
    if stream.resolution is None:
        raise InputError(stream.name, "image resolution unknown")
    obs = stream.corners
    obj = [obs.frame(k)[2] for k in frames]
    img = [obs.frame(k)[1] for k in frames]
    intr, dist, *_ = intrinsics_from_corners(model, stream.resolution, obj, img, 60)
    cam = make_camera(model, intr, dist)
    poses = {}
    for k, o, u in zip(frames, obj, img):
        res = pnp_pose(cam, o, u)
        if res is not None:
            poses[k] = res[:2]
    return np.concatenate([intr, dist]), poses


def _epochs(streams: dict, poses: dict, tol: float) -> list[dict]:
    """Frames grouped into epochs (``{camera: frame}``, at most one frame per camera), in time order."""
    items = sorted((float(streams[c].t_s[k]), c, k) for c in streams for k in poses[c])
    out, t_first = [], None
    for t, c, k in items:
        if out and t - t_first <= tol and c not in out[-1]:
            out[-1][c] = k
        else:
            out.append({c: k})
            t_first = t
    return out


def _evenly(idx: list[int], n: int) -> list[int]:
    if n <= 0 or not idx:
        return []
    return [idx[i] for i in np.unique(np.linspace(0, len(idx) - 1, min(n, len(idx))).round().astype(int))]


def _subsample(epochs: list[dict], max_epochs: int) -> list[dict]:
    """At most ``max_epochs`` epochs, evenly spread: those seen by several cameras first (only
    they relate the cameras - at 25 and 20 Hz one frame in five is shared), then single-camera
    ones for the intrinsics."""
    if len(epochs) <= max_epochs:
        return epochs
    shared = [i for i, e in enumerate(epochs) if len(e) > 1]
    single = [i for i, e in enumerate(epochs) if len(e) == 1]
    pick = _evenly(shared, max_epochs)
    pick += _evenly(single, max_epochs - len(pick))
    return [epochs[i] for i in sorted(pick)]


def check_held(fixed: tuple[str, ...]) -> None:
    """A cameras-only calibration estimates the lens (``LENS_BLOCKS``) and the rig, so only lens
    blocks can be held (:class:`InputError` naming ``fixed`` otherwise)."""
    check_fixed_names(fixed)
    bad = sorted(set(fixed) - set(LENS_BLOCKS))
    if bad:
        raise InputError(
            "fixed",
            f"a cameras-only calibration holds lens parameters only ({', '.join(LENS_BLOCKS)}), not {', '.join(bad)}",
        )


def _fixed_for(model: str, fixed: tuple[str, ...] | None) -> tuple[str, ...]:
    """The lens blocks held at their start: ``fixed`` (:func:`check_held`), or the camera
    model's default."""
    if fixed is None:
        return tuple(b for b in DEFAULT_FIXED.get(model, ()) if b in LENS_BLOCKS)
    check_held(fixed)
    return tuple(fixed)


def _solve(prob: CamerasOnlyProblem, options: CamerasOnlyOptions, z0: np.ndarray | None = None):
    """LM solves from ``z0`` (zeros: the start) with outlier rejection and per-camera noise
    re-estimated between them."""
    z = np.zeros(prob.n) if z0 is None else z0
    sol = None
    for _ in range(max(1, options.passes)):
        sol = levenberg_marquardt(prob.residuals, prob.jacobian, z, 30, 1e-9, banded=(6 * prob.E, 5))
        z = sol.x
        f, r0 = sol.fun, 0
        for c in prob.cams:
            o = prob.obs[c]
            N = o["uv"].shape[0]
            e2 = np.sum(f[r0 : r0 + 2 * N].reshape(N, 2) ** 2, axis=1) * prob.sigma[c] ** 2  # px²
            kept = o["keep"] > 0
            params = prob.cols[c]["intr"][1].size + 6 * ("extr" in prob.cols[c]) + o["pose_share"]
            params += prob.target_share(c)
            prob.sigma[c] = float(np.sqrt(np.sum(e2[kept]) / max(2 * kept.sum() - params, 1)))
            o["keep"] = (e2 <= options.outlier_chi2 * prob.sigma[c] ** 2).astype(float)
            r0 += 2 * N
    sol = levenberg_marquardt(prob.residuals, prob.jacobian, z, 30, 1e-9, banded=(6 * prob.E, 5))
    return sol


def calibrate_cameras(
    streams: dict[str, CameraStream],
    models: dict[str, str],
    options: CamerasOnlyOptions = CamerasOnlyOptions(),
    progress=None,
    corners_per_tag: int = 0,
) -> CamerasOnlyResult:
    """Every camera of ``streams`` (with corners and resolution) and their extrinsics relative
    to the first (module docstring). ``models``: camera -> camera model name;
    ``corners_per_tag``: corner ``i`` belongs to tag ``i // corners_per_tag`` (4 on an
    AprilGrid; 0: a board without tags), for the corner-bias diagnostic."""
    t0 = time.perf_counter()
    cams = list(streams)
    params, poses, fixed = {}, {}, {}
    for c in cams:
        params[c], poses[c] = _start(streams[c], models[c], options)
        fixed[c] = _fixed_for(models[c], options.fixed)
    epochs = _subsample(_epochs(streams, poses, options.sync_tolerance_s), options.max_epochs)
    prob = CamerasOnlyProblem(streams, models, params, poses, epochs, fixed)
    sol = _solve(prob, options)
    sol, points = _release_target(prob, sol, options, corners_per_tag)
    info = prob.information(sol.jacobian)
    cov, inflation = info.border_covariance(), None
    if options.correlation_window_s > 0:
        inflation = epoch_inflation(prob, sol.jacobian, sol.fun, info, options.correlation_window_s)
        cov = inflation.apply(cov)
    _, _, est = prob.unpack(sol.x)
    if points.points is not None:
        est, cov = _scaled(prob, est, cov, points.points.scale)
    res = _result(prob, streams, models, est, cov, sol.fun, len(epochs), time.perf_counter() - t0)
    warnings, reasons = [], []
    biases = _corner_bias(prob, est, sol.fun, corners_per_tag, sol.jacobian, info, cov)
    symmetry = _lens_symmetry(prob, est, sol, info, options)
    per = {
        c: replace(fit, corner_bias=biases.get(c), lens_symmetry=symmetry.get(c)) for c, fit in res.per_camera.items()
    }
    for c, bias in biases.items():
        warnings += [f"{c}: {n}" for n in bias.notes()]
        reasons += [f"{c}: {r}" for r in bias.reasons()]
    warnings += [f"{c}: {n}" for c, test in symmetry.items() if (n := test.note(prob.models[c].name)) is not None]
    diag = CamerasOnlyDiagnostics(
        reference_frame=prob.cams[0],
        per_camera=per,
        epochs=res.epochs,
        runtime_s=res.runtime_s,
        warnings=tuple(warnings) if biases or symmetry else None,
        self_check=SelfCheck(False, tuple(reasons)) if reasons else None,
        sigma_inflation=None if inflation is None else _inflation_record(prob, inflation),
        target_points=points,
    )
    return replace(res, calibration=replace(res.calibration, diagnostics=diag), per_camera=per)


def _corner_bias(
    prob: CamerasOnlyProblem, est: dict, f: np.ndarray, corners_per_tag: int, J=None, info=None, cov=None
) -> dict[str, CornerBias]:
    """Each camera's :func:`~graycal.estimate.corner_bias.corner_bias` over its kept corners; a
    flagged bias's ``shift_sigma`` from this problem's information ``(JᵀJ)⁻¹ Jᵀ δ`` on the
    displacement whitened as the residual rows are, in the calibration columns' (inflated)
    1-sigma (none without ``J``, ``info`` and ``cov``: the bins only)."""
    out, r0, m = {}, 0, 6 * prob.E
    sigma = None if cov is None else np.sqrt(np.diag(cov))
    for c in prob.cams:
        o = prob.obs[c]
        N = o["uv"].shape[0]
        kept = np.flatnonzero(o["keep"] > 0)
        rows = (r0 + 2 * kept[:, None] + np.arange(2)).ravel()

        def shift_of(delta_px, rows=rows, w=1.0 / prob.sigma[c]):
            v = np.zeros(J.shape[0])
            v[rows] = (delta_px * w).ravel()
            return info.solve(np.asarray(J.T @ v))[m : prob.n_calibration] / sigma[: prob.n_calibration - m]

        e = -f[rows].reshape(-1, 2) * prob.sigma[c]  # observed minus model
        tag = o["corner_id"][kept] // corners_per_tag if corners_per_tag > 0 else None
        p, _, _ = est[c]
        k = len(prob.models[c].intrinsic_names)
        out[c] = corner_bias(e, o["uv"][kept], o["epoch"][kept], tag, p[k - 2 : k], None if cov is None else shift_of)
        r0 += 2 * N
    return out


def _lens_symmetry(prob: CamerasOnlyProblem, est: dict, sol, info, options: CamerasOnlyOptions) -> dict:
    """Each camera's decentering test (``lens_symmetry``) where its model has no tangential
    terms, the rows clustered in the sandwich's time windows (one per epoch when it is off)."""
    out, r0, window = {}, 0, options.correlation_window_s
    t = prob.t_epoch - prob.t_epoch.min()
    cluster = (np.floor(t / window).astype(int) if window > 0 else np.arange(t.size))[prob.row_epochs()]
    for c in prob.cams:
        o, cls = prob.obs[c], prob.models[c]
        N = o["uv"].shape[0]
        if "p1" not in cls.distortion_names:
            kept = np.flatnonzero(o["keep"] > 0)
            rows = r0 + 2 * kept[:, None] + np.arange(2)
            uv_model = o["uv"][kept] + sol.fun[rows] * prob.sigma[c]
            p, k = est[c][0], len(cls.intrinsic_names)
            dm = decentering_columns(uv_model, p[: k - 2], p[k - 2 : k])
            out[c] = decentering_test(
                sol.jacobian,
                sol.fun,
                info.solve,
                rows,
                dm,
                prob.sigma[c],
                cluster,
                prob.row_keep(),
                max(window, 0.0),
                options.lens_symmetry,
            )
        r0 += 2 * N
    return out


def _release_target(prob: CamerasOnlyProblem, sol, options: CamerasOnlyOptions, corners_per_tag: int) -> tuple:
    """The solve again with the target's corners released (``released_target``), kept where
    ``options.target`` says so: ``(solution, TargetPoints)``, the nominal solution (the
    released columns removed again) for ``mode="nominal"``, and for ``"auto"`` where the nominal
    fit's tags look larger or smaller than predicted by more than ``max_tag_bias_px`` (a flagged
    tag-scale bin of ``corner_bias``: a detector's bias in pixels, which released points would
    take up in part, moving the lens with it) or where the release test does not pass."""
    opts = options.target
    if opts.mode == "nominal":
        return sol, TargetPoints(opts.mode, float("nan"), 0, float("nan"))
    if opts.mode == "auto":
        _, _, est = prob.unpack(sol.x)
        biased = {
            c: max((abs(t.mean_px) for t in b.tag_scale if t.flagged), default=0.0)
            for c, b in _corner_bias(prob, est, sol.fun, corners_per_tag).items()
        }
        biased = {c: v for c, v in biased.items() if v > opts.max_tag_bias_px}
        if biased:
            worst = ", ".join(f"{c} {v:.2f} px" for c, v in biased.items())
            why = f"its tags look larger or smaller than predicted ({worst}): a detector bias that released points would take up in part"
            return sol, TargetPoints(opts.mode, float("nan"), 0, float("nan"), held_for=why)
    rel = prob.release(opts.min_frames)
    if rel is None:
        return sol, TargetPoints(opts.mode, float("nan"), 0, float("nan"))
    z0 = np.concatenate([sol.x, np.zeros(rel.size)])
    first = levenberg_marquardt(prob.residuals, prob.jacobian, z0, 30, 1e-9, banded=(6 * prob.E, 5))
    statistic = float(np.sum(sol.fun**2) - np.sum(first.fun**2))  # ΔC / σ², the nominal fit's corners and σ
    threshold = float(release_threshold(rel.size, opts.z_min))
    if opts.mode == "auto" and statistic <= threshold:
        prob.unrelease()  # the test's solve changed neither the kept corners nor σ
        return sol, TargetPoints(opts.mode, statistic, rel.size, threshold)
    released = _solve(prob, replace(options, passes=1), first.x)  # the outliers and σ once more, for the released model
    points = rel.nominal_m + rel.offsets_m(released.x)
    s, R, t = similarity_to(points, rel.nominal_m)
    aligned = ReleasedPoints(rel.ids, points @ (s * R).T + t, rel.nominal_m, s)
    record = TargetPoints(opts.mode, statistic, rel.size, threshold, aligned)
    return released, record


def _scaled(prob: CamerasOnlyProblem, est: dict, cov: np.ndarray, s: float) -> tuple[dict, np.ndarray]:
    """The cameras' translations (and their covariance) in the released target's nominal
    gauge: scaled by the gauge similarity's ``s`` (``released_target``)."""
    d = np.ones(cov.shape[0])
    out = dict(est)
    for c in prob.cams[1:]:
        p, R, t = est[c]
        out[c] = (p, R, s * t)
        j = prob.cols[c]["extr"] - 6 * prob.E
        d[j + 3 : j + 6] = s
    return out, cov * d[:, None] * d[None, :]


def _inflation_record(prob: CamerasOnlyProblem, inflation: CovarianceInflation) -> SigmaInflation:
    """Per camera and block (``focal``, ``principal_point``, ``distortion``, ``rotation``,
    ``translation`` of ``T_Cn_C0``) the largest factor its 1-sigma was multiplied by."""
    d, m, factors = inflation.sigma_factor, 6 * prob.E, {}
    for c in prob.cams:
        col, free = prob.cols[c]["intr"]
        names = lens_parameter_blocks(prob.models[c].name)
        per = {}
        for j, i in enumerate(free):
            per[names[i]] = max(per.get(names[i], 1.0), float(d[col - m + j]))
        if "extr" in prob.cols[c]:
            j = prob.cols[c]["extr"] - m
            per["rotation"], per["translation"] = float(d[j : j + 3].max()), float(d[j + 3 : j + 6].max())
        factors[c] = per
    return SigmaInflation(inflation.window_s, inflation.clusters, inflation.probes, factors)


def _result(prob: CamerasOnlyProblem, streams, models, est, cov, f, epochs, runtime) -> CamerasOnlyResult:
    m = 6 * prob.E
    cameras, stds, per, index, values = {}, {}, {}, {}, {}
    r0 = 0
    for c in prob.cams:
        p, R, t = est[c]
        cls = prob.models[c]
        k = len(cls.intrinsic_names)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        cameras[c] = CameraCalibration(models[c], tuple(streams[c].resolution), p[:k], p[k:], T, 0.0, 0.0)
        col, free = prob.cols[c]["intr"]
        sd = np.full(p.size, np.nan)
        sd[free] = np.sqrt(np.diag(cov)[col - m : col - m + free.size])
        ext = np.full(6, np.nan)
        index[c] = np.full(6, -1)
        if "extr" in prob.cols[c]:
            j = prob.cols[c]["extr"] - m
            ext = np.sqrt(np.diag(cov)[j : j + 6])
            index[c] = np.arange(j, j + 6)
        stds[c] = CameraStd(sd[:k], sd[k:], None, ext[:3], ext[3:], None)
        values[c] = (R, t)
        o = prob.obs[c]
        N = o["uv"].shape[0]
        kept = o["keep"] > 0
        e = f[r0 : r0 + 2 * N].reshape(N, 2)[kept] * prob.sigma[c]
        per[c] = CameraFitOnly(
            frames=o["frames"],
            corners=int(kept.sum()),
            rejected=int(N - kept.sum()),
            reprojection_rms_px=float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
            pixel_noise_px=prob.sigma[c],
        )
        r0 += 2 * N
    links = tuple(rig_links(values, cov, index, tuple(prob.cams)))
    for link in links:
        stds[link.camera] = replace(
            stds[link.camera],
            T_cn_cnm1_rotation_rad=link.rotation_std_rad,
            T_cn_cnm1_translation_m=link.translation_std_m,
        )
    cal = Calibration(cameras, camera_std=stds)
    return CamerasOnlyResult(cal, links, per, epochs, runtime)
