"""Result files in the formats of the VIO systems users run: OpenVINS's ``kalibr_imu_chain.yaml``
and Basalt's ``calib.json`` (docs/conventions.md, "Files for other tools", states each mapping).

**OpenVINS** (``imu0:`` block, read with OpenCV's ``FileStorage``): OpenVINS corrects a raw
sample by ``a = R_ACCtoIMU D_a (a_m - b_a)`` and ``ω = R_GYROtoIMU D_w (ω_m - b_g - T_g a)`` with
``D = T⁻¹`` of the file's ``Ta`` / ``Tw``, and in its ``rpng`` model keeps the upper triangle of
``D``. Ours is ``x = M⁻¹ S⁻¹ (y - b)`` with ``M`` unit upper-triangular, so ``D = (S M)⁻¹`` is
upper triangular and the mapping is exact: ``model: rpng``, ``Ta = S_a M_a``, ``Tw = S_g M_g``,
``R_IMUtoACC = R_IMUtoGYRO = I``, ``Tg = 0``. OpenVINS estimates the biases online; ours are not
in its format (they are in ``calibration.json``).

**Basalt** (``value0``, basalt-headers' cereal serialisation): ``calibrated = (I + A) y - b``
with the accelerometer's ``A`` lower triangular (9 numbers: ``b``, then ``A``'s first column,
``A_11, A_21, A_22``) and the gyro's full (12 numbers: ``b``, then ``A`` column by column). Our
``D_a`` is upper triangular, so Basalt's IMU frame ``I'`` is ours turned by the ``Q`` of the
QL decomposition ``D_a = Q L`` (``Q`` a rotation within the misalignment angles, ``L`` lower
triangular with a positive diagonal): in ``I'`` the accelerometer reads ``L (y - b_a)``, the gyro
``Qᵀ D_g (y - b_g)``, and every camera's ``T_imu_cam`` is ``diag(Qᵀ, 1) T_I_C``. Noise entries
are Basalt's continuous-time densities (it multiplies them by ``√rate``); ``cam_time_offset_ns``
is the camera's time delay, ``t_imu = t_cam + offset``. Basalt's models here are ``kb4`` (our
``pinhole-equi``) and distortion-free ``pinhole``; a calibration in another model is not written
(:func:`basalt_calibration` says why).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.linalg import rq
from scipy.spatial.transform import Rotation

from graycal.data.kalibr_yaml import dump_yaml
from graycal.models.imu import TriadIntrinsics
from graycal.models.params import CameraCalibration, ImuCalibration, NoiseParams


def correction_matrix(triad: TriadIntrinsics) -> np.ndarray:
    """``D = (S M)⁻¹``: our correction ``x = D (y - b)`` of one triad."""
    return np.linalg.inv(triad.matrix())


def _rows(a) -> list:
    return [[float(v) for v in row] for row in np.asarray(a, dtype=float)]


def _require_random_walks(noise: NoiseParams) -> None:
    """A 0 random walk would freeze the VIO's biases: refused (``workflow.with_random_walks``
    puts a stated prior where they were not estimated)."""
    if not (noise.accel_random_walk > 0 and noise.gyro_random_walk > 0):
        raise ValueError("the random walks must be positive (a stated prior where they were not estimated)")


def openvins_imu_chain(imu: ImuCalibration, noise: NoiseParams, rate_hz: float, rostopic: str = "/imu0") -> dict:
    """The ``imu0:`` mapping of OpenVINS's ``kalibr_imu_chain.yaml`` (module docstring); the
    random walks are ``noise``'s, which must be positive (a 0 freezes OpenVINS's biases)."""
    _require_random_walks(noise)
    return {
        "imu0": {
            "T_i_b": _rows(np.eye(4)),
            "accelerometer_noise_density": float(noise.accel_noise_density),
            "accelerometer_random_walk": float(noise.accel_random_walk),
            "gyroscope_noise_density": float(noise.gyro_noise_density),
            "gyroscope_random_walk": float(noise.gyro_random_walk),
            "rostopic": rostopic,
            "time_offset": 0.0,
            "update_rate": round(float(rate_hz), 3),
            "model": "rpng",
            "Tw": _rows(imu.gyroscope.matrix()),
            "R_IMUtoGYRO": _rows(np.eye(3)),
            "Ta": _rows(imu.accelerometer.matrix()),
            "R_IMUtoACC": _rows(np.eye(3)),
            "Tg": _rows(np.zeros((3, 3))),
        }
    }


def write_openvins_imu_chain(path: str | Path, imu: ImuCalibration, noise: NoiseParams, rate_hz: float) -> None:
    Path(path).write_text(dump_yaml(openvins_imu_chain(imu, noise, rate_hz)))


def basalt_imu_frame(imu: ImuCalibration) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, L)`` with ``D_a = Q L`` (module docstring): ``Q`` turns Basalt's IMU frame into ours."""
    R, Q1 = rq(correction_matrix(imu.accelerometer).T)  # D_aᵀ = R Q1, so D_a = Q1ᵀ Rᵀ
    Q, L = Q1.T, R.T
    flip = np.sign(np.diag(L))
    return Q * flip[None, :], flip[:, None] * L


