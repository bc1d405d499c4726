"""Initialisation from raw data: a starting calibration and honest prior 1-sigma, no truth.

1. **Intrinsics** by Zhang's method (``cv2.calibrateCameraExtended``) on up to
   ``max_frames`` frames spread over the recording (rolling shutter ignored at this stage),
   mapped to the chosen model; their 1-sigma from OpenCV's.
2. **Target poses** ``T_W_C(t_k)`` by PnP in every frame with the target.
3. **Time delay** over ``±time_search_s`` (1 s): for every lag τ (5-ms steps) the camera's
   body rates ``ω_C,k`` (from consecutive PnP rotations) are regressed on the gyro,
   ``y_g(t_k + τ) = G ω_C,k + b`` (linear least squares in G, b; one pseudo-inverse for all
   lags), and the local minima of that fit's mean squared residual are the candidates, each
   refined by a parabola, best first (``t_imu = t_cam + τ``). The full 3-D rates decide:
   quasi-periodic motion repeats its angular *speed* (the correlation of ``|ω_C|`` with
   ``|y_g|``, also computed and reported) but not the direction of every axis at once. A second
   candidate within ``ambiguous_delay_ratio`` of the best is reported with both values.
4. **Rotation and gyro intrinsics** from the best lag's ``G = S_g M_g R_I_C`` (RQ decomposition,
   U upper triangular with a positive diagonal); when that gives an implausible gyro (a poorly
   excited axis leaves ``G`` undetermined) the rotation alone by orthogonal Procrustes.
5. **Gravity and translation**: with PnP accelerations ``a_W_C`` (second differences of
   smoothed camera positions) and the accelerometer taken at face value,
   ``a_W_C - R_W_I y_a = g_W + (R̈_W_I) t_I_C`` is linear in (g_W, t_I_C) with ``R̈ = R (ω̇× +
   ω×ω×)`` from the corrected gyro. ``|g|`` is then normalised; ``t_C_I`` is kept only if its
   own 1-sigma from the fit is below 30 mm (otherwise zero with a 100-mm prior, and a warning).
5b. **Line delay** (unless held): the rolling shutter's, from the fastest frames' PnP residuals
   with each corner's ray turned by the gyro's rotation over its row's read-out
   (``init.line_delay``); 0 where that does not lower them by a fifth. A short filter run over
   the first seconds then refines the rest (``init.start_window``), with the delay and the line
   delay held at that split where there is one, else splitting them itself.
6. **Prior 1-sigma** from each step's residuals (3x, floored), so the filter's prior is honest.
7. **Degeneracy**: too few target frames is an error; little rotation about a camera axis, an
   ambiguous correlation peak or an unobservable translation are warnings in plain words.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.linalg import rq
from scipy.signal import savgol_filter

from graycal.data.recording import ImuSamples, Recording
from graycal.errors import InputError, InsufficientDataError
from graycal.estimate.filter.imu_track import ImuTrack
from graycal.estimate.filter.motion_init import pnp_from_rays
from graycal.estimate.init.line_delay import LineDelayGuess, image_speed, line_delay_from_corners
from graycal.estimate.init.options import InitOptions
from graycal.estimate.init.start_window import refine_on_window
from graycal.estimate.state.calibration_blocks import PriorSigmas
from graycal.geometry import make_transform, so3
from graycal.models.camera import camera_model_class, make_camera
from graycal.models.imu import TriadIntrinsics, correct_triad
from graycal.models.params import STANDARD_GRAVITY_M_S2, Calibration, CameraCalibration, ImuCalibration

DEG = np.pi / 180.0
MIN_TARGET_FRAMES = 30


@dataclass(frozen=True)
class DelayCandidate:
    """A local minimum of the delay search's gyro-model residual: its delay, the mean squared
    residual [rad²/s²] there and the angular-speed correlation; after the calibration, the
    residual with the result's rotation and gyro intrinsics held (``residual_at_result``,
    ``InitResult.gyro_residual``) and whether the result's delay sits at it (``at_result``)."""

    timeshift_s: float
    residual: float
    correlation: float
    residual_at_result: float | None = None
    at_result: bool | None = None

    def to_json(self) -> dict:
        out: dict = {"timeshift_s": self.timeshift_s, "residual": self.residual, "correlation": self.correlation}
        if self.at_result is not None:
            out |= {"residual_at_result": self.residual_at_result, "at_result": self.at_result}
        return out


