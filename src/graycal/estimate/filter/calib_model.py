"""The calibration filter's model: rig motion, IMU and camera measurements (numpy).

**Both IMU sensors are measurements of an explicitly modelled, smooth motion**, not inputs.
Driving the filter with raw samples as inputs (their noise as process noise) puts noisy
measured quantities into the regressors of the calibration: the accelerometer's specific
force into the scale and lever-arm estimates, and, through the rotation integrated from the
raw gyro, noise-driven angular accelerations into the lever-arm kinematics. Both are
errors-in-variables settings whose estimates are biased (docs/method.md §1 has the measured
sizes). With the motion as state, the sensor noise stays measurement noise.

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
n-th derivative (``kernels.chain_constants``). A third-order chain lags a smooth motion far
less than a second-order one, which matters: a lag looks like a time delay.

**IMU measurement** at each sample (UKF update, 6-D, ``σ = density * sqrt(rate)`` per axis):

    y_g = S_g M_g ω + b_g,      y_a = S_a M_a R_W_Iᵀ (a_W_I - g_W) + b_a,      g_W = |g| R_g e_z

**Camera measurement** of a frame stamped ``t_cam``: corner j measured at row ``v_j`` was
exposed at ``t_j = t_cam + dt + v_j ℓ`` (IMU clock; dt and ℓ from the sigma point, so the
frame's reference time depends on the state). The state sits at the frame's reference time
``t_r`` (by default its *last* row under the current estimates, ``FilterOptions.frame_reference``);
each sigma point moves its pose by ``δ_j = t_j - t_r`` (``δ <= 0`` at the last row) with its
own (bias-free) rate and derivatives:

    R(t_j) = R Exp(ω δ + α δ²/2 + ζ δ³/6),      p(t_j) = p + v δ + a δ²/2 + j δ³/6

Third order, the chains' own; the dropped fourth-order terms are far below a pixel over a
frame's readout.

*Why the last row.* With the frame processed at its middle row, half of its rows lie after
IMU samples the filter has not yet fused, and their poses come from the prior's extrapolation
alone; the (very informative) corner update then linearises the latent motion where the IMU
would soon have contradicted it, which biases the lever arm along the optical axis and the
time delay (measured in docs/method.md). At the last row every row is in the state's past.
Then ``p_C = R_C_I R(t_j)ᵀ (p_W - p(t_j)) + t_C_I`` and ``uv = π(p_C)`` with the sigma point's
intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.estimate.filter import kernels
from graycal.estimate.state.calibration_blocks import CAMERA_READS, IMU_READS, MOTION_BLOCKS, TRIAD_PARTS
from graycal.estimate.state.layout import SigmaPoints, StateLayout
from graycal.geometry import so3
from graycal.models.camera import camera_model_class
from graycal.models.imu import discretise_density, imu_measurement, specific_force
from graycal.models.params import NoiseParams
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
