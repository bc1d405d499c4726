"""The calibration filter: a UKF over rig motion and every calibration parameter.

**Both IMU sensors are measurements of an explicitly modelled, smooth motion**, not inputs.
Driving the filter with raw samples as inputs (their noise as process noise) puts noisy
measured quantities into the regressors of the calibration: the accelerometer's specific
force into the scale and lever-arm estimates, and, through the rotation integrated from the
raw gyro, noise-driven angular accelerations (2.5 rad/s² per 100-Hz sample for the reference
gyro, as large as the true ones) into the lever-arm kinematics. Both are errors-in-variables
settings whose estimates are biased (measured on the reference scenario: accelerometer scales
+2..4 %, lever arm along the optical axis +40..150 mm, 3-10 sigma; smoothing the gyro alone
cut the lever-arm bias 4x). With the motion as state, the sensor noise stays measurement noise.

**State**: ``p_W_I, v_W_I, a_W_I, j_W_I`` (IMU origin and its derivatives in W),
``R_W_I, omega_I, alpha_I, zeta_I`` (attitude, body rate and its two derivatives) and the
calibration blocks.

**Motion model**: two integrator chains of order n = 4 (``ORDER``) driven by white noise on
their last derivative: snap on the translation (density ``q_s`` [m/s⁴/√Hz]) and the angular
jerk's rate on the rotation (``q_r`` [rad/s⁴/√Hz]); calibration constant, biases optionally
random walks. Over a step Δ, with ``φ = ω Δ + α Δ²/2 + ζ Δ³/6``:

    p⁺ = p + v Δ + a Δ²/2 + j Δ³/6,  v⁺ = v + a Δ + j Δ²/2,  a⁺ = a + j Δ,  j⁺ = j
    R⁺ = R Exp(φ),                    ω⁺ = ω + α Δ + ζ Δ²/2,  α⁺ = α + ζ Δ,  ζ⁺ = ζ

Linear except for the attitude; the unscented transform of a linear map is that map, so the
prediction applies ``P⁺ = F P Fᵀ + Q`` directly, with ``δR⁺ = Exp(-φ) δR + J_r(φ) (Δ δω +
Δ²/2 δα + Δ³/6 δζ)`` (first order in the 10-ms step) and the exact discretisation of a white
n-th derivative (``kernels.chain_constants``). A third-order chain lags a smooth motion far less than a
second-order one, which matters: a lag looks like a time delay (-1..-2 ms with order 3).

**IMU measurement** at each sample (UKF update, 6-D, ``σ = density * sqrt(rate)`` per axis):

    y_g = S_g M_g ω + b_g,      y_a = S_a M_a R_W_Iᵀ (a_W_I - g_W) + b_a,      g_W = |g| R_g e_z

**Camera measurement** of a frame stamped ``t_cam``: corner j measured at row ``v_j`` was
exposed at ``t_j = t_cam + dt + v_j ℓ`` (IMU clock; dt and ℓ from the sigma point, so the
frame's reference time depends on the state). The state sits at the frame's reference time
``t_r`` (by default its *last* row under the current estimates, ``FilterOptions.frame_reference``);
each sigma point moves its pose by ``δ_j = t_j - t_r`` (here ``-40 ms <= δ <= 0``) with its own
(bias-free) rate and derivatives:

    R(t_j) = R Exp(ω δ + α δ²/2 + ζ δ³/6),      p(t_j) = p + v δ + a δ²/2 + j δ³/6

Third order, the chains' own: the dropped fourth-order terms are below 1e-6 rad and 1 um for
|δ| <= 40 ms on the reference motion, far below a pixel.

*Why the last row.* With the frame processed at its middle row, half of its rows lie after
IMU samples the filter has not yet fused, and their poses come from the prior's extrapolation
alone; the (very informative) corner update then linearises the latent motion where the IMU
would soon have contradicted it. On a random-rotation seed with perfect corners and the
reference IMU noise that biased the lever arm along the optical axis by +42 mm (17 σ) and the
time delay by -0.50 ms; processed at the last row (every row in the past of the state): +15 mm
(4.3 σ) and +0.008 ms; with 0.3-px corners over six seeds the lever-arm error went from
3.7-6.4 σ to 0.2-4.0 σ, the 1-px reference scenario is unchanged (docs/method.md).
Then ``p_C = R_C_I R(t_j)ᵀ (p_W - p(t_j)) + t_C_I`` and ``uv = π(p_C)`` with the sigma point's
intrinsics. Corners whose 2-D innovation fails a chi-square gate on their 2x2 block of S are
dropped and counted - unless more than half of the frame's corners fail: then the prediction,
not the corners, is off (on EuRoC, dead reckoning through a 1.2-s gap without the target drifted
10 cm; gating corner by corner rejected 299 of the next 300 frames, 37 k corners, and the filter
never regained the target), and the whole frame is used.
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
from graycal.estimate.filter.imu_track import ImuTrack
from graycal.estimate.filter.motion_init import MIN_CORNERS, initial_motion
from graycal.estimate.state.calibration_blocks import (
    CALIBRATION_BLOCKS,
    CAMERA_READS,
    IMU_READS,
    MOTION_BLOCKS,
    TRIAD_PARTS,
    PriorSigmas,
    build_layout,
    calibration_from_state,
    prior_sigma_vector,
    values_from_calibration,
)
from graycal.estimate.state.layout import SigmaPoints, StateLayout
from graycal.geometry import so3
from graycal.models.camera import camera_model_class
from graycal.models.imu import discretise_density, imu_measurement, specific_force
from graycal.models.params import Calibration, CameraCalibration, ImuCalibration, NoiseParams
from graycal.models.rolling_shutter import row_time_s

MAX_MOTION_DENSITY = 1e5  # a measured motion density is clipped to this for a filter run


@dataclass(frozen=True)
class MotionPrior:
    """How smooth the rig's motion is: densities of the white noise that drives the last
    derivative of each motion chain (snap of the position, rate of the angular jerk)."""

    snap_density: float = 100.0  # m/s^4/sqrt(Hz)
    angular_snap_density: float = 100.0  # rad/s^4/sqrt(Hz)

    def clipped(self, low: MotionPrior | float = 1.0, high: float = MAX_MOTION_DENSITY) -> MotionPrior:
        """Each density within ``[low, high]`` (``low`` per chain when it is a MotionPrior): a
        density measured on data, kept within what the filter runs with."""
        lo = low if isinstance(low, MotionPrior) else MotionPrior(low, low)
        return MotionPrior(
            float(np.clip(self.snap_density, lo.snap_density, high)),
            float(np.clip(self.angular_snap_density, lo.angular_snap_density, high)),
        )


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

    def neg_log_likelihood(self, include_imu: bool = True) -> float:
        """``Σ_k (ν_kᵀ S_k⁻¹ ν_k + log det S_k)`` over the updates (noise-id criterion)."""
        recs = self.records + (self.imu_records if include_imu else ())
        return float(sum(r.nis + r.log_det_S for r in recs))

    @property
    def nis_mean_per_dof(self) -> float:
        dof = sum(r.dof for r in self.records)
        return float(sum(r.nis for r in self.records) / dof) if dof else float("nan")

    @property
    def imu_nis_mean_per_dof(self) -> float:
        dof = sum(r.dof for r in self.imu_records)
        return float(sum(r.nis for r in self.imu_records) / dof) if dof else float("nan")

    def reprojection_rms_px(self) -> float:
        n = sum(r.dof for r in self.records)
        return float(np.sqrt(sum(float(r.innovation @ r.innovation) for r in self.records) / n)) if n else float("nan")


ORDER = 4  # states per motion chain: value and three derivatives


class CalibrationModel:
    """Motion, IMU and camera models of one camera-IMU pair (module docstring)."""

    def __init__(
        self,
        layout: StateLayout,
        imu_rate_hz: float,
        camera_model: str,
        gravity_m_s2: float,
        noise: NoiseParams,
        motion: MotionPrior,
    ):
        self.layout = layout
        self.cam_cls = camera_model_class(camera_model)
        self.g = gravity_m_s2
        self.noise = noise
        self.motion = motion
        L = layout
        self.s_trans = [L.storage_slice(n) for n in MOTION_BLOCKS[:ORDER]]
        self.s_rot = [L.storage_slice(n) for n in MOTION_BLOCKS[ORDER:]]
        self.n_motion = 6 * ORDER
        assert L.tangent_slice("p_W_I").start == 0 and L.tangent_slice(MOTION_BLOCKS[-1]).stop == self.n_motion, (
            "motion blocks lead the layout"
        )
        sg = discretise_density(noise.gyro_noise_density, imu_rate_hz)
        sa = discretise_density(noise.accel_noise_density, imu_rate_hz)
        self.R_imu = np.diag([sg * sg] * 3 + [sa * sa] * 3)
        self.bias_rw = [
            (L.tangent_slice(n), rw * rw)
            for n, rw in (("gyro_bias", noise.gyro_random_walk), ("accel_bias", noise.accel_random_walk))
            if rw > 0 and n in L
        ]

    # ------------------------------------------------------------------------- motion
    def predict(self, x: np.ndarray, P: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One step of both integrator chains with its exact Q (module docstring)."""
        if dt <= 0.0:
            return x, P
        n = ORDER
        x = x.copy()
        # T: chain transition x_i+ = sum_k dt^k/k! x_(i+k); w: weights of (ω, α, ζ) in φ
        Q_tr, Q_rot, T, w = kernels.chain_constants(
            dt, self.motion.snap_density**2, self.motion.angular_snap_density**2
        )
        tr = np.stack([x[s] for s in self.s_trans])  # (n, 3)
        tr = T @ tr
        for s, v in zip(self.s_trans, tr):
            x[s] = v
        rot = np.stack([x[s] for s in self.s_rot[1:]])  # (n-1, 3): rate and its derivatives
        phi = w @ rot
        R = x[self.s_rot[0]].reshape(3, 3)
        x[self.s_rot[0]] = (R @ so3.exp(phi)).reshape(9)
        rot = T[1:, 1:] @ rot
        for s, v in zip(self.s_rot[1:], rot):
            x[s] = v
        I3 = np.eye(3)
        m = self.n_motion
        F = np.eye(m)
        F[: 3 * n, : 3 * n] = np.kron(T, I3)
        F[3 * n :, 3 * n :] = np.kron(T, I3)
        F[3 * n : 3 * n + 3, 3 * n : 3 * n + 3] = so3.exp(-phi)
        Jr = so3.right_jacobian(phi)
        for k in range(1, n):
            F[3 * n : 3 * n + 3, 3 * n + 3 * k : 3 * n + 3 * k + 3] = Jr * w[k - 1]
        P = P.copy()
        P[:m, :] = F @ P[:m, :]
        P[:, :m] = P[:, :m] @ F.T
        P[: 3 * n, : 3 * n] += np.kron(Q_tr, I3)
        P[3 * n : m, 3 * n : m] += np.kron(Q_rot, I3)
        for sl, q in self.bias_rw:
            P[sl, sl] += I3 * (q * dt)
        return x, P

    # ---------------------------------------------------------------------- measurements
    def gravity(self, sp: SigmaPoints) -> np.ndarray:
        return self.g * sp.get("gravity_dir")[..., :, 2]

    IMU_READS = IMU_READS  # the blocks each measurement reads, from the block table
    CAMERA_READS = CAMERA_READS

    def imu(self, sp: SigmaPoints) -> np.ndarray:
        """Predicted ``[y_g, y_a]`` (n, 6)."""
        f = specific_force(sp.get("R_W_I"), sp.get("a_W_I"), self.gravity(sp))
        gyro, accel = (tuple(sp.get(f"{s}_{k}") for k in TRIAD_PARTS) for s in ("gyro", "accel"))
        return imu_measurement(sp.get("omega_I"), f, gyro, accel)

    def project(self, sp: SigmaPoints, t_ref: float, t_cam: float, uv_meas: np.ndarray, p_W: np.ndarray) -> np.ndarray:
        """Predicted corners ``(n, 2N)`` of one frame for sigma points at time ``t_ref``."""
        dt = sp.get("timeshift_cam_imu_s")[:, 0]
        ld = sp.get("line_delay_s")[:, 0]
        delta = row_time_s(t_cam - t_ref, uv_meas[None, :, 1], dt[:, None], ld[:, None])  # (n, N), from t_ref
        d = delta[..., None]
        d2, d3 = d * d / 2.0, d * d * d / 6.0
        phi = sp.get("omega_I")[:, None, :] * d + sp.get("alpha_I")[:, None, :] * d2 + sp.get("zeta_I")[:, None, :] * d3
        R_rows = sp.get("R_W_I")[:, None] @ so3.exp(phi)
        p = (
            sp.get("p_W_I")[:, None, :]
            + sp.get("v_W_I")[:, None, :] * d
            + sp.get("a_W_I")[:, None, :] * d2
            + sp.get("j_W_I")[:, None, :] * d3
        )
        p_I = np.einsum("nmji,nmj->nmi", R_rows, p_W[None] - p)
        p_C = np.einsum("nij,nmj->nmi", sp.get("R_C_I"), p_I) + sp.get("t_C_I")[:, None, :]
        params = np.concatenate([sp.get("focal"), sp.get("principal_point"), sp.get("distortion")], axis=-1)
        uv, _ = self.cam_cls.project_params(params, p_C, validity=False)
        return uv.reshape(sp.n, -1)