@dataclass(frozen=True, eq=False)
class InitResult:
    calibration: Calibration
    priors: PriorSigmas
    warnings: tuple[str, ...]
    correlation_lag_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    correlation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rotation_rms_deg: np.ndarray = field(default_factory=lambda: np.zeros(3))  # about camera x, y, z
    intrinsics_rms_px: float = float("nan")
    frames_with_target: int = 0
    delay_residual: np.ndarray = field(default_factory=lambda: np.zeros(0))  # gyro-model mse at each correlation lag
    delay_candidates: tuple[DelayCandidate, ...] = ()  # best first
    rotation_fit: str = "linear"  # "linear" (G = S M R, RQ) or "procrustes" (rotation only, the intrinsics implausible)
    time_search_s: float = 1.0
    rate_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # camera clock, mid-pair
    camera_rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # from PnP pairs, in C
    line_delay: LineDelayGuess | None = None  # line_delay.line_delay_from_corners (0 frames: held fixed)

    def gyro_residual(self, imu: ImuSamples, R_C_I: np.ndarray, gyro: TriadIntrinsics, timeshift_s: float) -> float:
        """Mean squared difference [rad²/s²] between the gyro at ``t + timeshift_s``, corrected
        by ``gyro``, and the camera's PnP rates turned into I by ``R_C_I``: the delay search's
        gyro model with a calibration's rotation and gyro intrinsics held instead of a free
        linear fit (which a periodic motion can match at a shifted delay); inf where the IMU
        covers under half of the frames."""
        t = self.rate_times_s + timeshift_s
        inside = (t >= imu.t_s[0]) & (t <= imu.t_s[-1])
        if inside.sum() < 0.5 * max(t.size, 1):
            return float("inf")
        y = np.stack([np.interp(t[inside], imu.t_s, imu.gyro_rad_s[:, i]) for i in range(3)], -1)
        r = correct_triad(y, gyro.scale, gyro.misalignment, gyro.bias) - self.camera_rates_rad_s[inside] @ R_C_I
        return float(np.mean(r * r))

    def delay_residual_at(self, timeshift_s: float) -> float:
        """The gyro-model mse at ``timeshift_s`` (interpolated; inf outside the search)."""
        ok = np.isfinite(self.delay_residual)
        if not ok.any() or not (self.correlation_lag_s[ok][0] <= timeshift_s <= self.correlation_lag_s[ok][-1]):
            return float("inf")
        return float(np.interp(timeshift_s, self.correlation_lag_s[ok], self.delay_residual[ok]))


