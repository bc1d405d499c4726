"""Rig motion at the start of a recording from target poses (PnP) and a calibration guess.

For a frame with corners ``uv`` of target points ``p_W``, PnP gives ``T_C_W``; with the guess
``T_C_I`` the IMU pose is ``T_W_I = T_W_C T_C_I``. Over the first frames:

- velocity at the first frame from three poses ``s`` frames apart (second-order one-sided
  difference ``v_0 = (-3 p_0 + 4 p_s - p_2s) / (2 s h)``);
- gravity from ``g_W = a_W - R_W_I f_I`` averaged over about 1.5 s, with ``a_W`` the second
  difference of the PnP positions and ``f_I`` the accelerometer corrected by the guessed
  intrinsics (the motion's own accelerations average out, the PnP noise is divided by s²).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from graycal.data.recording import CameraStream
from graycal.errors import InsufficientDataError
from graycal.estimate.filter.imu_track import ImuTrack
from graycal.models.camera import CameraModel
from graycal.models.imu import correct_triad
from graycal.models.params import CameraCalibration, ImuCalibration

MIN_CORNERS = 6
MIN_SPREAD_RATIO = 0.02  # the seen points' second principal spread over their first (pnp_from_rays)
PLANAR_TOLERANCE = 0.02  # a target whose points lie this close to z = 0 (of its span) is planar


def pnp_from_rays(p_W: np.ndarray, rays: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``R_C_W, t_C_W`` from target points and their (unit) camera rays, or None.

    Model-independent: the rays come from the camera model's ``unproject``, so PnP runs on
    the normalised plane with ``K = I`` and no distortion (IPPE for a planar target - one
    whose points lie within ``PLANAR_TOLERANCE`` of its span off z = 0, such as a printed one
    with released corners, flattened for this step - then Levenberg-Marquardt on the points as
    given). None also where the seen points lie on (nearly) one line - a target
    cut by the image border to one row of corners, whose pose has a free rotation about that
    line - or where OpenCV returns a non-finite pose."""
    ok = ok & (rays[:, 2] > 1e-3)
    if np.count_nonzero(ok) < MIN_CORNERS:
        return None
    obj = np.ascontiguousarray(p_W[ok], dtype=np.float64)
    spread = np.linalg.svd(obj - obj.mean(axis=0), compute_uv=False)
    if spread[1] < MIN_SPREAD_RATIO * spread[0]:
        return None
    img = np.ascontiguousarray(rays[ok, :2] / rays[ok, 2:3], dtype=np.float64)
    planar = np.abs(obj[:, 2]).max() <= PLANAR_TOLERANCE * np.ptp(obj[:, :2], axis=0).max()
    flat = np.ascontiguousarray(obj * [1.0, 1.0, 0.0]) if planar else obj
    flag = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_ITERATIVE
    good, rvec, tvec = cv2.solvePnP(flat, img, np.eye(3), None, flags=flag)
    if not good:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, np.eye(3), None, rvec, tvec)
    if not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
        return None
    return cv2.Rodrigues(rvec)[0], tvec.reshape(3)


def pnp_pose(camera: CameraModel, p_W: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, float] | None:
    """``R_C_W, t_C_W`` and the reprojection RMS [px] for one frame, or None if it fails."""
    rays, ok = camera.unproject(uv)
    res = pnp_from_rays(p_W, rays, ok)
    if res is None:
        return None
    R, t = res
    ok &= rays[:, 2] > 1e-3
    p_C = p_W @ R.T + t
    if np.any(p_C[ok, 2] <= 0):
        return None
    proj, valid = camera.project(p_C)
    rms = float(np.sqrt(np.mean(np.sum((proj[ok] - uv[ok]) ** 2, axis=1))))
    return R, t, rms