class _ImuKernel:
    """Arguments of ``kernels.imu_step`` for one layout, and the per-step constants by Δ."""

    def __init__(self, layout: StateLayout, model: "CalibrationModel", w: ukf.UkfWeights, reads: np.ndarray):
        L = layout
        assert ORDER == 4 and (
            L.storage_slice("R_W_I").start,
            L.storage_slice("omega_I").start,
            L.storage_slice("zeta_I").stop,
        ) == (
            kernels.S_R,
            kernels.S_OMEGA,
            kernels.S_END,
        ), "the kernels index order-4 motion chains at the start of the state"
        fixed = [(n, np.asarray(v, dtype=float).reshape(-1)) for n, v in L.fixed.items()]
        self.S = L.storage_size
        self.xa = np.zeros(self.S + sum(v.size for _, v in fixed))
        off = {}
        o = self.S
        for n, v in fixed:
            self.xa[o : o + v.size] = v
            off[n] = o
            o += v.size
        self._fixed_off = off
        pos_of = {int(t): i for i, t in enumerate(reads)}
        q_s, q_pos = [], []
        for n in CalibrationModel.IMU_READS:
            if n in L:
                q_s.append(L.storage_slice(n).start)
                q_pos.append(pos_of[L.tangent_slice(n).start])
            else:
                q_s.append(off[n])
                q_pos.append(-1)
        self.q_s, self.q_pos = np.array(q_s, dtype=np.int64), np.array(q_pos, dtype=np.int64)
        kinds = {"vec": 0, "rot": 1, "dir": 2}
        self.blk = (
            np.array([kinds[b.kind] for b in L.blocks], dtype=np.int64),
            np.array([L.storage_slice(b.name).start for b in L.blocks], dtype=np.int64),
            np.array([L.tangent_slice(b.name).start for b in L.blocks], dtype=np.int64),
            np.array([b.tangent for b in L.blocks], dtype=np.int64),
        )
        self.rw_t = np.array([sl.start for sl, _ in model.bias_rw], dtype=np.int64)
        self.rw_q = np.array([q for _, q in model.bias_rw], dtype=float)
        self.model, self.w, self.reads = model, w, reads

    def constants(self, dt: float):
        m = self.model.motion
        return kernels.chain_constants(dt, m.snap_density**2, m.angular_snap_density**2)

    def boxplus(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``x ⊞ dx`` for the whole state (compiled; same as ``layout.boxplus``)."""
        xa = np.concatenate([x, self.xa[self.S :]])
        kernels.boxplus_all(xa, dx, *self.blk)
        return xa[: self.S]

    def predict(self, P: np.ndarray, dt: float) -> None:
        """Motion step of ``xa`` and ``P`` in place."""
        if dt > 0.0:
            Q_tr, Q_rot, T, wts = self.constants(dt)
            kernels.predict(self.xa, P, dt, Q_tr, Q_rot, T, wts, self.rw_t, self.rw_q)

    def camera_h(self, layout: StateLayout):
        """A measurement function for ``ukf.update`` that projects with the compiled kernel
        (radial/radtan family), or None for models the kernel does not cover."""
        cls = self.model.cam_cls
        if cls.name not in ("pinhole-radial", "pinhole-radtan"):
            return None
        L = layout
        off = self._fixed_off
        q_s, q_pos = [], []
        for n in CalibrationModel.CAMERA_READS:
            if n in L:
                q_s.append(L.storage_slice(n).start)
                q_pos.append(L.tangent_slice(n).start)  # full-tangent position (D is full width)
            else:
                q_s.append(off[n])
                q_pos.append(-1)
        q_s, q_pos = np.array(q_s, dtype=np.int64), np.array(q_pos, dtype=np.int64)
        n_focal, n_dist = len(cls.intrinsic_names) - 2, len(cls.distortion_names)

        def make(t_ref, t_cam, uv, p_W):
            def h(sp):
                xa = self.xa
                if not np.shares_memory(sp.x, self.xa):
                    xa = self.xa.copy()  # an iterated update linearises around another point
                    xa[: self.S] = sp.x
                return kernels.camera_predict(xa, sp.D, q_s, q_pos, n_focal, n_dist, t_ref, t_cam, uv, p_W)

            return h

        return make

    def step(self, P: np.ndarray, dt: float, z: np.ndarray) -> tuple[float, float]:
        Q_tr, Q_rot, T, wts = self.constants(max(dt, 0.0))
        w = self.w
        return kernels.imu_step(
            self.xa,
            P,
            dt,
            Q_tr,
            Q_rot,
            T,
            wts,
            self.rw_t,
            self.rw_q,
            z,
            self.model.R_imu,
            w.wm,
            w.wc,
            w.c,
            self.reads,
            self.q_s,
            self.q_pos,
            self.model.g,
            *self.blk,
        )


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


_NO_INNOVATION = np.zeros(0)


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


class _Stepper:
    """The filter's two paths behind one interface: the compiled IMU-rate kernels
    (``_ImuKernel``) when numba is there, else the plain-numpy twin (``CalibrationModel`` +
    ``ukf.update``). The current state is ``self.x``. Every method returns the new ``P``: the
    compiled path updates ``P`` (and the storage behind ``self.x``) in place and returns the
    same array, the numpy path returns new arrays; callers always use what is returned."""

    def __init__(
        self,
        layout: StateLayout,
        model: CalibrationModel,
        w_imu: ukf.UkfWeights,
        imu_reads: np.ndarray,
        x: np.ndarray,
        compiled: bool,
    ):
        self.layout, self.model, self.w_imu, self.imu_reads = layout, model, w_imu, imu_reads
        self.kern = _ImuKernel(layout, model, w_imu, imu_reads) if compiled else None
        self.camera_h = self.kern.camera_h(layout) if self.kern is not None else None
        self.boxplus = self.kern.boxplus if self.kern is not None else None
        self.set_x(x)

    def set_x(self, x: np.ndarray) -> None:
        """Take ``x`` as the state (compiled path: copied into the kernel's storage, viewed)."""
        if self.kern is not None:
            self.kern.xa[: self.kern.S] = x
            x = self.kern.xa[: self.kern.S]
        self.x = x

    def imu(self, P: np.ndarray, dt: float, z: np.ndarray, t_s: float) -> tuple[np.ndarray, ukf.StepRecord]:
        """Predict by ``dt`` and update with the IMU sample ``z``."""
        m = self.model
        if self.kern is not None:
            try:
                nis, logdet = self.kern.step(P, dt, z)
                return P, ukf.StepRecord(t_s, None, _NO_INNOVATION, None, float(nis), float(logdet), 6)
            except np.linalg.LinAlgError:  # lost definiteness: redo the update the robust way
                xn, P, r = ukf.update(
                    self.layout,
                    np.array(self.x),
                    P,
                    z,
                    m.imu,
                    m.R_imu,
                    self.w_imu,
                    t_s=t_s,
                    keep_S=False,
                    reads=self.imu_reads,
                )
                self.kern.xa[: self.kern.S] = xn
                return P, r
        x, P = m.predict(self.x, P, dt)
        self.x, P, r = ukf.update(
            self.layout, x, P, z, m.imu, m.R_imu, self.w_imu, t_s=t_s, keep_S=False, reads=self.imu_reads
        )
        return P, r

    def predict(self, P: np.ndarray, dt: float) -> np.ndarray:
        """Motion step by ``dt``."""
        if self.kern is not None:
            self.kern.predict(P, dt)
            return P
        self.x, P = self.model.predict(self.x, P, dt)
        return P

    def projection(self, t_ref: float, t_cam: float, uv: np.ndarray, p_W: np.ndarray):
        """Measurement function of one frame's corners for ``ukf.update``."""
        if self.camera_h is not None:
            return self.camera_h(t_ref, t_cam, uv, p_W)
        return lambda sp: self.model.project(sp, t_ref, t_cam, uv, p_W)


@dataclass
class _Run:
    """Everything one filter run sets up before its first step (``_setup``)."""

    stream: CameraStream
    imu: ImuTrack
    imu_z: np.ndarray  # (N, 6) [y_g, y_a]
    gravity_m_s2: float
    motion: object  # motion_init.InitialMotion
    layout: StateLayout
    model: CalibrationModel
    P: np.ndarray
    stepper: _Stepper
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
    stepper = _Stepper(layout, model, w_imu, imu_reads, layout.pack(values), options.use_kernels and kernels.HAVE_NUMBA)
    return _Run(
        stream,
        imu,
        np.concatenate([rec.imu.gyro_rad_s, rec.imu.accel_m_s2], axis=1),
        gravity_m_s2,
        motion,
        layout,
        model,
        P,
        stepper,
        cam_reads,
        w_cam,
        _gate(options.gate_probability, 0.1 * float(max(res))),
        noise.pixel_noise_std_px**2,
        options.frame_reference * (initial.resolution[1] - 1),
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
    cal_names = [n for n in CALIBRATION_BLOCKS if n in layout]
    X_hist = np.array(trace.x)
    sig_hist = np.sqrt(np.maximum(np.array(trace.var), 0.0))
    history = FilterHistory(
        np.array(trace.t),
        {n: _history_values(layout, X_hist, n) for n in cal_names},
        {n: sig_hist[:, layout.tangent_slice(n)] for n in cal_names},
        np.array(trace.frame),
        np.array(layout.get(X_hist, "R_W_I")),
        np.array(layout.get(X_hist, "p_W_I")),
        np.array(layout.get(X_hist, "v_W_I")),
    )
    records, imu_records = tuple(trace.records), tuple(trace.imu_records)
    res = FilterResult(layout, x, P, cal, records, imu_records, history, n_used, trace.n_corners, trace.n_gated, 0.0)
    runtime = time.perf_counter() - t_start
    diagnostics = FilterDiagnostics(
        frames_used=n_used,
        corners_used=trace.n_corners,
        corners_gated=trace.n_gated,
        imu_samples_used=len(imu_records),
        reprojection_rms_px=res.reprojection_rms_px(),
        nis_mean=res.nis_mean_per_dof,
        imu_nis_mean=res.imu_nis_mean_per_dof,
        neg_log_likelihood=res.neg_log_likelihood(),
        fixed=list(options.fixed),
        motion_prior={
            "snap_density": options.motion.snap_density,
            "angular_snap_density": options.motion.angular_snap_density,
        },
        filter_runtime_s=runtime,
    ).to_json()
    result_cal = Calibration(cal.cameras, cal.imu, noise, cal.camera_std, cal.imu_std, {}, diagnostics)
    return FilterResult(
        layout, x, P, result_cal, records, imu_records, history, n_used, trace.n_corners, trace.n_gated, runtime
    )