def intrinsics_from_corners(model_name, resolution, obj, img, max_frames):
    """OpenCV's calibration of one camera from at most ``max_frames`` of its frames' corners
    (``obj``, ``img``: per frame object points and pixels): intrinsics, distortion, their
    1-sigma and the reprojection RMS [px]; pinhole-radial with the principal point held at the
    image centre. The frames are spread in time over those whose corners' bounding box covers
    at least half of what the best-covered tenth cover: a target cut by the image border to a
    strip (vigorous motion) leaves the focal length free, and with many such frames OpenCV's
    answer can be a tenth of the truth. Where the fit's rms exceeds :data:`RS_SUSPECT_RMS_PX`
    it is tried again on the half of those frames whose corners move least between frames
    (a rolling shutter under fast motion bends the target, which this static fit cannot
    follow, and the focal length comes out long; docs/results/README.md), and the
    lower rms kept. A focal length outside 0.1-10 image widths is tried
    again on the best-covered quarter of the frames, and refused if it stays so."""
    w, h = resolution
    coverage = np.array([np.ptp(u[:, 0]) * np.ptp(u[:, 1]) / (w * h) for u in img])
    wide = np.flatnonzero(coverage >= 0.5 * np.quantile(coverage, 0.9))
    out = _calibrate_opencv(model_name, resolution, obj, img, wide, max_frames)
    if out[4] > RS_SUSPECT_RMS_PX:  # a rolling shutter under fast motion bends the target
        speed = image_speed(obj, img)
        slow = wide[speed[wide] <= np.median(speed[wide])]
        if slow.size >= 10:
            retry = _calibrate_opencv(model_name, resolution, obj, img, slow, max_frames)
            out = retry if retry[4] < out[4] else out
    if not _plausible_focal(out[0][0], w, h):
        best = np.argsort(coverage)[::-1][: max(max_frames, len(obj) // 4)]
        out = _calibrate_opencv(model_name, resolution, obj, img, np.sort(best), max_frames)
        if not _plausible_focal(out[0][0], w, h):
            raise InsufficientDataError(
                "camera",
                f"the target's corners do not determine the focal length (OpenCV's calibration gives {out[0][0]:.3g} px "
                f"for a {w}x{h} image): film the target whole and from several angles",
            )
    return out


RS_SUSPECT_RMS_PX = 2.5  # above it the static fit is retried on the slower half of the frames


def _plausible_focal(f_px: float, w: int, h: int) -> bool:
    """A focal length between a 170-deg fisheye's and a 10-deg telephoto's for this image."""
    return bool(np.isfinite(f_px) and 0.1 * max(w, h) < f_px < 10.0 * max(w, h))


def _calibrate_opencv(model_name, resolution, obj, img, frames: np.ndarray, max_frames: int):
    """:func:`intrinsics_from_corners` on at most ``max_frames`` of ``frames``, spread over them."""
    cls = camera_model_class(model_name)
    w, h = resolution
    n = len(frames)
    pick = frames[np.unique(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int))]
    o = [(obj[i] * [1.0, 1.0, 0.0]).astype(np.float32) for i in pick]  # a start: released corners flattened
    p = [img[i].astype(np.float32).reshape(-1, 1, 2) for i in pick]
    f0 = 0.8 * max(w, h)
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1]], dtype=np.float64)
    if model_name == "pinhole-equi":
        o4 = [x.reshape(-1, 1, 3).astype(np.float64) for x in o]
        p4 = [x.astype(np.float64) for x in p]
        rms, K, D, _, _ = cv2.fisheye.calibrate(
            o4, p4, (w, h), K0, np.zeros(4), flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        )
        intr = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        # OpenCV's fisheye calibration reports no 1-sigma. Its k1..k4 trade off against each other
        # where the corners cover the image's centre only (a simulated 640x512 fisheye: 0.2 off in
        # k3), so each gets 0.1 - a prior of 0.3 that lets the data, not this start, decide
        return intr, D.reshape(-1), np.r_[0.02 * intr[:2], 5.0, 5.0], np.full(4, 0.1), float(rms)
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3
    if model_name == "pinhole-radial":
        flags |= cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_PRINCIPAL_POINT
        K0[0, 2], K0[1, 2] = w / 2.0, h / 2.0
    rms, K, dist, _, _, std_intr, _, _ = cv2.calibrateCameraExtended(o, p, (w, h), K0, np.zeros(5), flags=flags)
    s = std_intr.reshape(-1)
    dist = dist.reshape(-1)
    if model_name == "pinhole-radial":
        return np.array([K[0, 0], K[0, 2], K[1, 2]]), dist[:2], np.array([s[0], 0.0, 0.0]), s[4:6], float(rms)
    if cls.name == "pinhole-radtan":
        return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]), dist[:4], s[:4], s[4:8], float(rms)
    raise InputError("camera_model", f"initialisation does not support {model_name}")


def _uniform(t, y, grid):
    return (
        np.stack([np.interp(grid, t, y[:, i]) for i in range(y.shape[1])], -1) if y.ndim == 2 else np.interp(grid, t, y)
    )


def check_imu_units(rec: Recording) -> None:
    """Unit and column mistakes that the IMU data show by themselves (InputError naming them):
    the accelerometer's median magnitude is gravity plus motion (3-100 m/s²); near 1 it is in g;
    a gyro whose median magnitude is that of gravity while the accelerometer's is small means
    swapped columns. (A gyro in deg/s shows only against the camera: see _rotation_and_gyro.)"""
    src = f"{rec.source} (IMU)"
    a = float(np.median(np.linalg.norm(rec.imu.accel_m_s2, axis=1)))
    w = float(np.median(np.linalg.norm(rec.imu.gyro_rad_s, axis=1)))
    if 5.0 < w < 25.0 and a < 5.0:
        raise InputError(
            src,
            f"the gyro columns look like accelerations (median |gyro| {w:.2f}, median |accel| {a:.2f}): "
            "gyro and accelerometer columns swapped?",
        )
    if 0.5 < a < 2.5:
        raise InputError(
            src,
            f"the accelerometer looks like it is in g (median |accel| {a:.2f}, expected about 9.8 m/s^2): "
            "give m/s^2 (--accel-unit g for a plain CSV log)",
        )
    if not 3.0 < a < 100.0:
        raise InputError(
            src, f"median |accel| is {a:.3g}, not gravity plus motion (3-100 m/s^2): wrong unit or columns"
        )


