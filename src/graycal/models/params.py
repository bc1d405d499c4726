"""Parameter records: one camera-IMU calibration, the IMU's intrinsics, the noise densities.

These are the values graycal estimates and writes to ``calibration.json`` (docs/conventions.md); the
simulator's ``truth.json`` uses the same records. All SI units; ``T_C_I`` maps IMU points into
the camera (Kalibr's ``T_cam_imu``); ``timeshift_cam_imu_s`` has ``t_imu = t_cam + shift``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from graycal.models.camera import CameraModel, make_camera
from graycal.models.imu import TriadIntrinsics

STANDARD_GRAVITY_M_S2 = 9.80665


def _frozen(a, shape=None) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if shape is not None:
        arr = arr.reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class NoiseParams:
    """Continuous-time IMU noise densities and pixel noise (units in the names)."""

    accel_noise_density: float = 0.1  # m/s^2/sqrt(Hz)
    gyro_noise_density: float = 0.1 * np.pi / 180.0  # rad/s/sqrt(Hz)
    accel_random_walk: float = 0.0  # m/s^3/sqrt(Hz)
    gyro_random_walk: float = 0.0  # rad/s^2/sqrt(Hz)
    pixel_noise_std_px: float = 1.0  # px


@dataclass(frozen=True)
class RandomWalkPrior:
    """Bias random walks written where the recording does not estimate them: the published
    values of a mid-grade MEMS IMU (EuRoC's ADIS16448, in Kalibr's own ``imu.yaml`` for it)."""

    accel_random_walk: float = 3.0e-3  # m/s^3/sqrt(Hz)
    gyro_random_walk: float = 1.9393e-5  # rad/s^2/sqrt(Hz)


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Intrinsics, rolling shutter and extrinsics of one camera relative to the IMU."""

    camera_model: str
    resolution: tuple[int, int]
    intrinsics: np.ndarray
    distortion: np.ndarray
    T_C_I: np.ndarray = field(default_factory=lambda: np.eye(4))
    timeshift_cam_imu_s: float = 0.0
    line_delay_s: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "intrinsics", _frozen(self.intrinsics, (-1,)))
        object.__setattr__(self, "distortion", _frozen(self.distortion, (-1,)))
        object.__setattr__(self, "T_C_I", _frozen(self.T_C_I, (4, 4)))
        object.__setattr__(self, "resolution", (int(self.resolution[0]), int(self.resolution[1])))
        make_camera(self.camera_model, self.intrinsics, self.distortion)  # validates sizes

    @property
    def R_C_I(self) -> np.ndarray:
        return self.T_C_I[:3, :3]

    @property
    def t_C_I(self) -> np.ndarray:
        return self.T_C_I[:3, 3]

    def camera(self) -> CameraModel:
        return make_camera(self.camera_model, self.intrinsics, self.distortion)

    def replace(self, **changes) -> CameraCalibration:
        return replace(self, **changes)


@dataclass(frozen=True, eq=False)
class CameraStd:
    """1-sigma of a :class:`CameraCalibration`; ``None`` marks a parameter held fixed.

    ``rotation_rad`` is the 1-sigma of the right-perturbation error vector of ``R_C_I``;
    ``T_cn_cnm1_*`` that of the transform from the previous camera of a jointly calibrated rig
    (Kalibr's ``T_cn_cnm1``, camera n-1 points into this camera; None otherwise).
    """

    intrinsics: np.ndarray | None = None
    distortion: np.ndarray | None = None
    line_delay_s: float | None = None
    rotation_rad: np.ndarray | None = None
    translation_m: np.ndarray | None = None
    timeshift_cam_imu_s: float | None = None
    T_cn_cnm1_rotation_rad: np.ndarray | None = None
    T_cn_cnm1_translation_m: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class ImuCalibration:
    """Accelerometer and gyroscope intrinsics and gravity in the target frame ``g_W``."""

    accelerometer: TriadIntrinsics = field(default_factory=TriadIntrinsics)
    gyroscope: TriadIntrinsics = field(default_factory=TriadIntrinsics)
    gravity_in_target: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, STANDARD_GRAVITY_M_S2]))

    def __post_init__(self):
        object.__setattr__(self, "gravity_in_target", _frozen(self.gravity_in_target, (3,)))


@dataclass(frozen=True, eq=False)
class TriadStd:
    scale: np.ndarray | None = None
    misalignment: np.ndarray | None = None
    bias: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class ImuStd:
    accelerometer: TriadStd = field(default_factory=TriadStd)
    gyroscope: TriadStd = field(default_factory=TriadStd)
    gravity_in_target: np.ndarray | None = None


class DiagnosticsRecord(Protocol):
    """A typed record of how a result was obtained (``estimate.run_record.RunDiagnostics``, the
    filter's or the cameras-only calibration's record): ``calibration.json`` writes its
    ``to_json()``."""

    def to_json(self) -> dict: ...


@dataclass(frozen=True, eq=False)
class Calibration:
    """A full result (or a truth/initial guess): cameras by name, IMU, noise, uncertainties.

    ``noise_std`` maps NoiseParams field names to 1-sigma; ``diagnostics`` says how the result
    was obtained: the estimator's typed record (:class:`DiagnosticsRecord`) for a run of this
    process, plain JSON values (numbers, strings, lists, dicts) for one read back from a file,
    a simulator's truth or a Kalibr file.
    """

    cameras: dict[str, CameraCalibration]
    imu: ImuCalibration = field(default_factory=ImuCalibration)
    noise: NoiseParams | None = None
    camera_std: dict[str, CameraStd] = field(default_factory=dict)
    imu_std: ImuStd | None = None
    noise_std: dict[str, float] = field(default_factory=dict)
    diagnostics: dict | DiagnosticsRecord = field(default_factory=dict)
