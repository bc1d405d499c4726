"""The calibration filter: a UKF over rig motion and every calibration parameter, run over one
camera's frames and the IMU samples in time order.

The model (state, motion, IMU and camera measurements, and why) is ``calib_model``'s; the two
computing paths are ``compiled_path``'s; this module sets a run up, runs the time loop and
builds the result.

Corners whose 2-D innovation fails a chi-square gate on their 2x2 block of S are dropped and
counted - unless more than half of the frame's corners fail: then the prediction, not the
corners, is off (dead reckoning through a gap without the target drifts far enough that gating
corner by corner would reject the frames that follow, and the filter would never regain the
target), and the whole frame is used.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from graycal.data.recording import CameraStream, Recording
from graycal.errors import FilterDiverged, InsufficientDataError
from graycal.estimate.diagnostics import FilterDiagnostics
from graycal.estimate.filter import kernels, ukf
from graycal.estimate.filter.calib_model import MAX_MOTION_DENSITY, CalibrationModel, MotionPrior
from graycal.estimate.filter.compiled_path import Stepper
from graycal.estimate.filter.imu_track import ImuTrack
from graycal.estimate.filter.motion_init import MIN_CORNERS, MotionGuess, initial_motion
from graycal.estimate.state.calibration_blocks import (
    CALIBRATION_BLOCKS,
    PriorSigmas,
    build_layout,
    calibration_from_state,
    prior_sigma_vector,
    values_from_calibration,
)
from graycal.estimate.state.layout import StateLayout
from graycal.geometry import so3
from graycal.models.params import Calibration, CameraCalibration, ImuCalibration, NoiseParams
from graycal.models.rolling_shutter import row_time_s

__all__ = [
    "MAX_MOTION_DENSITY",
    "FilterHistory",
    "FilterOptions",
    "FilterResult",
    "MotionPrior",
    "run_calibration_filter",
]


@dataclass(frozen=True)
class FilterOptions:
    fixed: tuple[str, ...] = ()
    gate_probability: float | None = 0.9999  # per-corner chi-square gate; None disables
    alpha: float = 1.0
    beta: float = 0.0
    kappa: float = 0.0
    keep_S: bool = True  # keep each frame's innovation covariance in its record
    camera_iterations: int = 1  # passes of the iterated camera update (ukf.update), 1 = plain UKF
    frame_reference: float = (
        1.0  # row a frame is processed at, as a fraction of the height: 0 first, 0.5 middle, 1 last
    )
    use_kernels: bool = True  # compiled IMU-rate kernels when numba is there (same results)
    priors: PriorSigmas = field(default_factory=PriorSigmas)
    motion: MotionPrior = field(default_factory=MotionPrior)


@dataclass(frozen=True, eq=False)
class FilterHistory:
    """Per-frame estimates and 1-sigma of the calibration blocks (for convergence plots).

    ``values[name]`` is (F, k): vectors as they are, rotations as rotation vectors Log(R), the
    gravity direction as its unit vector; ``sigma[name]`` is (F, tangent size).
    """

    t_s: np.ndarray
    values: dict
    sigma: dict
    frame_index: np.ndarray | None = None  # (F,) camera frame of each update
    R_W_I: np.ndarray | None = None  # (F, 3, 3) posterior motion at each update
    p_W_I: np.ndarray | None = None  # (F, 3)
    v_W_I: np.ndarray | None = None  # (F, 3)


@dataclass(frozen=True, eq=False)
class FilterResult:
    layout: StateLayout
    x: np.ndarray
    P: np.ndarray
    calibration: Calibration
    records: tuple  # camera updates (StepRecord)
    imu_records: tuple  # IMU updates (StepRecord, S not kept)
    history: FilterHistory
    n_frames_used: int
    n_corners_used: int
    n_corners_gated: int
    runtime_s: float

    @property
    def diagnostics(self) -> FilterDiagnostics:
        """The run's record (``calibration.diagnostics``)."""
        d = self.calibration.diagnostics
        assert isinstance(d, FilterDiagnostics), "run_calibration_filter sets it"
        return d

    def neg_log_likelihood(self, include_imu: bool = True) -> float:
        """``Σ_k (ν_kᵀ S_k⁻¹ ν_k + log det S_k)`` over the updates (noise-id criterion)."""
        return _neg_log_likelihood(self.records + (self.imu_records if include_imu else ()))

    @property
    def nis_mean_per_dof(self) -> float:
        return _nis_per_dof(self.records)

    @property
    def imu_nis_mean_per_dof(self) -> float:
        return _nis_per_dof(self.imu_records)

    def reprojection_rms_px(self) -> float:
        return _rms(self.records)