def _pose_jumps(R_WC: np.ndarray, t_k: np.ndarray, min_jump_deg: float = 60.0, max_run: int = 10) -> np.ndarray:
    """Frames whose pose jumps away and back: the sequence is cut where the rotation between
    neighbouring frames exceeds ``max(10 x the median step, min_jump_deg)``, and runs of at most
    ``max_run`` frames are marked (never half the recording). A half-turned or mirrored corner
    labelling makes a 180-deg jump that no hand-held motion makes between two frames (the
    reference motion turns 5 deg per 40 ms); a few consecutive frames can share it."""
    n = t_k.size
    if n < 3:
        return np.zeros(n, dtype=bool)
    step = np.rad2deg(np.linalg.norm(so3.log(np.einsum("nji,njk->nik", R_WC[:-1], R_WC[1:])), axis=1))
    cut = np.flatnonzero(step > max(10.0 * float(np.median(step)), min_jump_deg))  # cut between frame c and c + 1
    out = np.zeros(n, dtype=bool)
    if cut.size == 0:
        return out
    for a, b in zip(np.r_[0, cut + 1], np.r_[cut + 1, n]):
        if b - a <= max_run and (b - a) < n // 2:
            out[a:b] = True
    return out


def _speed_correlation(imu: ImuTrack, t_w: np.ndarray, w_C: np.ndarray, search_s: float, step: float = 0.005):
    """Correlation of the camera's angular speed ``|ω_C|(t)`` with the gyro's ``|y_g|(t + τ)``
    over ``τ`` in ``±search_s`` (``-inf`` where less than half the frames overlap the IMU)."""
    grid = np.arange(t_w[0], t_w[-1], step)
    sc = _uniform(t_w, np.linalg.norm(w_C, axis=1), grid)
    sc = (sc - sc.mean()) / (sc.std() + 1e-12)
    lags = np.arange(-search_s, search_s + step / 2, step)
    speed_g = np.linalg.norm(imu.gyro, axis=1)
    corr = np.full(lags.size, -np.inf)
    for i, tau in enumerate(lags):
        tg = grid + tau
        ok = (tg >= imu.t_first) & (tg <= imu.t_last)
        if ok.sum() < 0.5 * grid.size:
            continue
        corr[i] = np.corrcoef(sc[ok], np.interp(tg[ok], imu.t_s, speed_g))[0, 1]
    return lags, corr


def _parabola_vertex(x: np.ndarray, y: np.ndarray, i: int) -> float:
    """Abscissa of the parabola's vertex through ``(x, y)[i-1:i+2]`` (``x[i]`` at an end or a
    flat/concave triple); ``x`` uniformly spaced."""
    if not (0 < i < x.size - 1) or not np.all(np.isfinite(y[i - 1 : i + 2])):
        return float(x[i])
    a, b, c = y[i - 1 : i + 2]
    den = a - 2 * b + c
    return float(x[i] + 0.5 * (x[1] - x[0]) * (a - c) / den) if den > 0 else float(x[i])


def _delay_candidates(
    lags: np.ndarray, resid: np.ndarray, corr: np.ndarray, fit, max_candidates: int = 4, min_separation_s: float = 0.03
) -> list[DelayCandidate]:
    """Local minima of the 3-D gyro-model residual ``mse(τ)`` (``y_g(t_w + τ) = G ω_C + b`` fitted
    at every lag), each refined by a parabola, best first, at least ``min_separation_s`` apart.
    Unlike the speed correlation this uses the direction of the rotation, so a quasi-periodic
    motion whose speed repeats still has one clear minimum when its axes move differently."""
    ok = np.isfinite(resid)
    lower_left = np.r_[True, resid[1:] <= resid[:-1]]
    lower_right = np.r_[resid[:-1] <= resid[1:], True]
    minima = np.flatnonzero(ok & lower_left & lower_right)
    out: list[DelayCandidate] = []
    for i in minima[np.argsort(resid[minima])]:
        tau = _parabola_vertex(lags, resid, int(i))
        if any(abs(tau - c.timeshift_s) < min_separation_s for c in out):
            continue
        G, _, mse = fit(tau)
        if np.linalg.det(G) <= 0:  # a mirrored rotation (-R fits a motion shifted by half its period): not a candidate
            continue
        out.append(DelayCandidate(tau, mse, float(corr[i])))
        if len(out) == max_candidates:
            break
    out.sort(key=lambda c: c.residual)
    return out


