"""``graycal calibrate`` end to end: read -> detect (cached) -> initialise -> identify noise
(unless fixed) -> filter -> refinement (unless --no-refine) for every camera-IMU pair ->
``calibration.json``, ``camchain-imucam.yaml``, ``imu.yaml`` (Kalibr's input keys),
``kalibr_imu_chain.yaml`` (the ``imu0:`` block OpenVINS reads, with the IMU intrinsics),
``basalt_calib.json`` (for fisheye ``pinhole-equi`` cameras) and ``report.html``.

The files for VIO systems need the bias random walks, and a 0 would freeze their biases: each
is the one estimated from the refinement's IMU residuals where the recording carries it
(``estimate.random_walk``), else a stated prior (:class:`RandomWalkPrior`,
``--accel-random-walk`` / ``--gyro-random-walk``); ``calibration.json`` says which
(``diagnostics.random_walks``).

Several cameras are calibrated jointly by default (``estimate.joint``: one trajectory, one
refinement, the shared IMU; the rig's ``T_cn_cnm1`` with 1-sigma); with ``joint=False`` each
camera is calibrated against the IMU on its own (its own time delay, extrinsics and lens; the
IMU intrinsics and noise reported are those of the first camera's run). Either way each
camera's diagnostics are kept under ``diagnostics.per_camera``. The outputs are written to a temporary name and moved into
place only when all of them are complete, so a failed run leaves no half-written files.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path

from graycal.data.recording import Recording
from graycal.estimate.batch.residuals import RefineResiduals
from graycal.estimate.filter.calib_filter import FilterResult
from graycal.estimate.pipeline import CalibrateOptions, calibrate_camera
from graycal.estimate.released_target import ReleasedPoints, released_points_of, with_target_points
from graycal.estimate.run_record import run_of
from graycal.estimate.self_check import SelfCheck
from graycal.models.params import Calibration, RandomWalkPrior

ProgressFactory = Callable[[str], Callable | None]


@dataclass(frozen=True)
class RandomWalksUsed:
    """The bias random walks the VIO files get, and per sensor where each comes from (the
    refinement's residuals, or the stated prior and why); ``source`` sums both up."""

    accel_random_walk: float
    accel_source: str
    gyro_random_walk: float
    gyro_source: str
    source: str

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def with_random_walks(cal: Calibration, prior: RandomWalkPrior) -> Calibration:
    """``cal`` with ``prior``'s random walks where its own are 0 (the recording does not carry
    them, or no refinement ran), and ``diagnostics.random_walks`` (:class:`RandomWalksUsed`)
    saying per sensor which value is used and where it comes from."""
    run = run_of(cal)
    n, found = cal.noise, run.random_walk_estimates or {}
    value, source, stated = {}, {}, []
    for sensor in ("accel", "gyro"):
        own = getattr(n, f"{sensor}_random_walk")
        if own > 0:
            value[sensor], source[sensor] = own, "estimated from the refinement's IMU residuals"
            continue
        value[sensor] = getattr(prior, f"{sensor}_random_walk")
        e = found.get(sensor)
        why = "not estimated (no refinement)" if e is None else "the recording does not carry it"
        if e is not None and e.upper_95 is not None and math.isfinite(e.upper_95):
            why += f" (it bounds it below {e.upper_95:.3g}, 95 %)"
        source[sensor] = f"stated prior (--{sensor}-random-walk), {why}"
        stated.append(sensor)
    if len(stated) == 2:
        overall = "stated prior (--accel-random-walk, --gyro-random-walk), " + (
            "not estimated (no refinement)" if not found else "the recording carries neither"
        )
    else:
        overall = "estimated" if not stated else f"accel: {source['accel']}; gyro: {source['gyro']}"
    used = RandomWalksUsed(value["accel"], source["accel"], value["gyro"], source["gyro"], overall)
    noise = replace(n, accel_random_walk=used.accel_random_walk, gyro_random_walk=used.gyro_random_walk)
    return replace(cal, noise=noise, diagnostics=replace(run, random_walks=used))


@dataclass(frozen=True)
class CameraRun:
    camera: str
    calibration: Calibration
    result: FilterResult
    corners: str  # given | cached | detected
    residuals: RefineResiduals | None = None  # the final refinement's (None with --no-refine)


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
    from graycal.data.target_yaml import read_target_yaml
    from graycal.errors import DatasetError
    from graycal.targets.detect import detect_stream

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


def merge(
    runs: list[CameraRun], corners: dict[str, str] | None = None, target_points: ReleasedPoints | None = None
) -> Calibration:
    """One calibration with every camera; IMU and noise from the first camera's run; its run
    record the first camera's (with the released ``target_points`` the corners used, if any),
    with every camera's under ``per_camera`` and their warnings and self-checks combined (each
    line led by its camera) when there are several."""
    first = runs[0].calibration
    cameras = {r.camera: r.calibration.cameras[r.camera] for r in runs}
    camera_std = {r.camera: r.calibration.camera_std[r.camera] for r in runs if r.camera in r.calibration.camera_std}
    run = replace(run_of(first), corners=corners, target_points=target_points)
    if len(runs) > 1:
        per = {r.camera: run_of(r.calibration) for r in runs}
        checks = {cam: d.self_check for cam, d in per.items() if d.self_check is not None}
        run = replace(
            run,
            per_camera=per,
            warnings=tuple(f"{cam}: {w}" for cam, d in per.items() for w in d.warnings),
            self_check=SelfCheck(
                all(c.passed for c in checks.values()),
                tuple(f"{cam}: {reason}" for cam, c in checks.items() for reason in c.reasons),
            ),
        )
    return Calibration(cameras, first.imu, first.noise, camera_std, first.imu_std, first.noise_std, run)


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
    released = None if initial is None else released_points_of(initial)
    if released is not None:
        rec, released = with_target_points(rec, cameras, released)
    if joint and len(cameras) > 1:
        from graycal.estimate.joint import calibrate_rig

        outcomes = calibrate_rig(rec, cameras, options, initial, camera_model, progress)
    else:
        outcomes = []
        for cam in cameras:
            label = ("identifying noise" if options.filter_likelihood else "filtering") + f" ({cam})"
            outcomes.append(calibrate_camera(rec, replace(options, camera=cam), initial, camera_model, progress(label)))
    runs = [CameraRun(o.camera, o.calibration, o.filter, how[o.camera], o.residuals) for o in outcomes]
    return merge(runs, how, released), runs, warnings, rec


def calibrate(
    rec: Recording,
    options: CalibrateOptions = CalibrateOptions(),
    initial: Calibration | None = None,
    camera_model: str | None = None,
    cameras: list[str] | None = None,
    joint: bool = True,
    random_walks: RandomWalkPrior = RandomWalkPrior(),
) -> Calibration:
    """The calibration ``graycal calibrate`` writes into ``calibration.json`` for ``rec`` with
    the same options (``graycal.calibrate``): every camera (or ``cameras``), jointly when there
    are several and ``joint``, corners detected where the recording has images only (not
    cached), the random walks of :func:`with_random_walks`."""
    cams = list(rec.cameras) if cameras is None else list(cameras)
    cal, _, _, _ = run_calibrate(rec, cams, options, initial, camera_model, lambda label: None, None, joint)
    return with_random_walks(cal, random_walks)


def write_outputs(
    out: Path,
    cal: Calibration,
    runs: list[CameraRun],
    rec: Recording,
    truth: Calibration | None = None,
    random_walks: RandomWalkPrior = RandomWalkPrior(),
    show_detections: int = 0,
) -> list[str]:
    """Every output file (module docstring), each written to a temporary name first; returns
    the file names. ``basalt_calib.json`` is left out, with a warning in the diagnostics, where
    a camera's model has no Basalt counterpart. ``show_detections``: up to that many frames per
    camera with images, annotated with their corners, into ``detections/<camera>/``."""
    from graycal.data.calibration_json import write_calibration
    from graycal.data.kalibr_yaml import camera_overlaps, write_camchain, write_imu_yaml
    from graycal.data.vio_exports import basalt_unsupported, write_basalt_calibration, write_openvins_imu_chain
    from graycal.report.html import render_report

    cal = with_random_walks(cal, random_walks)
    rate = rec.imu.rate_hz
    overlaps = camera_overlaps({c: rec.cameras[c] for c in cal.cameras if c in rec.cameras})
    no_basalt = basalt_unsupported(cal.cameras)
    if no_basalt:
        run = run_of(cal)
        cal = replace(cal, diagnostics=replace(run, warnings=run.warnings + (no_basalt,)))
    out.mkdir(parents=True, exist_ok=True)
    writers = {
        "calibration.json": lambda p: write_calibration(p, cal),
        "camchain-imucam.yaml": lambda p: write_camchain(p, cal.cameras, overlaps=overlaps),
        "imu.yaml": lambda p: write_imu_yaml(p, cal.noise, rate),
        "kalibr_imu_chain.yaml": lambda p: write_openvins_imu_chain(p, cal.imu, cal.noise, rate),
        "report.html": lambda p: Path(p).write_text(render_report(cal, runs, rec, truth), encoding="utf-8"),
    }
    if not no_basalt:
        writers["basalt_calib.json"] = lambda p: write_basalt_calibration(p, cal.cameras, cal.imu, cal.noise, rate)
    shown = [c for c in cal.cameras if show_detections > 0 and c in rec.cameras and rec.cameras[c].images is not None]
    if shown:
        from graycal.report.detections import write_annotated

        writers["detections"] = lambda p: [write_annotated(Path(p) / c, rec.cameras[c], show_detections) for c in shown]
    tmps = {}
    try:
        for name, writer in writers.items():
            tmps[name] = out / f".{name}.tmp"
            writer(tmps[name])
        for name, tmp in tmps.items():
            if tmp.is_dir() and (out / name).exists():
                shutil.rmtree(out / name)  # a previous run's annotated frames
            os.replace(tmp, out / name)
    finally:
        for tmp in tmps.values():
            if tmp.is_dir():
                shutil.rmtree(tmp)
            elif tmp.exists():
                tmp.unlink()
    return list(writers)