_BASALT_CAMERA = {"pinhole-equi": "kb4"}


def basalt_camera(c: CameraCalibration) -> dict:
    fx, fy, cx, cy = (float(v) for v in c.intrinsics)
    k = [float(v) for v in c.distortion]
    return {
        "camera_type": "kb4",
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "k1": k[0], "k2": k[1], "k3": k[2], "k4": k[3]},
    }


def basalt_unsupported(cameras: dict[str, CameraCalibration]) -> str | None:
    """Why these cameras cannot be written for Basalt, or None."""
    bad = sorted({c.camera_model for c in cameras.values() if c.camera_model not in _BASALT_CAMERA})
    if bad:
        return f"Basalt has no {', '.join(bad)} model here (its kb4 is our pinhole-equi): basalt_calib.json not written"
    return None


def basalt_calibration(
    cameras: dict[str, CameraCalibration], imu: ImuCalibration, noise: NoiseParams, rate_hz: float
) -> dict:
    """Basalt's ``calib.json`` content (module docstring); raises ``ValueError`` where
    :func:`basalt_unsupported` says it cannot be written or a random walk is not positive."""
    why = basalt_unsupported(cameras)
    if why:
        raise ValueError(why)
    _require_random_walks(noise)
    Q, L = basalt_imu_frame(imu)
    acc, gyr = imu.accelerometer, imu.gyroscope
    A_a = L - np.eye(3)
    G = Q.T @ correction_matrix(gyr)
    A_g = G - np.eye(3)
    T_imu_cam = []
    for c in cameras.values():
        T_I_C = np.linalg.inv(c.T_C_I)
        R, p = Q.T @ T_I_C[:3, :3], Q.T @ T_I_C[:3, 3]
        x, y, z, w = Rotation.from_matrix(R).as_quat()  # quat_xyzw, Eigen's storage order
        T_imu_cam.append({"px": p[0], "py": p[1], "pz": p[2], "qx": x, "qy": y, "qz": z, "qw": w})
    first = next(iter(cameras.values()))
    return {
        "value0": {
            "T_imu_cam": [{k: float(v) for k, v in t.items()} for t in T_imu_cam],
            "intrinsics": [basalt_camera(c) for c in cameras.values()],
            "resolution": [[int(c.resolution[0]), int(c.resolution[1])] for c in cameras.values()],
            "calib_accel_bias": [float(v) for v in np.r_[L @ acc.bias, A_a[:, 0], A_a[1, 1], A_a[2, 1], A_a[2, 2]]],
            "calib_gyro_bias": [float(v) for v in np.r_[G @ gyr.bias, A_g[:, 0], A_g[:, 1], A_g[:, 2]]],
            "imu_update_rate": round(float(rate_hz), 3),
            "accel_noise_std": [float(noise.accel_noise_density)] * 3,
            "gyro_noise_std": [float(noise.gyro_noise_density)] * 3,
            "accel_bias_std": [float(noise.accel_random_walk)] * 3,
            "gyro_bias_std": [float(noise.gyro_random_walk)] * 3,
            "cam_time_offset_ns": int(round(first.timeshift_cam_imu_s * 1e9)),
            "vignette": [],
        }
    }


def write_basalt_calibration(
    path: str | Path, cameras: dict[str, CameraCalibration], imu: ImuCalibration, noise: NoiseParams, rate_hz: float
) -> None:
    Path(path).write_text(json.dumps(basalt_calibration(cameras, imu, noise, rate_hz), indent=2))
