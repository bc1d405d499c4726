"""Simulation scenarios: the reference defaults (reference text, Section 6.1) and YAML overrides.

A scenario YAML holds any subset of the keys below (nested as shown); everything else keeps its
reference value. Unknown keys and values of the wrong kind are errors naming the file and key.
Every key is documented in ``docs/scenario.md``. Vectors of three may be given as one number
(the same value on every axis).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from graycal.errors import InputError, ScenarioError

DEG = math.pi / 180.0


@dataclass(frozen=True)
class CameraScenario:
    camera_model: str = "pinhole-radial"
    resolution: tuple[int, int] = (1280, 960)
    intrinsics: tuple[float, ...] = (700.0, 640.0, 480.0)
    distortion: tuple[float, ...] = (0.1, -0.1)
    line_delay_s: float = 41.8e-6
    pixel_noise_std_px: float = 1.0


@dataclass(frozen=True)
class ExtrinsicsScenario:
    """Camera 0 relative to the IMU: ``R_C_I`` from xyz Euler angles, ``t_C_I``, time delay."""

    rotation_euler_xyz_deg: tuple[float, float, float] = (50.0, -50.0, 50.0)
    translation_m: tuple[float, float, float] = (0.05, 0.05, -0.05)
    timeshift_cam_imu_s: float = 0.1


@dataclass(frozen=True)
class StereoScenario:
    """Camera 1 (with ``--stereo``; or any further camera of a simulated rig): ``T_cam0_camN``
    (maps its points into cam0), its lens, its frame rate (0: the scenario's) and its time delay
    relative to camera 0's."""

    rotation_euler_xyz_deg: tuple[float, float, float] = (0.5, -1.0, 0.3)
    translation_m: tuple[float, float, float] = (0.11, 0.0, 0.0)
    camera: CameraScenario = field(
        default_factory=lambda: CameraScenario(intrinsics=(705.0, 636.0, 484.0), distortion=(0.09, -0.08))
    )
    rate_hz: float = 0.0
    timeshift_offset_s: float = 0.0


@dataclass(frozen=True)
class TriadScenario:
    scale: tuple[float, float, float] = (1.1, 1.1, 1.1)
    misalignment: tuple[float, float, float] = (0.03, 0.03, 0.03)
    bias: tuple[float, float, float] = (0.1, 0.1, 0.1)


@dataclass(frozen=True)
class ImuScenario:
    rate_hz: float = 100.0
    accel_noise_density: float = 0.1  # m/s^2/sqrt(Hz)
    gyro_noise_density: float = 0.1 * DEG  # rad/s/sqrt(Hz) (0.1 deg/s/sqrt(Hz))
    accel_random_walk: float = 0.0  # m/s^3/sqrt(Hz)
    gyro_random_walk: float = 0.0  # rad/s^2/sqrt(Hz)
    accelerometer: TriadScenario = field(default_factory=TriadScenario)
    gyroscope: TriadScenario = field(default_factory=TriadScenario)
    gravity_in_target: tuple[float, float, float] = (0.0, 9.80665, 0.0)


@dataclass(frozen=True)
class TargetScenario:
    """The board. ``checkerboard`` (reference): ``rows x cols`` inner corners ``spacing_m`` apart;
    ``aprilgrid``: ``rows x cols`` Kalibr tags of edge ``spacing_m`` and gap ``tag_spacing``;
    ``charuco``: ``rows x cols`` inner corners of squares ``spacing_m`` with markers of
    ``marker_ratio`` times the square from ``dictionary``."""

    kind: str = "checkerboard"
    rows: int = 4
    cols: int = 5
    spacing_m: float = 0.15
    tag_spacing: float = 0.3
    marker_ratio: float = 0.75
    dictionary: str = "DICT_5X5_100"


@dataclass(frozen=True)
class RenderScenario:
    """Rendered images (``graycal simulate --render``), see ``graycal/sim/render.py``."""

    supersample: int = 3
    noise_std_dn: float = 2.0
    blur_sigma_px: float = 0.0
    exposure_s: float = 0.0
    texture_m_per_px: float = 0.0004
    black_dn: float = 25.0
    white_dn: float = 225.0
    vignetting: float = 0.0
    shot_noise_dn: float = 0.0
    gamma: float = 1.0
    jpeg_quality: int = 0
    corner_squares: bool = True  # an AprilGrid as Kalibr prints it (targets/texture.py)


@dataclass(frozen=True)
class MotionScenario:
    distance_m: float = 0.9
    tracking_gain: float = 0.85
    rotation_amplitude_deg: tuple[float, float, float] = (30.0, 30.0, 90.0)
    rotation_frequency_hz: tuple[float, float, float] = (0.5, 0.43, 0.23)
    rotation_phase_rad: tuple[float, float, float] = (0.0, 1.1, 2.3)
    translation_amplitude_m: tuple[float, float, float] = (0.10, 0.08, 0.12)
    translation_frequency_hz: tuple[float, float, float] = (0.53, 0.61, 0.43)
    translation_phase_rad: tuple[float, float, float] = (0.4, 2.0, 1.3)
    # a second sinusoid per axis, added to the first (amplitude 0: none)
    rotation_amplitude2_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_frequency2_hz: tuple[float, float, float] = (1.0, 1.0, 1.0)
    rotation_phase2_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    translation_amplitude2_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    translation_frequency2_hz: tuple[float, float, float] = (1.0, 1.0, 1.0)
    translation_phase2_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Scenario:
    name: str = "reference"
    duration_s: float = 60.0
    camera_rate_hz: float = 25.0
    camera: CameraScenario = field(default_factory=CameraScenario)
    extrinsics: ExtrinsicsScenario = field(default_factory=ExtrinsicsScenario)
    stereo: StereoScenario = field(default_factory=StereoScenario)
    imu: ImuScenario = field(default_factory=ImuScenario)
    target: TargetScenario = field(default_factory=TargetScenario)
    motion: MotionScenario = field(default_factory=MotionScenario)
    render: RenderScenario = field(default_factory=RenderScenario)

    def replace(self, **changes) -> Scenario:
        return dataclasses.replace(self, **changes)


REFERENCE = Scenario()


def _coerce(value, tp, key: str, source):
    """Convert a YAML value to the annotated type ``tp``, or raise ScenarioError."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _apply(tp(), value, key, source)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ScenarioError(source, f"{key} must be a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, f"{key} must be an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(source, f"{key} must be a string, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(source, f"{key} must be true or false, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        variadic = len(args) == 2 and args[1] is Ellipsis
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not variadic and len(args) == 3:
            value = [value] * 3
        if not isinstance(value, list):
            raise ScenarioError(source, f"{key} must be a list, got {value!r}")
        if not variadic and len(value) != len(args):
            raise ScenarioError(source, f"{key} must have {len(args)} values, got {len(value)}")
        elem = [args[0]] * len(value) if variadic else list(args)
        return tuple(_coerce(v, t, f"{key}[{i}]", source) for i, (v, t) in enumerate(zip(value, elem)))
    if origin in (typing.Union, types.UnionType):  # pragma: no cover - no optional keys yet
        return value
    raise ScenarioError(source, f"{key}: unsupported type {tp}")


def _apply(base, overrides, prefix: str, source):
    if not isinstance(overrides, dict):
        raise ScenarioError(source, f"{prefix or 'scenario'} must be a mapping")
    hints = typing.get_type_hints(type(base))
    names = {f.name for f in dataclasses.fields(base)}
    changes = {}
    for k, v in overrides.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in names:
            raise ScenarioError(source, f"unknown key {key!r} (known here: {', '.join(sorted(names))})")
        tp = hints[k]
        if dataclasses.is_dataclass(tp):
            changes[k] = _apply(getattr(base, k), v, key, source)
        else:
            changes[k] = _coerce(v, tp, key, source)
    return dataclasses.replace(base, **changes)


def scenario_from_dict(d: dict, source="scenario") -> Scenario:
    sc = _apply(REFERENCE, d or {}, "", source)
    _validate(sc, source)
    return sc


def _validate(sc: Scenario, source) -> None:
    checks = [
        (sc.duration_s > 1.0, "duration_s must be above 1 s"),
        (sc.camera_rate_hz > 0, "camera_rate_hz must be positive"),
        (sc.imu.rate_hz >= 2 * sc.camera_rate_hz, "imu.rate_hz must be at least twice camera_rate_hz"),
        (min(sc.camera.resolution) > 0, "camera.resolution must be positive"),
        (sc.camera.line_delay_s >= 0, "camera.line_delay_s must be >= 0"),
        (sc.camera.pixel_noise_std_px >= 0, "camera.pixel_noise_std_px must be >= 0"),
        (sc.imu.accel_noise_density >= 0 and sc.imu.gyro_noise_density >= 0, "noise densities must be >= 0"),
        (
            sc.target.rows >= 2 and sc.target.cols >= 2 and sc.target.spacing_m > 0,
            "target needs rows, cols >= 2 and spacing_m > 0",
        ),
        (sc.motion.distance_m > 0, "motion.distance_m must be positive"),
        (
            sc.target.kind in ("checkerboard", "aprilgrid", "charuco"),
            "target.kind must be checkerboard, aprilgrid or charuco",
        ),
        (
            sc.target.tag_spacing >= 0 and 0 < sc.target.marker_ratio < 1,
            "target.tag_spacing must be >= 0 and target.marker_ratio in (0, 1)",
        ),
        (1 <= sc.render.supersample <= 8, "render.supersample must be 1..8"),
        (
            sc.render.noise_std_dn >= 0 and sc.render.blur_sigma_px >= 0 and sc.render.exposure_s >= 0,
            "render noise, blur and exposure must be >= 0",
        ),
        (sc.render.texture_m_per_px > 0, "render.texture_m_per_px must be positive"),
        (
            0 <= sc.render.black_dn < sc.render.white_dn <= 255,
            "render.black_dn and white_dn must satisfy 0 <= black_dn < white_dn <= 255",
        ),
        (0 <= sc.render.vignetting < 1, "render.vignetting must be in [0, 1)"),
        (sc.render.shot_noise_dn >= 0, "render.shot_noise_dn must be >= 0"),
        (0.1 <= sc.render.gamma <= 10, "render.gamma must be in [0.1, 10]"),
        (0 <= sc.render.jpeg_quality <= 100, "render.jpeg_quality must be 0 (off) .. 100"),
        (min(sc.imu.accelerometer.scale + sc.imu.gyroscope.scale) > 0, "IMU scales must be positive"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ScenarioError(source, msg)
    from graycal.models.camera import camera_model_class

    for cam, key in ((sc.camera, "camera"), (sc.stereo.camera, "stereo.camera")):
        try:
            cls = camera_model_class(cam.camera_model)
        except InputError:
            raise ScenarioError(source, f"{key}.camera_model {cam.camera_model!r} is not a known model") from None
        if len(cam.intrinsics) != len(cls.intrinsic_names) or len(cam.distortion) != len(cls.distortion_names):
            raise ScenarioError(
                source,
                f"{key}: {cam.camera_model} takes intrinsics {list(cls.intrinsic_names)} and distortion {list(cls.distortion_names)}",
            )


def load_scenario(spec: str | Path) -> Scenario:
    """``"reference"`` or the path of a scenario YAML."""
    if str(spec) == "reference":
        return REFERENCE
    path = Path(spec)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ScenarioError(path, "scenario file not found (use 'reference' or a YAML file)") from None
    except OSError as e:
        raise ScenarioError(path, f"cannot read ({e.strerror})") from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ScenarioError(path, f"not valid YAML ({str(e).splitlines()[0]})") from None
    d = d or {}
    if not isinstance(d, dict):
        raise ScenarioError(path, "scenario must be a YAML mapping")
    d.setdefault("name", path.stem)
    return scenario_from_dict(d, path)
