"""``graycal calibrate`` end to end: read -> detect (cached) -> initialise -> identify noise
(unless fixed) -> filter -> refinement (unless --no-refine) for every camera-IMU pair ->
``calibration.json``, ``camchain-imucam.yaml``,
``imu.yaml`` and ``report.html``.

Several cameras are calibrated jointly by default (``estimate.joint``: one trajectory, one
refinement, the shared IMU; the rig's ``T_cn_cnm1`` with 1-sigma); with ``joint=False`` each
camera is calibrated against the IMU on its own (its own time delay, extrinsics and lens; the
IMU intrinsics and noise reported are those of the first camera's run). Either way each
camera's diagnostics are kept under ``diagnostics.per_camera``. The outputs are written to a temporary name and moved into
place only when all of them are complete, so a failed run leaves no half-written files.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from graycal.data.recording import Recording
from graycal.estimate.filter.calib_filter import FilterResult
from graycal.estimate.pipeline import CalibrateOptions, calibrate
from graycal.models.params import Calibration

ProgressFactory = Callable[[str], Callable | None]


@dataclass(frozen=True)
class CameraRun:
    camera: str
    calibration: Calibration
    result: FilterResult
    corners: str  # given | cached | detected


def detect_all(
    rec: Recording, cameras: list[str], jobs: int, progress: ProgressFactory, cache_root: Path | None
) -> tuple[Recording, dict, list[str]]:
    """Corners for every camera (detected in images when needed, cached)."""
    from graycal.targets.corner_cache import ensure_corners

    how, warnings = {}, []
    for cam in cameras:
        stream = rec.cameras[cam]
        cache_dir = None if stream.folder else (cache_root / cam if cache_root is not None else None)
        needs = stream.corners is None
        rec, how[cam], w = ensure_corners(
            rec, cam, rec.target, jobs, progress(f"detecting the target in {cam}") if needs else None, cache_dir
        )
        warnings += w
    return rec, how, warnings


STILL_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


def still_images(folder: Path) -> list[Path]:
    """The image files directly inside ``folder`` (a set of stills of one camera), sorted."""
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and p.suffix.lower() in STILL_SUFFIXES)


def stills_streams(folder: Path, target_file: Path, jobs: int, progress: ProgressFactory) -> tuple[dict, object]:
    """``{"cam0": stream}`` from a folder of stills, the target of ``target_file`` detected in
    each (stamped 1 s apart, so no two count as simultaneous), and that target."""
    import numpy as np

    from graycal.data.images import ImageFiles
    from graycal.data.recording import CameraStream
    from graycal.errors import DatasetError
    from graycal.targets.detect import detect_stream
    from graycal.targets.target import read_target_yaml

    target = read_target_yaml(target_file)
    paths = still_images(folder)
    source = ImageFiles([str(p) for p in paths])
    res = source.first_resolution()
    if res is None:
        raise DatasetError(folder, "none of the images can be read")
    corners = detect_stream(target, source, jobs, progress(f"detecting the target in {len(paths)} images"))
    if int(corners.counts().sum()) == 0:
        raise DatasetError(folder, f"the {target.kind} target was not found in any of {len(paths)} images")
    stream = CameraStream("cam0", np.arange(len(paths), dtype=float), source, corners, res, None, str(folder))
    return {"cam0": stream}, target


def merge(runs: list[CameraRun]) -> Calibration:
    """One calibration with every camera; IMU and noise from the first camera's run."""
    first = runs[0].calibration
    cameras = {r.camera: r.calibration.cameras[r.camera] for r in runs}
    camera_std = {r.camera: r.calibration.camera_std[r.camera] for r in runs if r.camera in r.calibration.camera_std}
    diag = dict(first.diagnostics)
    if len(runs) > 1:
        diag["per_camera"] = {r.camera: r.calibration.diagnostics for r in runs}
        diag["warnings"] = [f"{r.camera}: {w}" for r in runs for w in r.calibration.diagnostics.get("warnings", [])]
        checks = {r.camera: r.calibration.diagnostics.get("self_check", {"passed": True, "reasons": []}) for r in runs}
        diag["self_check"] = {
            "passed": all(c["passed"] for c in checks.values()),
            "reasons": [f"{cam}: {reason}" for cam, c in checks.items() for reason in c["reasons"]],
        }
    return Calibration(cameras, first.imu, first.noise, camera_std, first.imu_std, first.noise_std, diag)


def run_calibrate(
    rec: Recording,
    cameras: list[str],
    options: CalibrateOptions,
    initial: Calibration | None,
    camera_model: str | None,
    progress: ProgressFactory,
    cache_root: Path | None = None,
    joint: bool = True,
) -> tuple[Calibration, list[CameraRun], list[str], Recording]:
    """Calibrate the cameras (jointly when there are several and ``joint``); also returns the
    recording with its corners (for the report)."""
    for cam in cameras:
        rec.camera(cam)
    rec, how, warnings = detect_all(rec, cameras, options.jobs, progress, cache_root)
    runs = []
    if joint and len(cameras) > 1:
        from graycal.estimate.joint import calibrate_rig

        for cam, cal, result in calibrate_rig(rec, cameras, options, initial, camera_model, progress):
            runs.append(CameraRun(cam, cal, result, how[cam]))
    else:
        for cam in cameras:
            label = ("identifying noise" if options.identify_noise else "filtering") + f" ({cam})"
            cal, result = calibrate(rec, replace(options, camera=cam), initial, camera_model, progress(label))
            runs.append(CameraRun(cam, cal, result, how[cam]))
    merged = merge(runs)
    merged.diagnostics["corners"] = how
    return merged, runs, warnings, rec


def write_outputs(
    out: Path, cal: Calibration, runs: list[CameraRun], rec: Recording, truth: Calibration | None = None
) -> list[str]:
    """All four files, each written to a temporary name first; returns the file names."""
    from graycal.data.calibration_json import write_calibration
    from graycal.data.kalibr_yaml import write_camchain, write_imu_yaml
    from graycal.report.html import render_report

    out.mkdir(parents=True, exist_ok=True)
    writers = {
        "calibration.json": lambda p: write_calibration(p, cal),
        "camchain-imucam.yaml": lambda p: write_camchain(p, cal.cameras),
        "imu.yaml": lambda p: write_imu_yaml(p, cal.noise, rec.imu.rate_hz),
        "report.html": lambda p: Path(p).write_text(render_report(cal, runs, rec, truth), encoding="utf-8"),
    }
    tmps = {}
    try:
        for name, writer in writers.items():
            tmps[name] = out / f".{name}.tmp"
            writer(tmps[name])
        for name, tmp in tmps.items():
            os.replace(tmp, out / name)
    finally:
        for tmp in tmps.values():
            if tmp.exists():
                tmp.unlink()
    return list(writers)