@dataclass(frozen=True, eq=False)
class MotionGuess:
    frame: int  # index of the first usable frame
    t_s: float  # IMU-clock time of that frame's pose (its middle row)
    R_W_I: np.ndarray
    p_W_I: np.ndarray
    v_W_I: np.ndarray
    a_W_I: np.ndarray  # from the corrected accelerometer and the gravity guess
    omega_I: np.ndarray  # corrected gyro rate at t_s
    R_W_C: np.ndarray
    gravity_W: np.ndarray
    pnp_rms_px: float


def frame_time_s(t_cam_s: float, cam: CameraCalibration, row: float) -> float:
    return float(t_cam_s + cam.timeshift_cam_imu_s + row * cam.line_delay_s)


def initial_motion(
    stream: CameraStream,
    imu: ImuTrack,
    cam: CameraCalibration,
    imu_cal: ImuCalibration,
    step: int = 3,
    window_s: float = 1.5,
) -> MotionGuess:
    """Pose, velocity and gravity direction at the first frame with a usable target view."""
    camera = cam.camera()
    obs = stream.corners
    row_mid = 0.5 * (cam.resolution[1] - 1)
    R_C_I, t_C_I = cam.R_C_I, cam.t_C_I
    poses: dict[int, tuple] = {}

    def pose(k: int):
        if k not in poses:
            _, uv, p_W = obs.frame(k)
            res = pnp_pose(camera, p_W, uv) if uv.shape[0] >= MIN_CORNERS else None
            if res is None:
                poses[k] = None
            else:
                R_C_W, t_C_W, rms = res
                R_W_C = R_C_W.T
                p_W_C = -R_W_C @ t_C_W
                poses[k] = (R_W_C @ R_C_I, p_W_C + R_W_C @ t_C_I, R_W_C, rms)
        return poses[k]

    t_lo, t_hi = imu.t_first, imu.t_last
    frames = [
        k
        for k in range(stream.n_frames)
        if t_lo <= frame_time_s(stream.t_s[k], cam, 0.0) and frame_time_s(stream.t_s[k], cam, cam.resolution[1]) <= t_hi
    ]
    h = float(np.median(np.diff(stream.t_s))) if stream.n_frames > 1 else 0.0
    for k0 in frames:
        trio = [pose(k0 + j * step) if k0 + j * step < stream.n_frames else None for j in range(3)]
        if any(p is None for p in trio):
            continue
        t0 = frame_time_s(stream.t_s[k0], cam, row_mid)
        p0, p1, p2 = (p[1] for p in trio)
        v0 = (-3.0 * p0 + 4.0 * p1 - p2) / (2.0 * step * h)
        g_samples = []
        k = k0
        while k + 2 * step < stream.n_frames and stream.t_s[k] - stream.t_s[k0] < window_s:
            a, b, c = pose(k), pose(k + step), pose(k + 2 * step)
            if a is not None and b is not None and c is not None:
                tb = frame_time_s(stream.t_s[k + step], cam, row_mid)
                a_W = (a[1] - 2.0 * b[1] + c[1]) / (step * h) ** 2
                _, f_raw = imu.interpolate(np.array([tb]))
                acc = imu_cal.accelerometer
                f_I = correct_triad(f_raw[0], acc.scale, acc.misalignment, acc.bias)
                g_samples.append(a_W - b[0] @ f_I)
            k += 1
        if not g_samples:
            continue
        g_mean = np.mean(g_samples, axis=0)
        gy, fa = imu.interpolate(np.array([t0]))
        gyr, acc = imu_cal.gyroscope, imu_cal.accelerometer
        omega = correct_triad(gy[0], gyr.scale, gyr.misalignment, gyr.bias)
        a0 = trio[0][0] @ correct_triad(fa[0], acc.scale, acc.misalignment, acc.bias) + g_mean
        return MotionGuess(k0, t0, trio[0][0], p0, v0, a0, omega, trio[0][2], g_mean, trio[0][3])
    raise InsufficientDataError(stream.name, "no run of frames with the target visible (>= 6 corners) to start from")
