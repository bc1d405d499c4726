"""``graycal calibrate-cameras``: intrinsics of every camera and the camera-camera extrinsics
from the target alone (no IMU), written as Kalibr's ``camchain.yaml`` and ``calibration.json``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from graycal.cli.app import app, removed_on_failure
from graycal.console import console, progress_factory
from graycal.data.csv_table import check_output_location
from graycal.errors import DatasetError, InputError, SelfCheckFailed


@app.command("calibrate-cameras")
def calibrate_cameras_command(
    dataset: Path = typer.Argument(
        ...,
        help="A dataset as for 'graycal calibrate' (its IMU is not used), or a folder of still images of one camera.",
    ),
    target: Optional[Path] = typer.Option(
        None, "--target", help="Kalibr target YAML (needed for images; corner files carry their board)."
    ),
    camera_model: Optional[str] = typer.Option(
        None,
        "--camera-model",
        help="pinhole-radtan, pinhole-equi or pinhole-radial for every camera (default: the dataset's, else pinhole-radtan).",
    ),
    fix: Optional[list[str]] = typer.Option(
        None,
        "--fix",
        help="Hold a lens parameter fixed at its start: focal, principal_point or distortion (repeatable; default: the model's).",
    ),
    max_epochs: int = typer.Option(400, "--max-epochs", help="Target poses used, evenly spread over the recording."),
    target_points: str = typer.Option(
        "auto",
        "--target-points",
        help="The target's corners: auto (estimated where the images show the print is not as specified), nominal or released.",
    ),
    sync_tolerance: float = typer.Option(
        1e-3, "--sync-tolerance", help="Frames of two cameras this close [s] were exposed together."
    ),
    jobs: int = typer.Option(0, "--jobs", help="Processes for target detection (0: all cores)."),
    out: Path = typer.Option(
        Path("graycal-cameras"), "--out", help="Output folder for camchain.yaml and calibration.json."
    ),
):
    """Calibrate the cameras from the target alone (Kalibr's kalibr_calibrate_cameras): every
    camera's intrinsics and, for a synchronised rig, each camera's transform to the previous
    one (T_cn_cnm1), all with 1-sigma. The result's calibration.json is a valid --initial for
    'graycal calibrate' (its intrinsics start and constrain the camera-IMU calibration). The
    rolling shutter is not modelled: use stills or slow motion."""
    from graycal.data.calibration_json import write_calibration
    from graycal.data.kalibr_yaml import write_camchain
    from graycal.estimate.cameras_only import CamerasOnlyOptions, calibrate_cameras, check_held
    from graycal.estimate.released_target import RELEASE_MODES, TargetReleaseOptions
    from graycal.models.camera import camera_model_class
    from graycal.workflow import still_images, stills_streams

    if max_epochs < 3:
        raise InputError("--max-epochs", f"must be at least 3, got {max_epochs}")
    if not (0 <= sync_tolerance < 1.0):
        raise InputError("--sync-tolerance", f"must be between 0 and 1 s, got {sync_tolerance}")
    if jobs < 0:
        raise InputError("--jobs", f"must be >= 0, got {jobs}")
    if fix:
        check_held(tuple(fix))
    if target_points not in RELEASE_MODES:
        raise InputError("--target-points", f"must be one of {', '.join(RELEASE_MODES)}, got {target_points!r}")
    if camera_model is not None:
        camera_model_class(camera_model)
    check_output_location(out)
    if not dataset.exists():
        raise DatasetError(dataset, "dataset not found")
    opts = CamerasOnlyOptions(
        max_epochs=max_epochs,
        sync_tolerance_s=sync_tolerance,
        fixed=tuple(fix) if fix else None,
        target=TargetReleaseOptions(mode=target_points),
    )
    with removed_on_failure(out):
        with progress_factory() as progress:
            if dataset.is_dir() and still_images(dataset):
                if target is None:
                    raise DatasetError(
                        dataset, "images need a target to detect: pass --target FILE (Kalibr target YAML)"
                    )
                streams, board = stills_streams(dataset, target, jobs, progress)
            else:
                streams, board = _dataset_streams(dataset, target, jobs, progress, out)
            models = {c: camera_model or s.camera_model or "pinhole-radtan" for c, s in streams.items()}
            res = calibrate_cameras(streams, models, opts, corners_per_tag=getattr(board, "corners_per_tag", 0))
        out.mkdir(parents=True, exist_ok=True)
        for name, writer in (
            ("camchain.yaml", lambda p: write_camchain(p, res.calibration.cameras, imu=False)),
            ("calibration.json", lambda p: write_calibration(p, res.calibration)),
        ):
            tmp = out / f".{name}.tmp"
            writer(tmp)
            os.replace(tmp, out / name)
    _print(res)
    d = res.diagnostics
    for w in d.warnings or ():
        console.print(f"[yellow]warning:[/yellow] {w}")
    console.print(f"wrote camchain.yaml, calibration.json to {out}")
    if d.self_check is not None and not d.self_check.passed:
        raise SelfCheckFailed(list(d.self_check.reasons))


def _dataset_streams(dataset: Path, target: Path | None, jobs: int, progress, out: Path) -> tuple[dict, object]:
    """The cameras' streams with their corners, and the recording's target (None if unknown)."""
    from graycal.data.readers import read_dataset
    from graycal.workflow import detect_all

    rec = read_dataset(dataset, target, require_imu=False)
    cams = list(rec.cameras)
    rec, _, warnings = detect_all(rec, cams, jobs, progress, out / "corners")
    for w in warnings:
        console.print(f"[yellow]warning:[/yellow] {w}")
    return {c: rec.cameras[c] for c in cams}, rec.target


def _print(res) -> None:
    cal = res.calibration
    for cam, c in cal.cameras.items():
        s = cal.camera_std[cam]
        pc = res.per_camera[cam]
        intr = ", ".join(
            f"{v:.3f}" + ("" if np.isnan(e) else f" ± {e:.3f}") for v, e in zip(c.intrinsics, s.intrinsics)
        )
        console.print(
            f"{cam} ({c.camera_model}, {pc.frames} frames, {pc.corners} corners, "
            f"rms {pc.reprojection_rms_px:.3f} px): intrinsics {intr}"
        )
    for link in res.links:
        console.print(
            f"{link.previous} -> {link.camera}: baseline {1e3 * link.baseline_m:.2f} ± {1e3 * link.baseline_std_m:.2f} mm, "
            f"rotation 1σ {np.degrees(link.rotation_std_rad).max():.4f} deg"
        )
    if res.diagnostics.target_points is not None:
        console.print(res.diagnostics.target_points.note())