UNIT_EVIDENCE_SIGMAS = 3.0  # how far (in its own 1-sigma) the gyro's scale must be from 1 to be refused


def _check_gyro_unit(w_C: np.ndarray, y_g: np.ndarray, camera: str, warnings: list[str]) -> None:
    """Whether the gyro's rates are the camera's in rad/s, on evidence that holds with noisy poses.

    The forward fit ``y_g = G ω_C + b`` has the noisy regressor: PnP rates from partly seen or
    distant targets carry noise comparable to the motion, which shrinks ``G`` toward 0 (on valid
    recordings far enough to look like a wrong unit). The reverse fit ``ω_C = A y_g + c`` has the precise one
    (the gyro), so ``A ≈ R_C_I S⁻¹`` without that bias: the gyro's scale ``s`` is one over the
    median singular value of ``A``, with the relative 1-sigma ``σ_A / |A|`` of its least-squares
    coefficients. ``s`` outside 0.5-2 is refused only when ``log s`` is more than
    :data:`UNIT_EVIDENCE_SIGMAS` of that 1-sigma outside ``log 0.5 .. log 2`` (as deg/s where
    ``s`` is 40-80); weaker evidence is a warning, and the rotation comes from the Procrustes
    fit."""
    X = np.column_stack([y_g, np.ones(len(y_g))])
    coef, *_ = np.linalg.lstsq(X, w_C, rcond=None)
    res = w_C - X @ coef
    sv = float(np.median(np.linalg.svd(coef[:3], compute_uv=False)))
    scale = 1.0 / max(sv, 1e-300)
    dof = max(len(y_g) - 4, 1)
    sigma_A = np.sqrt(float(np.sum(res**2)) / (3 * dof) * float(np.mean(np.diag(np.linalg.pinv(X.T @ X))[:3])))
    rel = sigma_A / max(sv, 1e-300)  # 1-sigma of log s
    strong = min(abs(np.log(scale) - np.log(0.5)), abs(np.log(scale) - np.log(2.0))) > UNIT_EVIDENCE_SIGMAS * rel
    if 0.5 < scale < 2.0:
        return
    if strong and 40.0 < scale < 80.0:
        raise InputError(
            f"{camera} / IMU",
            f"the gyro's rates are {scale:.0f}x the camera's rotation rates: the gyro looks like deg/s "
            "(give rad/s; --gyro-unit deg/s for a plain CSV log)",
        )
    if strong:
        raise InputError(
            f"{camera} / IMU",
            f"the gyro's rates are {scale:.3g}x the camera's rotation rates (+-{rel:.0%}): wrong gyro unit, axes or "
            "camera-IMU pairing",
        )
    warnings.append(
        f"the gyro's unit cannot be checked against the camera: its rates are {scale:.3g}x the camera's, +-{rel:.0%} "
        "(noisy target poses); assuming rad/s"
    )


def _rotation_and_gyro(
    G: np.ndarray, b_g: np.ndarray, w_C: np.ndarray, y_g: np.ndarray, camera: str, warnings: list[str]
):
    """``R_C_I`` and the gyro intrinsics from the linear fit ``y_g = G ω_C + b``: the RQ
    decomposition ``G = (S_g M_g) R_I_C`` when it gives a plausible gyro (scales within 20 %,
    misalignments below 0.1); otherwise - little rotation about some axis leaves ``G`` poorly
    determined - the rotation alone by orthogonal Procrustes (``R_I_C = argmin Σ |y_c - R ω_c|²``
    over centred samples, by SVD) with a neutral gyro and the bias that fits it.
    Returns ``(R_C_I, gyro TriadIntrinsics, "linear" | "procrustes")``."""
    U, Q = rq(G)
    D = np.diag(np.sign(np.diag(U)))
    U, Q = U @ D, D @ Q
    if np.linalg.det(Q) < 0:
        raise InsufficientDataError(
            camera,
            "the gyro's rotations are a mirror image of the camera's: check the IMU axes "
            "(a swapped or negated gyro axis)",
        )
    s_g = np.diag(U).copy()
    m_g = np.array([U[0, 1] / U[0, 0], U[0, 2] / U[0, 0], U[1, 2] / U[1, 1]])
    if not 0.5 < float(np.median(s_g)) < 2.0:
        _check_gyro_unit(w_C, y_g, camera, warnings)
    if np.all(np.abs(s_g - 1.0) < 0.2) and np.all(np.abs(m_g) < 0.1):
        return Q.T, TriadIntrinsics(s_g, m_g, b_g), "linear"
    wc, yc = w_C - w_C.mean(0), y_g - y_g.mean(0)
    u, _, vt = np.linalg.svd(yc.T @ wc)
    R_I_C = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    bias = y_g.mean(0) - R_I_C @ w_C.mean(0)
    return R_I_C.T, TriadIntrinsics(np.ones(3), np.zeros(3), bias), "procrustes"


