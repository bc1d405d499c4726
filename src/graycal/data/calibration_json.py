"""``calibration.json`` (``"format": "graycal.calibration/1"``, docs/conventions.md): writer and reader.

The same schema serves results, the simulator's ``truth.json`` and ``--initial`` guesses. The
reader is strict about types and lenient about absence: a missing IMU entry takes its neutral
default (scale 1, misalignment 0, bias 0), a missing ``line_delay_s`` or timeshift 0, a
missing ``T_cam_imu`` the identity. A 1-sigma of ``null`` marks a parameter held fixed.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from graycal.errors import InputError
from graycal.models.camera import camera_model_class
from graycal.models.imu import TriadIntrinsics
from graycal.models.params import (
    STANDARD_GRAVITY_M_S2,
    Calibration,
    CameraCalibration,
    CameraStd,
    ImuCalibration,
    ImuStd,
    NoiseParams,
    TriadStd,
)

FORMAT = "graycal.calibration/1"

# NoiseParams field <-> JSON key (Kalibr's spelling in files, DESIGN's in code).
NOISE_KEYS = {
    "accel_noise_density": "accelerometer_noise_density",
    "gyro_noise_density": "gyroscope_noise_density",
    "accel_random_walk": "accelerometer_random_walk",
    "gyro_random_walk": "gyroscope_random_walk",
    "pixel_noise_std_px": "pixel_noise_std_px",
}


def _plain(x):
    """numpy -> JSON values; non-finite floats become null; a typed diagnostics record (one with
    ``to_json``, e.g. ``estimate.diagnostics.FilterEstimate``) as its JSON."""
    if x is None:
        return None
    if hasattr(x, "to_json"):
        return _plain(x.to_json())
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    return x


def _triad_dict(t: TriadIntrinsics | TriadStd) -> dict:
    return {"scale": t.scale, "misalignment": t.misalignment, "bias": t.bias}


def calibration_to_dict(cal: Calibration) -> dict:
    cams = {}
    for name, c in cal.cameras.items():
        entry = {
            "camera_model": c.camera_model,
            "resolution": list(c.resolution),
            "intrinsics": c.intrinsics,
            "distortion": c.distortion,
            "line_delay_s": c.line_delay_s,
            "T_cam_imu": c.T_C_I,
            "timeshift_cam_imu_s": c.timeshift_cam_imu_s,
        }
        s = cal.camera_std.get(name)
        if s is not None:
            entry["std"] = {
                "intrinsics": s.intrinsics,
                "distortion": s.distortion,
                "line_delay_s": s.line_delay_s,
                "rotation_rad": s.rotation_rad,
                "translation_m": s.translation_m,
                "timeshift_cam_imu_s": s.timeshift_cam_imu_s,
            }
            if s.T_cn_cnm1_rotation_rad is not None:
                entry["std"]["T_cn_cnm1"] = {
                    "rotation_rad": s.T_cn_cnm1_rotation_rad,
                    "translation_m": s.T_cn_cnm1_translation_m,
                }
        cams[name] = entry
    imu = {
        "accelerometer": _triad_dict(cal.imu.accelerometer),
        "gyroscope": _triad_dict(cal.imu.gyroscope),
        "gravity_in_target": cal.imu.gravity_in_target,
    }
    if cal.noise is not None:
        imu["noise"] = {key: getattr(cal.noise, f) for f, key in NOISE_KEYS.items()}
    if cal.imu_std is not None or cal.noise_std:
        std = cal.imu_std or ImuStd()
        imu["std"] = {
            "accelerometer": _triad_dict(std.accelerometer),
            "gyroscope": _triad_dict(std.gyroscope),
            "gravity_in_target": std.gravity_in_target,
            "noise": {NOISE_KEYS[f]: v for f, v in cal.noise_std.items()},
        }
    return _plain({"format": FORMAT, "cameras": cams, "imu": imu, "diagnostics": cal.diagnostics})


def write_calibration(path: str | Path, cal: Calibration) -> None:
    text = json.dumps(calibration_to_dict(cal), indent=2, allow_nan=False)
    Path(path).write_text(text + "\n")


# ------------------------------------------------------------------------------ reading
def _get(d: dict, key: str, where: str, source, shape=None, default=None, required=False, nullable=False):
    """A number or array from ``d[key]``; ``nullable`` lets list entries be null (-> NaN,
    a parameter held fixed in a 1-sigma block)."""
    if key not in d or d[key] is None:
        if required:
            raise InputError(source, f"{where}.{key} is missing")
        return default
    value = d[key]
    if nullable and isinstance(value, list):
        value = [float("nan") if v is None else v for v in value]
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(source, f"{where}.{key} must be numbers, got {d[key]!r}") from None
    if shape is not None:
        if shape == "vec3" and arr.size == 1:
            arr = np.repeat(arr.reshape(-1), 3)
        elif arr.size != int(np.prod(shape if shape != "vec3" else (3,))):
            raise InputError(source, f"{where}.{key} must have shape {shape}, got {list(arr.shape)}")
        arr = arr.reshape((3,) if shape == "vec3" else shape)
    if not np.all(np.isfinite(arr) | (nullable & np.isnan(arr))):
        raise InputError(source, f"{where}.{key} contains NaN or infinity")
    return float(arr) if arr.ndim == 0 else arr


def _mapping(d, key: str, where: str, source) -> dict:
    v = d.get(key, {}) if isinstance(d, dict) else None
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise InputError(source, f"{where}{key} must be a mapping")
    return v


def _triad(d: dict, where: str, source) -> TriadIntrinsics:
    scale = _get(d, "scale", where, source, "vec3", np.ones(3))
    if not np.all(np.asarray(scale) > 0):
        raise InputError(source, f"{where}.scale must be positive on every axis, got {list(np.asarray(scale))}")
    return TriadIntrinsics(
        scale=scale,
        misalignment=_get(d, "misalignment", where, source, "vec3", np.zeros(3)),
        bias=_get(d, "bias", where, source, "vec3", np.zeros(3)),
    )


def _triad_std(d: dict, where: str, source) -> TriadStd:
    return TriadStd(*(_get(d, k, where, source, "vec3", nullable=True) for k in ("scale", "misalignment", "bias")))


def calibration_from_dict(d: dict, source: str | Path = "calibration.json") -> Calibration:
    if not isinstance(d, dict):
        raise InputError(source, "calibration must be a JSON object")
    fmt = d.get("format", FORMAT)
    if fmt != FORMAT:
        raise InputError(source, f"unsupported format {fmt!r} (expected {FORMAT!r})")
    cams_d = _mapping(d, "cameras", "", source)
    if not cams_d:
        raise InputError(source, "no cameras in calibration")
    cameras, stds = {}, {}
    for name, c in cams_d.items():
        w = f"cameras.{name}"
        if not isinstance(c, dict):
            raise InputError(source, f"{w} must be a mapping")
        model = c.get("camera_model")
        if not isinstance(model, str):
            raise InputError(source, f"{w}.camera_model is missing")
        try:
            cls = camera_model_class(model)
        except InputError as e:
            raise InputError(source, f"{w}: {e.problem}") from None
        res = _get(c, "resolution", w, source, (2,), required=True)
        T = _get(c, "T_cam_imu", w, source, (4, 4), np.eye(4))
        R = np.asarray(T, dtype=float)[:3, :3]
        if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-3 or np.linalg.det(R) < 0:
            raise InputError(
                source, f"{w}.T_cam_imu: its upper-left 3x3 block is not a rotation (R^T R != I or det < 0)"
            )
        if not np.allclose(np.asarray(T, dtype=float)[3], [0, 0, 0, 1]):
            raise InputError(source, f"{w}.T_cam_imu: its last row must be [0, 0, 0, 1]")
        if not all(float(v).is_integer() and v > 0 for v in res):
            raise InputError(source, f"{w}.resolution must be two positive whole numbers of pixels, got {list(res)}")
        intrinsics = _get(c, "intrinsics", w, source, (len(cls.intrinsic_names),), required=True)
        for n, v in zip(cls.intrinsic_names, intrinsics):
            if n.startswith("f") and not v > 0:
                raise InputError(source, f"{w}.intrinsics: the focal length {n} must be positive, got {v:g} px")
        cameras[name] = CameraCalibration(
            camera_model=model,
            resolution=(int(res[0]), int(res[1])),
            intrinsics=intrinsics,
            distortion=_get(
                c, "distortion", w, source, (len(cls.distortion_names),), np.zeros(len(cls.distortion_names))
            ),
            T_C_I=T,
            timeshift_cam_imu_s=_get(c, "timeshift_cam_imu_s", w, source, None, 0.0),
            line_delay_s=_get(c, "line_delay_s", w, source, None, 0.0),
        )
        s = _mapping(c, "std", w + ".", source)
        if s:
            ws = w + ".std"
            stds[name] = CameraStd(
                intrinsics=_get(s, "intrinsics", ws, source, (len(cls.intrinsic_names),), nullable=True),
                distortion=_get(s, "distortion", ws, source, (len(cls.distortion_names),), nullable=True),
                line_delay_s=_get(s, "line_delay_s", ws, source),
                rotation_rad=_get(s, "rotation_rad", ws, source, (3,), nullable=True),
                translation_m=_get(s, "translation_m", ws, source, (3,), nullable=True),
                timeshift_cam_imu_s=_get(s, "timeshift_cam_imu_s", ws, source),
            )
            link = _mapping(s, "T_cn_cnm1", ws + ".", source)
            if link:
                stds[name] = replace(
                    stds[name],
                    T_cn_cnm1_rotation_rad=_get(link, "rotation_rad", ws + ".T_cn_cnm1", source, (3,), required=True),
                    T_cn_cnm1_translation_m=_get(link, "translation_m", ws + ".T_cn_cnm1", source, (3,), required=True),
                )
    imu_d = _mapping(d, "imu", "", source)
    imu = ImuCalibration(
        accelerometer=_triad(_mapping(imu_d, "accelerometer", "imu.", source), "imu.accelerometer", source),
        gyroscope=_triad(_mapping(imu_d, "gyroscope", "imu.", source), "imu.gyroscope", source),
        gravity_in_target=_get(
            imu_d, "gravity_in_target", "imu", source, (3,), np.array([0.0, 0.0, STANDARD_GRAVITY_M_S2])
        ),
    )
    noise = None
    noise_d = _mapping(imu_d, "noise", "imu.", source)
    if noise_d:
        defaults = NoiseParams()
        noise = NoiseParams(
            **{f: _get(noise_d, key, "imu.noise", source, None, getattr(defaults, f)) for f, key in NOISE_KEYS.items()}
        )
    imu_std, noise_std = None, {}
    std_d = _mapping(imu_d, "std", "imu.", source)
    if std_d:
        imu_std = ImuStd(
            accelerometer=_triad_std(
                _mapping(std_d, "accelerometer", "imu.std.", source), "imu.std.accelerometer", source
            ),
            gyroscope=_triad_std(_mapping(std_d, "gyroscope", "imu.std.", source), "imu.std.gyroscope", source),
            gravity_in_target=_get(std_d, "gravity_in_target", "imu.std", source, (3,), nullable=True),
        )
        ns = _mapping(std_d, "noise", "imu.std.", source)
        noise_std = {
            f: _get(ns, key, "imu.std.noise", source) for f, key in NOISE_KEYS.items() if ns.get(key) is not None
        }
    diagnostics = d.get("diagnostics", {}) or {}
    if not isinstance(diagnostics, dict):
        raise InputError(source, "diagnostics must be a mapping")
    return Calibration(cameras, imu, noise, stds, imu_std, noise_std, diagnostics)


def read_calibration(path: str | Path) -> Calibration:
    """A ``calibration.json``, or a Kalibr camchain (``.yaml`` / ``.yml``: ours or Kalibr's,
    ``kalibr_yaml.read_kalibr_calibration``)."""
    path = Path(path)
    if path.suffix.lower() in (".yaml", ".yml"):
        from graycal.data.kalibr_yaml import read_kalibr_calibration

        return read_kalibr_calibration(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except OSError as e:
        raise InputError(path, f"cannot read ({e.strerror})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON (line {e.lineno}: {e.msg})") from None
    return calibration_from_dict(d, path)