def _neg_log_likelihood(records: tuple) -> float:
    return float(sum(r.nis + r.log_det_S for r in records))


def _nis_per_dof(records: tuple) -> float:
    dof = sum(r.dof for r in records)
    return float(sum(r.nis for r in records) / dof) if dof else float("nan")


def _rms(records: tuple) -> float:
    """RMS of the innovations' entries (pixels for camera updates)."""
    n = sum(r.dof for r in records)
    return float(np.sqrt(sum(float(r.innovation @ r.innovation) for r in records) / n)) if n else float("nan")


def _initial_covariance(layout: StateLayout, sig: np.ndarray, motion) -> np.ndarray:
    """Prior covariance with the motion errors that the extrinsic and time-delay errors imply.

    From ``T_W_I = T_W_C T_C_I`` (PnP pose fixed) and the pose being taken at the guessed time:
    ``δR_W_I = δR_C_I - ω δdt`` and ``δp_W_I = R_W_C δt_C_I - v δdt`` (right perturbations),
    on top of independent PnP and velocity noise.
    """
    n = layout.tangent_size
    C = np.diag(sig**2)
    J = np.zeros((n, n))  # motion error = J @ calibration error
    ip, iR = layout.tangent_slice("p_W_I"), layout.tangent_slice("R_W_I")
    if "R_C_I" in layout:
        J[iR, layout.tangent_slice("R_C_I")] = np.eye(3)
    if "t_C_I" in layout:
        J[ip, layout.tangent_slice("t_C_I")] = motion.R_W_C
    if "timeshift_cam_imu_s" in layout:
        j = layout.tangent_slice("timeshift_cam_imu_s")
        J[iR, j] = -motion.omega_I[:, None]
        J[ip, j] = -motion.v_W_I[:, None]
    M = np.eye(n) + J
    return M @ C @ M.T


def _gate(probability: float | None, max_whole_frame_px: float = np.inf) -> ukf.PairGate | None:
    """Per-corner chi-square gate (``ukf.PairGate``). When most of a frame fails, the prediction
    is off rather than the corners (after the target was out of view): the frame is used whole -
    unless its median innovation exceeds ``max_whole_frame_px``, which no drift of the motion
    explains (a mislabelled board, e.g. a half-turned corner order): then the whole frame is
    dropped."""
    if probability is None:
        return None
    return ukf.PairGate(float(-2.0 * np.log1p(-probability)), float(max_whole_frame_px))  # chi-square(2) quantile


def _history_values(layout: StateLayout, X: np.ndarray, name: str) -> np.ndarray:
    """One block over the stacked states ``X (frames, storage)``: rotation vectors for rot
    blocks, the third column (the direction) for dir blocks, the values otherwise."""
    b = layout.block(name)
    v = layout.get(X, name)
    if b.kind == "rot":
        return so3.log(v)
    if b.kind == "dir":
        return v[..., :, 2]
    return np.array(v)


