"""Initialisation from raw data: a starting calibration and honest prior 1-sigma, no truth.

1. **Intrinsics** by Zhang's method (``cv2.calibrateCameraExtended``) on up to
   ``max_frames`` frames spread over the recording (rolling shutter ignored at this stage),
   mapped to the chosen model; their 1-sigma from OpenCV's.
2. **Target poses** ``T_W_C(t_k)`` by PnP in every frame with the target.
3. **Time delay** by cross-correlating the angular speed of the camera (from consecutive PnP
   rotations, ``|Log(R_kᵀ R_k+1)| / Δt``) with the gyro's ``|y_g|``: the shift τ maximising
   the correlation of ``|ω_C|(t)`` with ``|y_g|(t + τ)`` is ``timeshift_cam_imu`` (``t_imu =
   t_cam + τ``), refined to sub-sample precision by a parabola through the peak. The
   correlation is insensitive to the gyro's scale; a second peak within 80 % of the first is
   reported as ambiguous.
4. **Rotation and gyro intrinsics** jointly, linearly: with the camera's body rates
   ``ω_C,k`` and the gyro at the matching times, ``y_g = G ω_C + b`` with
   ``G = S_g M_g R_I_C`` is linear least squares in (G, b); the RQ decomposition
   ``G = U Q`` (U upper triangular, positive diagonal) gives ``S_g M_g = U`` and
   ``R_C_I = Qᵀ``. The shift is then refined by minimising this fit's residual over ±3 frame
   periods around the correlation peak.
5. **Gravity and translation**: with PnP accelerations ``a_W_C`` (second differences of
   smoothed camera positions) and the accelerometer taken at face value,
   ``a_W_C - R_W_I y_a = g_W + (R̈_W_I) t_I_C`` is linear in (g_W, t_I_C) with ``R̈ = R (ω̇× +
   ω×ω×)`` from the corrected gyro. ``|g|`` is then normalised; ``t_C_I`` is kept only if its
   own 1-sigma from the fit is below 30 mm (otherwise zero with a 100-mm prior, and a warning).
6. **Prior 1-sigma** from each step's residuals (3x, floored), so the filter's prior is honest.
7. **Degeneracy**: too few target frames is an error; little rotation about a camera axis, an
   ambiguous correlation peak or an unobservable translation are warnings in plain words.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.linalg import rq
from scipy.signal import savgol_filter

from graycal.data.recording import Recording
from graycal.errors import InputError, InsufficientDataError
from graycal.estimate.calib_state import PriorSigmas
from graycal.estimate.imu_track import ImuTrack
from graycal.estimate.motion_init import pnp_from_rays
from graycal.geometry import make_transform, so3
from graycal.models.camera import camera_model_class, make_camera
from graycal.models.imu import TriadIntrinsics
from graycal.models.params import STANDARD_GRAVITY_M_S2, Calibration, CameraCalibration, ImuCalibration

DEG = np.pi / 180.0
MIN_TARGET_FRAMES = 30


@dataclass(frozen=True)
class InitOptions:
    max_frames: int = 40  # frames given to calibrateCamera
    min_corners: int = 8
    time_search_s: float = 0.5  # ± range of the time-delay search
    min_rotation_rms_deg: float = 5.0
    refine_window_s: float = 15.0  # a short filter run over the start refines the guess (0: off)
    # conservative noise for that run (the upper end of MEMS IMUs: too large is safe)
    refine_accel_noise_density: float = 0.2
    refine_gyro_noise_density: float = 0.2 * DEG
    refine_snap_density: float = 300.0  # a loose motion prior: handheld motion can be violent
    fixed: tuple[str, ...] = ()  # blocks held in that run besides the model's default (e.g. line_delay_s)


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


def _intrinsics(model_name, resolution, obj, img, max_frames):
    cls = camera_model_class(model_name)
    w, h = resolution
    n = len(obj)
    pick = np.unique(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int))
    o = [obj[i].astype(np.float32) for i in pick]
    p = [img[i].astype(np.float32).reshape(-1, 1, 2) for i in pick]
    f0 = 0.8 * max(w, h)
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1]], dtype=np.float64)
    if model_name == "pinhole-equi":
        o4 = [x.reshape(-1, 1, 3).astype(np.float64) for x in o]
        p4 = [x.astype(np.float64) for x in p]
        rms, K, D, _, _ = cv2.fisheye.calibrate(o4, p4, (w, h), K0, np.zeros(4), flags=cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW)
        intr = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        return intr, D.reshape(-1), np.r_[0.02 * intr[:2], 5.0, 5.0], np.full(4, 0.02), float(rms)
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
    raise InputError("--camera-model", f"initialisation does not support {model_name}")


def _uniform(t, y, grid):
    return np.stack([np.interp(grid, t, y[:, i]) for i in range(y.shape[1])], -1) if y.ndim == 2 else np.interp(grid, t, y)


def initialize(rec: Recording, camera: str, camera_model: str, resolution: tuple[int, int] | None = None, options: InitOptions = InitOptions()) -> InitResult:
    """Starting calibration of ``camera`` and the IMU from the recording alone."""
    if camera not in rec.cameras:
        raise InputError("--camera", f"no camera {camera!r} in {rec.source} (has {', '.join(rec.cameras)})")
    stream = rec.cameras[camera]
    if stream.corners is None:
        raise InsufficientDataError(camera, "no corner detections")
    resolution = resolution or stream.resolution
    if resolution is None:
        raise InputError(camera, "image resolution unknown (give it in sensor.yaml)")
    warnings: list[str] = []
    obs = stream.corners
    frames = [k for k in range(stream.n_frames) if obs.counts()[k] >= options.min_corners]
    if len(frames) < MIN_TARGET_FRAMES:
        raise InsufficientDataError(camera, f"only {len(frames)} frames see >= {options.min_corners} target corners (need {MIN_TARGET_FRAMES})")
    obj = [obs.frame(k)[2] for k in frames]
    img = [obs.frame(k)[1] for k in frames]
    intr, dist, intr_std, dist_std, rms = _intrinsics(camera_model, resolution, obj, img, options.max_frames)
    cam_model = make_camera(camera_model, intr, dist)

    # ---- PnP poses (all corners unprojected in one call)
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
    if t_k.size < MIN_TARGET_FRAMES:
        raise InsufficientDataError(camera, f"target poses could be computed in only {t_k.size} frames")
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

    # ---- time delay: cross-correlation of angular speeds
    imu = ImuTrack.from_samples(rec.imu)
    step = 0.005
    grid = np.arange(t_w[0], t_w[-1], step)
    sc = _uniform(t_w, np.linalg.norm(w_C, axis=1), grid)
    sc = (sc - sc.mean()) / (sc.std() + 1e-12)
    lags = np.arange(-options.time_search_s, options.time_search_s + step / 2, step)
    speed_g = np.linalg.norm(imu.gyro, axis=1)
    corr = np.full(lags.size, -np.inf)
    for i, tau in enumerate(lags):
        tg = grid + tau
        ok = (tg >= imu.t_first) & (tg <= imu.t_last)
        if ok.sum() < 0.5 * grid.size:
            continue
        sg = np.interp(tg[ok], imu.t_s, speed_g)
        corr[i] = np.corrcoef(sc[ok], sg)[0, 1]
    i = int(np.argmax(corr))
    if not np.isfinite(corr[i]):
        raise InsufficientDataError(camera, "camera and IMU time ranges do not overlap enough to align them")
    tau = lags[i]
    if 0 < i < lags.size - 1 and np.all(np.isfinite(corr[i - 1 : i + 2])):
        a, b, c = corr[i - 1], corr[i], corr[i + 1]
        den = a - 2 * b + c
        if den < 0:
            tau += 0.5 * step * (a - c) / den
    interior = np.zeros(lags.size, dtype=bool)
    interior[1:-1] = (corr[1:-1] > corr[:-2]) & (corr[1:-1] >= corr[2:])
    peaks = np.flatnonzero(interior & (np.abs(lags - lags[i]) > 0.1))
    second = float(corr[peaks].max()) if peaks.size else -np.inf
    if second > 0.8 * corr[i]:
        warnings.append(f"the time-delay correlation peak is not distinct ({corr[i]:.2f} vs {second:.2f} elsewhere); move with sharper turns")
    if abs(tau) > options.time_search_s - 2 * step:
        warnings.append(f"time delay at the edge of the search range (+-{options.time_search_s} s); widen it")

    # ---- gyro model y = G w_C + b, shift refined on its residual
    def fit(shift):
        y, _ = imu.interpolate(t_w + shift)
        X = np.column_stack([w_C, np.ones(len(w_C))])
        coef, *_ = np.linalg.lstsq(X, y, rcond=None)
        r = y - X @ coef
        return coef[:3].T, coef[3], float(np.mean(r * r))

    shifts = tau + np.linspace(-0.12, 0.12, 49)
    errs = np.array([fit(s)[2] for s in shifts])
    j = int(np.argmin(errs))
    tau2 = shifts[j]
    if 0 < j < shifts.size - 1:
        a, b, c = errs[j - 1 : j + 2]
        den = a - 2 * b + c
        if den > 0:
            tau2 += 0.5 * (shifts[1] - shifts[0]) * (a - c) / den
    G, b_g, mse = fit(tau2)
    U, Q = rq(G)
    D = np.diag(np.sign(np.diag(U)))
    U, Q = U @ D, D @ Q
    if np.linalg.det(Q) < 0:
        raise InsufficientDataError(camera, "gyro and camera rotations do not fit a rotation (check the IMU axes)")
    s_g = np.diag(U).copy()
    m_g = np.array([U[0, 1] / U[0, 0], U[0, 2] / U[0, 0], U[1, 2] / U[1, 1]])
    R_C_I = Q.T
    gyro = TriadIntrinsics(s_g, m_g, b_g)
    # curvature of the residual around the optimum -> time-delay sigma (3x, floored)
    dt_sigma = max(0.002, 3 * float(np.std(shifts[errs < errs[j] * 1.05]) if np.sum(errs < errs[j] * 1.05) > 2 else 0.005))
    rot_sigma = max(0.5 * DEG, 3 * float(np.sqrt(mse) / np.sqrt(np.mean(np.sum(w_C**2, 1)))))

    # ---- gravity and translation from accelerations
    h = float(np.median(dt_f))
    win = max(5, int(round(0.25 / h)) | 1)
    use = np.arange(t_k.size)
    pos_s = savgol_filter(p_WC, win, 3, axis=0)
    acc_C = savgol_filter(p_WC, win, 3, deriv=2, delta=h, axis=0)
    t_imu = t_k + tau2
    inside = (t_imu > imu.t_first + 0.05) & (t_imu < imu.t_last - 0.05)
    inside[: win // 2] = inside[-(win // 2) :] = False
    use = use[inside]
    R_WI = R_WC[use] @ R_C_I
    yg, ya = imu.interpolate(t_imu[use])
    from graycal.models.imu import correct_triad

    w_I = correct_triad(yg, s_g, m_g, b_g)
    dw = np.gradient(savgol_filter(w_I, win, 3, axis=0), t_imu[use], axis=0)
    Rdd = np.einsum("nij,njk->nik", R_WI, so3.hat(dw) + so3.hat(w_I) @ so3.hat(w_I))
    lhs = acc_C[use] - np.einsum("nij,nj->ni", R_WI, ya)
    A = np.concatenate([np.tile(np.eye(3), (len(use), 1)), Rdd.reshape(-1, 3)], axis=1)
    sol, *_ = np.linalg.lstsq(A, lhs.reshape(-1), rcond=None)
    res = lhs.reshape(-1) - A @ sol
    sigma2 = float(res @ res) / max(res.size - 6, 1)
    cov = sigma2 * np.linalg.inv(A.T @ A)
    g = sol[:3]
    g = g / np.linalg.norm(g) * STANDARD_GRAVITY_M_S2
    t_I_C = sol[3:]
    t_sig = float(np.sqrt(np.max(np.diag(cov)[3:])))
    if t_sig > 0.03:
        warnings.append(f"the camera-IMU translation is not observable from the initial data (1-sigma {t_sig * 1e3:.0f} mm): starting from zero with a 100-mm prior")
        t_C_I, trans_prior = np.zeros(3), 0.1
    else:
        t_C_I, trans_prior = -R_C_I @ t_I_C, max(0.01, 3 * t_sig)
    g_sig = max(1.0 * DEG, 3 * float(np.sqrt(np.max(np.diag(cov)[:3]))) / STANDARD_GRAVITY_M_S2)
    del pos_s

    cam = CameraCalibration(camera_model, resolution, intr, dist, make_transform(R_C_I, t_C_I), float(tau2), 0.0)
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
    # the short filter run exists to split mid-exposure time into time delay and line delay;
    # with the line delay held (global shutter) the correlation's estimate is the delay itself
    if options.refine_window_s > 0 and "line_delay_s" not in options.fixed:
        cal = _refine_on_window(rec, camera, cal, priors, options)
    return InitResult(cal, priors, tuple(warnings), lags, corr, rot_rms, rms, int(t_k.size))


def _refine_on_window(rec: Recording, camera: str, cal: Calibration, priors: PriorSigmas, options: InitOptions) -> Calibration:
    """Run the calibration filter over the first seconds from the linear guess and keep its
    estimate as the starting point (the main run starts again with the wide priors).

    The angular-speed correlation aligns the camera's *mid-exposure* times with the gyro: with
    a rolling shutter the time delay it finds is ``dt + (rows/2) ℓ``, 20 ms off for the
    reference camera; the filter separates dt from the line delay ℓ within seconds."""
    from graycal.estimate.calib_filter import FilterOptions, MotionPrior, run_calibration_filter
    from graycal.estimate.pipeline import DEFAULT_FIXED
    from graycal.models.params import NoiseParams

    stream = rec.cameras[camera]
    t0 = float(stream.t_s[0])
    sub = rec.window(min(t0, float(rec.imu.t_s[0])), t0 + options.refine_window_s)
    cam = cal.cameras[camera]
    noise = NoiseParams(options.refine_accel_noise_density, options.refine_gyro_noise_density)
    try:
        fopts = FilterOptions(fixed=DEFAULT_FIXED.get(cam.camera_model, ()) + options.fixed, priors=priors, keep_S=False, motion=MotionPrior(options.refine_snap_density, options.refine_snap_density))
        res = run_calibration_filter(sub, camera, cam, cal.imu, noise, fopts)
    except Exception:  # noqa: BLE001 - a failed refinement keeps the linear guess
        return cal
    return Calibration(res.calibration.cameras, res.calibration.imu)
