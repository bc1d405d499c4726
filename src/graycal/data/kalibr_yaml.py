"""Kalibr-compatible result files: ``camchain-imucam.yaml`` and ``imu.yaml``.

camchain (one ``camN:`` block per camera): ``camera_model`` (pinhole), ``intrinsics``
``[fu, fv, pu, pv]``, ``distortion_model`` (radtan | equidistant), ``distortion_coeffs``,
``resolution``, ``T_cam_imu`` (our ``T_C_I``), ``timeshift_cam_imu`` (``t_imu = t_cam +
shift``), ``line_delay`` (s per row, the rolling-shutter tool's key), ``rostopic``, and for
cameras after the first ``T_cn_cnm1`` (maps camera n-1 points into camera n).
``pinhole-radial`` is written as pinhole/radtan with ``fu = fv = f`` and zero tangential terms.

imu.yaml (Kalibr's input keys, also read by OpenVINS/VINS-style tools):
``accelerometer_noise_density``, ``accelerometer_random_walk``, ``gyroscope_noise_density``,
``gyroscope_random_walk``, ``update_rate``, ``rostopic``. Every number is written as a float
(Kalibr rejects ``460`` where it expects ``460.0``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from graycal.errors import InputError
from graycal.models.params import CameraCalibration, NoiseParams

_TO_KALIBR = {"pinhole-radial": "radtan", "pinhole-radtan": "radtan", "pinhole-equi": "equidistant"}
_FROM_KALIBR = {("pinhole", "radtan"): "pinhole-radtan", ("pinhole", "equidistant"): "pinhole-equi"}


def model_from_kalibr(camera_model: str | None, distortion_model: str | None) -> str | None:
    """Our registry name for Kalibr's (camera_model, distortion_model), None if unknown."""
    return _FROM_KALIBR.get((camera_model, distortion_model))


def _floats(a) -> list:
    return [float(v) for v in np.asarray(a, dtype=float).reshape(-1)]


def _matrix(T) -> list:
    return [_floats(row) for row in np.asarray(T, dtype=float)]


def camchain_dict(
    cameras: dict[str, CameraCalibration], topics: dict[str, str] | None = None, imu: bool = True
) -> dict:
    """The camchain(-imucam) mapping; ``imu=False``: a cameras-only ``camchain.yaml`` (no
    ``T_cam_imu``, time delay or line delay; ``T_C_I`` then relates each camera to the first)."""
    out = {}
    prev = None
    for name, c in cameras.items():
        if c.camera_model == "pinhole-radial":
            f, cx, cy = c.intrinsics
            intr, dist = [f, f, cx, cy], [c.distortion[0], c.distortion[1], 0.0, 0.0]
        else:
            intr, dist = c.intrinsics, c.distortion
        block = {
            "camera_model": "pinhole",
            "intrinsics": _floats(intr),
            "distortion_model": _TO_KALIBR[c.camera_model],
            "distortion_coeffs": _floats(dist),
            "resolution": [int(c.resolution[0]), int(c.resolution[1])],
            "rostopic": (topics or {}).get(name, f"/{name}/image_raw"),
        }
        if imu:
            block["T_cam_imu"] = _matrix(c.T_C_I)
            block["timeshift_cam_imu"] = float(c.timeshift_cam_imu_s)
            block["line_delay"] = float(c.line_delay_s)
        if prev is not None:
            block["T_cn_cnm1"] = _matrix(c.T_C_I @ np.linalg.inv(prev.T_C_I))
        out[name] = block
        prev = c
    return out


def imu_dict(noise: NoiseParams, rate_hz: float, rostopic: str = "/imu0") -> dict:
    return {
        "accelerometer_noise_density": float(noise.accel_noise_density),
        "accelerometer_random_walk": float(noise.accel_random_walk),
        "gyroscope_noise_density": float(noise.gyro_noise_density),
        "gyroscope_random_walk": float(noise.gyro_random_walk),
        "update_rate": float(rate_hz),
        "rostopic": rostopic,
    }


def write_camchain(path: str | Path, cameras: dict[str, CameraCalibration], imu: bool = True) -> None:
    Path(path).write_text(yaml.safe_dump(camchain_dict(cameras, imu=imu), sort_keys=False, default_flow_style=None))


def write_imu_yaml(path: str | Path, noise: NoiseParams, rate_hz: float) -> None:
    Path(path).write_text(yaml.safe_dump(imu_dict(noise, rate_hz), sort_keys=False))


def _load(path: Path) -> dict:
    try:
        d = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except yaml.YAMLError as e:
        raise InputError(path, f"not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise InputError(path, "must be a YAML mapping")
    return d


def read_camchain(path: str | Path) -> dict[str, CameraCalibration]:
    """Cameras of a Kalibr camchain(-imucam) file (pinhole radtan -> pinhole-radtan,
    pinhole equidistant -> pinhole-equi); ``T_cam_imu`` defaults to the identity."""
    d = _load(Path(path))
    cams = {}
    for name, b in d.items():
        if not isinstance(b, dict):
            raise InputError(path, f"{name} must be a mapping")
        missing = [
            k
            for k in ("camera_model", "intrinsics", "distortion_model", "distortion_coeffs", "resolution")
            if k not in b
        ]
        if missing:
            raise InputError(path, f"{name} is missing {', '.join(missing)}")
        model = model_from_kalibr(b["camera_model"], b["distortion_model"])
        if model is None:
            raise InputError(
                path,
                f"{name}: {b['camera_model']}/{b['distortion_model']} is not supported (pinhole with radtan or equidistant)",
            )
        try:
            cams[name] = CameraCalibration(
                camera_model=model,
                resolution=tuple(int(v) for v in b["resolution"]),
                intrinsics=np.array(b["intrinsics"], dtype=float),
                distortion=np.array(b["distortion_coeffs"], dtype=float),
                T_C_I=np.array(b.get("T_cam_imu", np.eye(4)), dtype=float),
                timeshift_cam_imu_s=float(b.get("timeshift_cam_imu", 0.0)),
                line_delay_s=float(b.get("line_delay", 0.0)),
            )
        except (TypeError, ValueError, InputError) as e:
            raise InputError(path, f"{name}: {getattr(e, 'problem', e)}") from None
    return cams


def read_imu_yaml(path: str | Path) -> tuple[NoiseParams, float]:
    d = _load(Path(path))
    d = d.get("imu0", d) if isinstance(d.get("imu0"), dict) else d
    try:
        noise = NoiseParams(
            accel_noise_density=float(d["accelerometer_noise_density"]),
            gyro_noise_density=float(d["gyroscope_noise_density"]),
            accel_random_walk=float(d.get("accelerometer_random_walk", 0.0)),
            gyro_random_walk=float(d.get("gyroscope_random_walk", 0.0)),
        )
    except KeyError as e:
        raise InputError(path, f"missing key {e.args[0]}") from None
    except (TypeError, ValueError):
        raise InputError(path, "noise densities must be numbers") from None
    return noise, float(d.get("update_rate", float("nan")))