def run_calibration_filter(
    rec: Recording,
    camera: str,
    initial: CameraCalibration,
    imu_initial: ImuCalibration,
    noise: NoiseParams,
    options: FilterOptions = FilterOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> FilterResult:
    """Run the calibration UKF over one camera's frames; returns estimates, covariance, records.

    BLAS is held to one thread: the matrices are small (<= 60x60) and threads only add
    overhead here, while parallel work (noise identification) runs whole filters per core.
    """
    with threadpool_limits(1):
        return _run(rec, camera, initial, imu_initial, noise, options, progress)


@dataclass
class _Run:
    """Everything one filter run sets up before its first step (``_setup``)."""

    stream: CameraStream
    imu: ImuTrack
    imu_z: np.ndarray  # (N, 6) [y_g, y_a]
    gravity_m_s2: float
    motion: MotionGuess
    layout: StateLayout
    model: CalibrationModel
    P: np.ndarray
    stepper: Stepper
    cam_reads: np.ndarray
    w_cam: ukf.UkfWeights
    gate: ukf.PairGate | None
    R_px: float
    row_ref: float


def _setup(
    rec: Recording,
    camera: str,
    initial: CameraCalibration,
    imu_initial: ImuCalibration,
    noise: NoiseParams,
    options: FilterOptions,
) -> _Run:
    """1. motion at the first usable frame (PnP + gyro), 2. state layout and values,
    3. prior covariance, 4. sigma-point weights, gate and the compiled or numpy stepper."""
    stream: CameraStream = rec.camera(camera)
    if stream.corners is None:
        raise InsufficientDataError(camera, "no corner detections")
    imu = ImuTrack.from_samples(rec.imu)
    gravity_m_s2 = float(np.linalg.norm(imu_initial.gravity_in_target))
    motion = initial_motion(stream, imu, initial, imu_initial)
    imu_guess = ImuCalibration(imu_initial.accelerometer, imu_initial.gyroscope, motion.gravity_W)
    values = values_from_calibration(initial, imu_guess)
    values.update(
        R_W_I=motion.R_W_I,
        p_W_I=motion.p_W_I,
        v_W_I=motion.v_W_I,
        a_W_I=motion.a_W_I,
        j_W_I=np.zeros(3),
        omega_I=motion.omega_I,
        alpha_I=np.zeros(3),
        zeta_I=np.zeros(3),
    )
    layout = build_layout(initial.camera_model, values, options.fixed)
    model = CalibrationModel(layout, rec.imu.rate_hz, initial.camera_model, gravity_m_s2, noise, options.motion)
    P = _initial_covariance(layout, prior_sigma_vector(layout, values, options.priors), motion)
    imu_reads = layout.tangent_indices(CalibrationModel.IMU_READS)
    cam_reads = layout.tangent_indices(CalibrationModel.CAMERA_READS)
    w_imu = ukf.UkfWeights.make(imu_reads.size, options.alpha, options.beta, options.kappa)
    w_cam = ukf.UkfWeights.make(cam_reads.size, options.alpha, options.beta, options.kappa)
    res = stream.resolution or initial.resolution
    stepper = Stepper(layout, model, w_imu, imu_reads, layout.pack(values), options.use_kernels and kernels.HAVE_NUMBA)
    return _Run(
        stream=stream,
        imu=imu,
        imu_z=np.concatenate([rec.imu.gyro_rad_s, rec.imu.accel_m_s2], axis=1),
        gravity_m_s2=gravity_m_s2,
        motion=motion,
        layout=layout,
        model=model,
        P=P,
        stepper=stepper,
        cam_reads=cam_reads,
        w_cam=w_cam,
        gate=_gate(options.gate_probability, 0.1 * float(max(res))),
        R_px=noise.pixel_noise_std_px**2,
        row_ref=options.frame_reference * (initial.resolution[1] - 1),
    )


@dataclass
class _Trace:
    """What the frame loop collects: step records and the per-frame state history."""

    records: list = field(default_factory=list)
    imu_records: list = field(default_factory=list)
    t: list = field(default_factory=list)
    x: list = field(default_factory=list)
    var: list = field(default_factory=list)
    frame: list = field(default_factory=list)
    n_corners: int = 0
    n_gated: int = 0


def _camera_update(
    run: _Run,
    P: np.ndarray,
    uv: np.ndarray,
    p_W: np.ndarray,
    t_ref: float,
    t_cam: float,
    k: int,
    options: FilterOptions,
    trace: _Trace,
) -> np.ndarray:
    """UKF update with one frame's corners at the reference time ``t_ref``; a divergence check;
    the frame's state into ``trace``. Returns the new ``P``."""
    layout, st = run.layout, run.stepper
    z = uv.reshape(-1)
    x, P, r = ukf.update(
        layout,
        st.x,
        P,
        z,
        st.projection(t_ref, t_cam, uv, p_W),
        np.full(z.size, run.R_px),  # diagonal: ukf.update's low-rank route
        run.w_cam,
        t_s=t_ref,
        gate=run.gate,
        keep_S=options.keep_S,
        reads=run.cam_reads,
        boxplus=st.boxplus,
        iterations=options.camera_iterations,
    )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))) or (r.dof and r.nis > 1e6 * r.dof):
        raise FilterDiverged(f"calibration filter diverged at frame {k} (t = {t_cam:.2f} s)")
    if len(trace.records) % 50 == 0:
        x = layout.reorthonormalise(x[None])[0]
    st.set_x(x)
    trace.records.append(r)
    trace.n_corners += r.dof // 2
    trace.n_gated += r.n_gated // 2
    trace.t.append(t_ref)
    trace.frame.append(k)
    trace.x.append(np.array(st.x))
    trace.var.append(np.diag(P).copy())
    return P


def _scalar_reader(layout: StateLayout, name: str) -> Callable[[np.ndarray], float]:
    """``x -> float(layout.get(x, name)[0])`` for a one-value block, without a block view per
    call: its storage index for an estimated block, its value for a fixed one."""
    if name in layout:
        i = layout.storage_slice(name).start
        return lambda x: float(x[i])
    v = float(np.asarray(layout.get(np.zeros(layout.storage_size), name))[0])
    return lambda x: v


