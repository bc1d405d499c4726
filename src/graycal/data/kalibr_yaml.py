"""Kalibr-compatible result files: ``camchain-imucam.yaml`` and ``imu.yaml``.

camchain (one ``camN:`` block per camera): ``camera_model`` (pinhole), ``intrinsics``
``[fu, fv, pu, pv]``, ``distortion_model`` (radtan | equidistant), ``distortion_coeffs``,
``resolution``, ``T_cam_imu`` (our ``T_C_I``), ``timeshift_cam_imu`` (``t_imu = t_cam +
shift``), ``line_delay`` (s per row, the rolling-shutter tool's key), ``cam_overlaps`` (the
indices of the cameras that saw the target at the same moments, as Kalibr writes it),
``rostopic``, and for cameras after the first ``T_cn_cnm1`` (maps camera n-1 points into camera
n). Matrix rows are indented under their key (``IndentedDumper``): OpenCV's ``FileStorage``,
which OpenVINS reads these files with, rejects them at the key's own indent.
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
from graycal.models.params import Calibration, CameraCalibration, ImuCalibration, NoiseParams

_TO_KALIBR = {"pinhole-radial": "radtan", "pinhole-radtan": "radtan", "pinhole-equi": "equidistant"}
_FROM_KALIBR = {("pinhole", "radtan"): "pinhole-radtan", ("pinhole", "equidistant"): "pinhole-equi"}


def model_from_kalibr(camera_model: str | None, distortion_model: str | None) -> str | None:
    """Our registry name for Kalibr's (camera_model, distortion_model), None if unknown."""
    return _FROM_KALIBR.get((camera_model, distortion_model))


def _floats(a) -> list:
    return [float(v) for v in np.asarray(a, dtype=float).reshape(-1)]


def _matrix(T) -> list:
    return [_floats(row) for row in np.asarray(T, dtype=float)]


class IndentedDumper(yaml.SafeDumper):
    """Block sequences indented under their key (``T_cam_imu:`` / ``    - [...]``), as OpenCV's
    ``FileStorage`` requires; PyYAML's default puts them at the key's own indent."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):
        return super().increase_indent(flow, False)


def dump_yaml(data: dict, flow_rows: bool = True) -> str:
    """``data`` as YAML that both PyYAML (Kalibr) and OpenCV's ``FileStorage`` (OpenVINS) load:
    indented block sequences, matrix rows and short vectors in flow style (``flow_rows``; a
    mapping of scalars alone would be one flow line too, so ``imu.yaml`` passes False)."""
    return yaml.dump(data, Dumper=IndentedDumper, sort_keys=False, default_flow_style=None if flow_rows else False)


def _gap_to_nearest(t: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``|t - the nearest of ref|`` for sorted ``ref`` (non-empty)."""
    k = np.searchsorted(ref, t)
    lo, hi = ref[np.clip(k - 1, 0, ref.size - 1)], ref[np.clip(k, 0, ref.size - 1)]
    return np.minimum(np.abs(t - lo), np.abs(t - hi))


def camera_overlaps(streams: dict, min_epochs: int = 10, min_corners: int = 4) -> dict[str, list[int]]:
    """Per camera the indices (in ``streams``' order) of the others that saw at least
    ``min_corners`` target corners at ``min_epochs`` or more common moments (stamps within half
    the faster camera's frame period): Kalibr's ``cam_overlaps``. ``streams``: name ->
    ``CameraStream``."""
    names = list(streams)
    seen, period = {}, {}
    for n, s in streams.items():
        counts = np.asarray(s.corners.counts()) if s.corners is not None else np.zeros(s.n_frames)
        seen[n] = np.asarray(s.t_s, dtype=float)[counts >= min_corners]
        period[n] = float(np.median(np.diff(s.t_s))) if s.n_frames > 1 else np.inf
    out: dict[str, list[int]] = {n: [] for n in names}
    for a in names:
        for j, b in enumerate(names):
            if b == a or seen[a].size == 0 or seen[b].size == 0:
                continue
            tol = 0.5 * min(period[a], period[b])
            if int(np.sum(_gap_to_nearest(seen[a], seen[b]) <= tol)) >= min_epochs:
                out[a].append(j)
    return out


def camchain_dict(
    cameras: dict[str, CameraCalibration],
    topics: dict[str, str] | None = None,
    imu: bool = True,
    overlaps: dict[str, list[int]] | None = None,
) -> dict:
    """The camchain(-imucam) mapping; ``imu=False``: a cameras-only ``camchain.yaml`` (no
    ``T_cam_imu``, time delay or line delay; ``T_C_I`` then relates each camera to the first).
    ``overlaps``: :func:`camera_overlaps`; None writes every other camera (a rig calibrated
    together saw the target together)."""
    out = {}
    prev = None
    names = list(cameras)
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
        block["cam_overlaps"] = [
            int(v) for v in (overlaps[name] if overlaps is not None else [k for k, n in enumerate(names) if n != name])
        ]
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
        "update_rate": round(float(rate_hz), 3),
        "rostopic": rostopic,
    }


def write_camchain(
    path: str | Path,
    cameras: dict[str, CameraCalibration],
    imu: bool = True,
    overlaps: dict[str, list[int]] | None = None,
) -> None:
    Path(path).write_text(dump_yaml(camchain_dict(cameras, imu=imu, overlaps=overlaps)))


def write_imu_yaml(path: str | Path, noise: NoiseParams, rate_hz: float) -> None:
    Path(path).write_text(dump_yaml(imu_dict(noise, rate_hz), flow_rows=False))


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


def read_kalibr_calibration(path: str | Path) -> Calibration:
    """A Kalibr camchain as a starting guess (``--initial``): its cameras, and the noise of an
    ``imu.yaml`` beside it where there is one. A camchain without ``T_cam_imu`` (Kalibr's
    cameras-only ``camchain.yaml``, or ours) gives its intrinsics only: it is marked
    ``mode: cameras only``, as a cameras-only ``calibration.json`` is."""
    path = Path(path)
    cameras = read_camchain(path)
    with_imu = all("T_cam_imu" in b for b in _load(path).values() if isinstance(b, dict))
    noise = NoiseParams()
    imu_file = path.with_name("imu.yaml")
    if imu_file.exists():
        noise = read_imu_yaml(imu_file)[0]
    return Calibration(cameras, ImuCalibration(), noise, diagnostics={} if with_imu else {"mode": "cameras only"})