def _time_delay(
    imu: ImuTrack, t_w: np.ndarray, w_C: np.ndarray, camera: str, options: InitOptions, warnings: list[str]
):
    """Step 3 of :func:`initialize`: the speed correlation, the 3-D gyro-model residual at every
    lag and its ranked minima (appends the ambiguity / search-edge warnings). Returns
    ``(lags, correlation, residual, candidates, fit)``, ``fit(τ) -> (G, b, mse)``."""
    lags, corr = _speed_correlation(imu, t_w, w_C, options.time_search_s)
    if not np.any(np.isfinite(corr)):
        raise InsufficientDataError(camera, "camera and IMU time ranges do not overlap enough to align them")
    X = np.column_stack([w_C, np.ones(len(w_C))])
    X_pinv = np.linalg.pinv(X)

    def fit(shift):
        """``(G, b, mse)`` of ``y_g(t_w + shift) = G ω_C + b`` over the frames whose shifted time
        the IMU covers (all of them for the delays that matter: one pseudo-inverse)."""
        t = t_w + shift
        inside = (t >= imu.t_first) & (t <= imu.t_last)
        if inside.sum() < 0.5 * t.size:
            return np.eye(3), np.zeros(3), float("inf")
        y, _ = imu.interpolate(t[inside])
        coef = X_pinv @ y if inside.all() else np.linalg.lstsq(X[inside], y, rcond=None)[0]
        r = y - X[inside] @ coef
        return coef[:3].T, coef[3], float(np.mean(r * r))

    resid = np.array([fit(tau)[2] if np.isfinite(c) else np.inf for tau, c in zip(lags, corr)])
    candidates = _delay_candidates(lags, resid, corr, fit)
    best = candidates[0]
    if len(candidates) > 1 and candidates[1].residual < options.ambiguous_delay_ratio * best.residual:
        warnings.append(
            f"two time delays explain the gyro almost equally well: {best.timeshift_s * 1e3:.1f} ms and "
            f"{candidates[1].timeshift_s * 1e3:.1f} ms (residuals {best.residual:.3g} and {candidates[1].residual:.3g}); "
            "the motion is too periodic - move with irregular, sharper turns or give --initial"
        )
    if abs(best.timeshift_s) > options.time_search_s - 0.02:
        warnings.append(f"time delay at the edge of the search range (+-{options.time_search_s} s); widen it")
    return lags, corr, resid, candidates, fit