def _filter_frames(run: _Run, options: FilterOptions, progress) -> tuple[np.ndarray, _Trace]:
    """The time loop: IMU samples and frames in time order (a frame at its reference row's
    time under the current time delay and line delay). Returns the final ``P`` and the trace."""
    layout, st, stream, imu = run.layout, run.stepper, run.stream, run.imu
    P, trace = run.P, _Trace()
    t_state = run.motion.t_s
    j = int(np.searchsorted(imu.t_s, t_state, side="right"))  # next IMU sample
    k, n_frames = run.motion.frame, stream.n_frames
    timeshift, line_delay = _scalar_reader(layout, "timeshift_cam_imu_s"), _scalar_reader(layout, "line_delay_s")
    t_cam = stream.t_s.tolist()
    while k < n_frames:  # once per IMU sample and frame: scalar reads, no block views
        t_frame = float(row_time_s(t_cam[k], run.row_ref, timeshift(st.x), line_delay(st.x)))
        if j < imu.t_s.size and imu.t_s[j] <= t_frame:
            dt_step = float(imu.t_s[j]) - t_state
            t_state = max(t_state, float(imu.t_s[j]))
            P, r = st.imu(P, dt_step, run.imu_z[j], t_state)
            trace.imu_records.append(r)
            j += 1
            continue
        if j >= imu.t_s.size:
            break  # frames beyond the IMU's range
        _, uv, p_W = stream.corners.frame(k)
        k += 1
        if uv.shape[0] < MIN_CORNERS // 2:
            continue
        P = st.predict(P, t_frame - t_state)
        t_state = max(t_state, t_frame)
        P = _camera_update(run, P, uv, p_W, t_state, float(stream.t_s[k - 1]), k - 1, options, trace)
        if progress is not None:
            progress(k, n_frames)
    return P, trace


def _history(layout: StateLayout, trace: _Trace) -> FilterHistory:
    """The per-frame estimates and 1-sigma of the calibration blocks, and the motion."""
    cal_names = [n for n in CALIBRATION_BLOCKS if n in layout]
    X_hist = np.array(trace.x)
    sig_hist = np.sqrt(np.maximum(np.array(trace.var), 0.0))
    return FilterHistory(
        t_s=np.array(trace.t),
        values={n: _history_values(layout, X_hist, n) for n in cal_names},
        sigma={n: sig_hist[:, layout.tangent_slice(n)] for n in cal_names},
        frame_index=np.array(trace.frame),
        R_W_I=np.array(layout.get(X_hist, "R_W_I")),
        p_W_I=np.array(layout.get(X_hist, "p_W_I")),
        v_W_I=np.array(layout.get(X_hist, "v_W_I")),
    )


def _run(rec, camera, initial, imu_initial, noise, options, progress) -> FilterResult:
    t_start = time.perf_counter()
    run = _setup(rec, camera, initial, imu_initial, noise, options)
    P, trace = _filter_frames(run, options, progress)
    n_used = len(trace.records)
    if n_used < 10:
        raise InsufficientDataError(camera, f"only {n_used} frames with the target could be used")
    layout = run.layout
    x = np.array(run.stepper.x)
    cal = calibration_from_state(layout, x, P, initial, run.gravity_m_s2, camera)
    records, imu_records = tuple(trace.records), tuple(trace.imu_records)
    runtime = time.perf_counter() - t_start
    diagnostics = FilterDiagnostics(
        frames_used=n_used,
        corners_used=trace.n_corners,
        corners_gated=trace.n_gated,
        imu_samples_used=len(imu_records),
        reprojection_rms_px=_rms(records),
        nis_mean=_nis_per_dof(records),
        imu_nis_mean=_nis_per_dof(imu_records),
        neg_log_likelihood=_neg_log_likelihood(records + imu_records),
        fixed=list(options.fixed),
        motion_prior={
            "snap_density": options.motion.snap_density,
            "angular_snap_density": options.motion.angular_snap_density,
        },
        filter_runtime_s=runtime,
    )
    return FilterResult(
        layout=layout,
        x=x,
        P=P,
        calibration=Calibration(cal.cameras, cal.imu, noise, cal.camera_std, cal.imu_std, {}, diagnostics),
        records=records,
        imu_records=imu_records,
        history=_history(layout, trace),
        n_frames_used=n_used,
        n_corners_used=trace.n_corners,
        n_corners_gated=trace.n_gated,
        runtime_s=runtime,
    )