def _gravity_and_lever_arm(
    imu: ImuTrack, t_k, R_WC, p_WC, dt_f, tau: float, R_C_I, gyro: TriadIntrinsics, warnings: list[str]
):
    """Step 5 of :func:`initialize`: with PnP accelerations and the accelerometer at face value,
    ``a_W_C - R_W_I y_a = g_W + R̈_W_I t_I_C`` is linear in ``(g_W, t_I_C)``. Returns
    ``(g_W, t_C_I, translation prior 1-sigma, gravity-direction prior 1-sigma)``; the lever arm
    is zero with a 100-mm prior (and a warning) when its own 1-sigma exceeds 30 mm."""
    h = float(np.median(dt_f))
    win = max(5, int(round(0.25 / h)) | 1)
    acc_C = savgol_filter(p_WC, win, 3, deriv=2, delta=h, axis=0)
    t_imu = t_k + tau
    inside = (t_imu > imu.t_first + 0.05) & (t_imu < imu.t_last - 0.05)
    inside[: win // 2] = inside[-(win // 2) :] = False
    use = np.flatnonzero(inside)
    R_WI = R_WC[use] @ R_C_I
    yg, ya = imu.interpolate(t_imu[use])
    w_I = correct_triad(yg, gyro.scale, gyro.misalignment, gyro.bias)
    dw = np.gradient(savgol_filter(w_I, win, 3, axis=0), t_imu[use], axis=0)
    Rdd = np.einsum("nij,njk->nik", R_WI, so3.hat(dw) + so3.hat(w_I) @ so3.hat(w_I))
    lhs = acc_C[use] - np.einsum("nij,nj->ni", R_WI, ya)
    A = np.concatenate([np.tile(np.eye(3), (len(use), 1)), Rdd.reshape(-1, 3)], axis=1)
    sol, *_ = np.linalg.lstsq(A, lhs.reshape(-1), rcond=None)
    res = lhs.reshape(-1) - A @ sol
    cov = float(res @ res) / max(res.size - 6, 1) * np.linalg.inv(A.T @ A)
    g = sol[:3] / np.linalg.norm(sol[:3]) * STANDARD_GRAVITY_M_S2
    t_sig = float(np.sqrt(np.max(np.diag(cov)[3:])))
    if t_sig > 0.03:
        warnings.append(
            f"the camera-IMU translation is not observable from the initial data (1-sigma {t_sig * 1e3:.0f} mm): starting from zero with a 100-mm prior"
        )
        t_C_I, trans_prior = np.zeros(3), 0.1
    else:
        t_C_I, trans_prior = -R_C_I @ sol[3:], max(0.01, 3 * t_sig)
    g_sig = max(1.0 * DEG, 3 * float(np.sqrt(np.max(np.diag(cov)[:3]))) / STANDARD_GRAVITY_M_S2)
    return g, t_C_I, trans_prior, g_sig


def _target_poses(stream, cam_model, frames: list[int], obj: list, img: list, camera: str, warnings: list[str]):
    """Camera poses in W by PnP on the undistorted rays (all corners unprojected in one call):
    ``R_WC (n, 3, 3)``, ``p_WC (n, 3)`` and their stamps; a pose that jumps against both
    neighbours (mislabelled corners) is left out with a warning."""
    R_WC, p_WC, t_k = [], [], []
    rays, ok = cam_model.unproject(np.concatenate(img))
    splits = np.cumsum([len(u) for u in img])[:-1]
    for k, o, ry, good in zip(frames, obj, np.split(rays, splits), np.split(ok, splits)):
        res = pnp_from_rays(o, ry, good)
        if res is not None:
            R_WC.append(res[0].T)
            p_WC.append(-res[0].T @ res[1])
            t_k.append(stream.t_s[k])
    R_WC, p_WC, t_k = np.array(R_WC), np.array(p_WC), np.array(t_k)
    jumps = _pose_jumps(R_WC, t_k)
    if jumps.any():
        warnings.append(
            f"{int(jumps.sum())} frame(s) of {camera} have a target pose that jumps against both neighbours "
            "(a mislabelled corner order?); left out of the initialisation"
        )
        R_WC, p_WC, t_k = R_WC[~jumps], p_WC[~jumps], t_k[~jumps]
    if t_k.size < MIN_TARGET_FRAMES:
        raise InsufficientDataError(camera, f"target poses could be computed in only {t_k.size} frames")
    return R_WC, p_WC, t_k


def initialize(
    rec: Recording,
    camera: str,
    camera_model: str,
    resolution: tuple[int, int] | None = None,
    options: InitOptions = InitOptions(),
) -> InitResult:
    """Starting calibration of ``camera`` and the IMU from the recording alone."""
    rec.camera(camera)
    stream = rec.cameras[camera]
    if stream.corners is None:
        raise InsufficientDataError(camera, "no corner detections")
    resolution = resolution or stream.resolution
    if resolution is None:
        raise InputError(
            camera,
            "image resolution unknown: no image of this camera decodes and the dataset does not state it "
            "(mav0/camN/sensor.yaml in an ASL folder, camN: resolution in config.yaml beside corner files)",
        )
    check_imu_units(rec)
    warnings: list[str] = []
    obs = stream.corners
    frames = [k for k in range(stream.n_frames) if obs.counts()[k] >= options.min_corners]
    if len(frames) < MIN_TARGET_FRAMES:
        raise InsufficientDataError(
            camera, f"only {len(frames)} frames see >= {options.min_corners} target corners (need {MIN_TARGET_FRAMES})"
        )
    obj = [obs.frame(k)[2] for k in frames]
    img = [obs.frame(k)[1] for k in frames]
    intr, dist, intr_std, dist_std, rms = intrinsics_from_corners(
        camera_model, resolution, obj, img, options.max_frames
    )
    cam_model = make_camera(camera_model, intr, dist)

    R_WC, p_WC, t_k = _target_poses(stream, cam_model, frames, obj, img, camera, warnings)
    # camera body rates between consecutive pose frames (only close pairs)
    dt_f = np.diff(t_k)
    close = dt_f < 2.5 * np.median(dt_f)
    w_C = so3.log(np.einsum("nji,njk->nik", R_WC[:-1], R_WC[1:])) / dt_f[:, None]
    w_C, t_w = w_C[close], (0.5 * (t_k[:-1] + t_k[1:]))[close]
    ang = np.cumsum(w_C * dt_f[close, None], axis=0)
    rot_rms = np.rad2deg(np.std(ang - savgol_filter(ang, min(len(ang) // 2 * 2 - 1, 301), 1, axis=0), axis=0))
    for axis, r in zip("xyz", rot_rms):
        if r < options.min_rotation_rms_deg:
            warnings.append(f"rotation about the camera's {axis} axis is only {r:.0f} deg rms; rotate more about it")

    # ---- time delay: angular-speed correlation, then the 3-D gyro model ranks the candidates
    imu = ImuTrack.from_samples(rec.imu)
    lags, corr, resid, candidates, fit = _time_delay(imu, t_w, w_C, camera, options, warnings)
    tau2 = candidates[0].timeshift_s
    G, b_g, mse = fit(tau2)
    R_C_I, gyro, rotation_fit = _rotation_and_gyro(G, b_g, w_C, imu.interpolate(t_w + tau2)[0], camera, warnings)
    # curvature of the residual around the optimum -> time-delay sigma (3x, floored)
    near = (np.abs(lags - tau2) < 0.15) & (resid < 1.05 * mse)
    dt_sigma = max(0.002, 3 * float(np.std(lags[near])) if np.sum(near) > 2 else 0.005)
    rot_sigma = max(0.5 * DEG, 3 * float(np.sqrt(mse) / np.sqrt(np.mean(np.sum(w_C**2, 1)))))

    # ---- gravity and translation from accelerations
    g, t_C_I, trans_prior, g_sig = _gravity_and_lever_arm(imu, t_k, R_WC, p_WC, dt_f, tau2, R_C_I, gyro, warnings)

    # ---- a rolling shutter's line delay; the correlation's delay is the middle row's
    held = "line_delay_s" in options.fixed
    ld = line_delay_from_corners(cam_model, intr[0], stream.t_s[frames], obj, img, resolution[1], held)
    timeshift = float(tau2 - 0.5 * (resolution[1] - 1) * ld.line_delay_s)
    cam = CameraCalibration(
        camera_model, resolution, intr, dist, make_transform(R_C_I, t_C_I), timeshift, ld.line_delay_s
    )
    imu_cal = ImuCalibration(TriadIntrinsics(), gyro, g)
    f = intr[0]
    # floors: what this stage cannot see (rolling shutter ignored, motion blur, the gyro's
    # scale in the rotation fit) is of the size of the realistic priors of the filter
    priors = PriorSigmas(
        rotation_rad=max(rot_sigma, 1.0 * DEG),
        translation_m=max(trans_prior, 0.04),
        timeshift_s=max(dt_sigma, 0.02),
        focal_rel=max(0.05, 3 * float(intr_std[0]) / f),
        principal_point_px=max(10.0, 3 * float(np.max(intr_std[-2:]))),
        distortion=max(0.05, 3 * float(np.max(dist_std))),
        gyro_scale=0.02,
        gyro_misalignment=0.02,
        gyro_bias_rad_s=max(0.01, 3 * float(np.sqrt(mse))),
        gravity_rad=min(g_sig, 10 * DEG),
    )
    cal = Calibration({camera: cam}, imu_cal)
    # the short filter run refines the linear guess of a rolling-shutter camera; where the
    # fastest frames split the delay from the line delay it holds both at that split
    if options.refine_window_s > 0 and not held:
        times = ("timeshift_cam_imu_s", "line_delay_s") if ld.line_delay_s > 0 else ()
        cal = refine_on_window(rec, camera, cal, priors, replace(options, fixed=options.fixed + times), warnings)
    return InitResult(
        cal,
        priors,
        tuple(warnings),
        lags,
        corr,
        rot_rms,
        rms,
        int(t_k.size),
        resid,
        tuple(candidates),
        rotation_fit,
        options.time_search_s,
        t_w,
        w_C,
        ld,
    )
