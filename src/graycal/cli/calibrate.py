"""``graycal calibrate``: options checked before any work, then read, calibrate, write."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from graycal.cli.app import app, removed_on_failure
from graycal.console import console, progress_factory
from graycal.data.csv_table import check_output_location
from graycal.errors import InputError, SelfCheckFailed
from graycal.models.params import NoiseParams, RandomWalkPrior

PRIOR_HELP = (
    "The starting guess's 1-sigma is wide enough for datasheet or CAD values: rotation 5 deg, "
    "translation 40 mm, time delay 20 ms, focal length 5 %, principal point 10 px, distortion 0.05, "
    "line delay 40 us, IMU scales 0.1, misalignments 0.05, gyro bias 0.15 rad/s, accel bias 0.3 m/s^2, "
    "gravity direction 5 deg."
)


@app.command(
    help="Calibrate the cameras and the IMU of a recording, jointly when it has several (detection, initialisation, filter, noise identification, refinement) and write calibration.json, camchain-imucam.yaml, imu.yaml and report.html. "
    + PRIOR_HELP
)
def calibrate(
    dataset: Path = typer.Argument(
        ...,
        help="ASL/EuRoC folder (mav0/imu0, mav0/camN with images and/or corners.csv), Kalibr's bag-creator folder (imu0.csv, camN/<ns>.png), per-frame corner files (imu0.csv, camN/<ts>.csv), a ROS1 .bag or ROS2 bag folder, or a video file (its own IMU track - GoPro, Insta360, DJI, Sony, ... - or --imu).",
    ),
    initial: Optional[Path] = typer.Option(
        None,
        "--initial",
        help="Starting guess: a calibration.json (missing IMU entries: scale 1, misalignment 0, bias 0) or a Kalibr camchain .yaml (with the imu.yaml beside it, if any; a camchain without T_cam_imu gives the intrinsics only); checked against the data. Without it graycal initialises from the data alone.",
    ),
    camera: str = typer.Option(
        "all", "--camera", help="Camera to calibrate against the IMU (cam0, cam1, ...), or 'all'."
    ),
    separate: bool = typer.Option(
        False,
        "--separate",
        help="With several cameras: calibrate each camera against the IMU on its own instead of jointly (one trajectory, one refinement, the rig's T_cn_cnm1 with 1-sigma).",
    ),
    camera_model: Optional[str] = typer.Option(
        None,
        "--camera-model",
        help="pinhole-radial, pinhole-radtan or pinhole-equi (default: sensor.yaml's, else pinhole-radtan).",
    ),
    target: Optional[Path] = typer.Option(
        None,
        "--target",
        help="Kalibr target YAML (aprilgrid, checkerboard) or graycal's charuco YAML (default: target.yaml in the dataset).",
    ),
    fix: Optional[list[str]] = typer.Option(
        None,
        "--fix",
        help="Hold a parameter block fixed (repeatable; replaces the model's default, which for pinhole-radial is principal_point; --fix none estimates every block). --fix line_delay_s for a global-shutter camera.",
    ),
    noise: str = typer.Option(
        "identify",
        "--noise",
        help="'identify': gyro, accelerometer and corner noise re-estimated from the batch refinement's own residuals (variance components, docs/method.md), the filter run at the starting densities below (with --no-refine: the filter-likelihood identification); 'identify-filter': first the filter-likelihood identification (slower), then variance components, both reported; 'filter-likelihood': the filter-likelihood identification alone (the reference experiments' method), the refinement keeps its densities; 'fixed': the given densities as they are.",
    ),
    accel_noise_density: float = typer.Option(
        NoiseParams.accel_noise_density,
        "--accel-noise-density",
        help="Accelerometer noise density [m/s^2/sqrt(Hz)]: the value with --noise fixed, the starting point with identify.",
    ),
    gyro_noise_density: float = typer.Option(
        NoiseParams.gyro_noise_density,
        "--gyro-noise-density",
        help="Gyro noise density [rad/s/sqrt(Hz)]: the value with --noise fixed, the starting point with identify.",
    ),
    jobs: int = typer.Option(0, "--jobs", help="Processes for detection and noise identification (0: all cores)."),
    identify_motion: bool = typer.Option(
        False,
        "--identify-motion/--fixed-motion",
        help="Also identify how smooth the motion is (the motion prior's densities) with the noise (experimental).",
    ),
    motion_density: Optional[float] = typer.Option(
        None,
        "--motion-density",
        help="Motion prior: density of the snap [m/s^4/sqrt(Hz)] and of the angular jerk's rate [rad/s^4/sqrt(Hz)], both set to this. Default: measured on the recording's IMU samples with their noise taken out, at least 100 (docs/method.md, 'Motion-model densities'). Too small lags (biases the time delay), too large lets the state follow the accelerometer noise.",
    ),
    pixel_noise: float = typer.Option(
        NoiseParams.pixel_noise_std_px,
        "--pixel-noise",
        help="Corner noise, 1-sigma per coordinate [px] (the start with --identify-pixel-noise).",
    ),
    identify_pixel_noise: bool = typer.Option(
        True,
        "--identify-pixel-noise/--fixed-pixel-noise",
        help="Re-estimate the corners' noise in the refinement (variance components; real detections are usually better than 1 px, and the 1-sigma follow the corners' true noise), also with --noise fixed; with --noise identify-filter also in the filter-likelihood search. --fixed-pixel-noise holds it at --pixel-noise.",
    ),
    show_detections: int = typer.Option(
        0,
        "--show-detections",
        help="Write up to this many frames per camera, spread over the recording, with their detected corners drawn, into OUT/detections/<camera>/ (the report always shows a contact sheet of 12).",
    ),
    from_s: Optional[float] = typer.Option(
        None,
        "--from",
        help="Use the recording from this many seconds after its first IMU sample (Kalibr's --bag-from-to).",
    ),
    to_s: Optional[float] = typer.Option(None, "--to", help="... up to this many seconds after it."),
    accel_random_walk: float = typer.Option(
        RandomWalkPrior.accel_random_walk,
        "--accel-random-walk",
        help="Accelerometer bias random walk [m/s^3/sqrt(Hz)] written into the files for VIO systems (imu.yaml, kalibr_imu_chain.yaml, basalt_calib.json) where the recording does not carry it (the refinement's residuals show no random walk); the default is a mid-grade MEMS IMU's published value. calibration.json says whether each random walk is estimated or this prior.",
    ),
    gyro_random_walk: float = typer.Option(
        RandomWalkPrior.gyro_random_walk,
        "--gyro-random-walk",
        help="Gyroscope bias random walk [rad/s^2/sqrt(Hz)], as --accel-random-walk.",
    ),
    refine: bool = typer.Option(
        True,
        "--refine/--no-refine",
        help="Batch refinement after the filter: the calibration re-estimated over the whole recording with a spline trajectory and every IMU sample as a measurement (docs/method.md). --no-refine keeps the filter's estimate (about half the run time).",
    ),
    knots_per_second: Optional[float] = typer.Option(
        None,
        "--knots-per-second",
        help="Refinement: knots per second of the trajectory spline (degree 5; ~1/6 of it is the fastest motion it follows, in Hz). Default: half the IMU rate, at most 100; at most half the IMU rate. The diagnostics' refine_gyro/accel_chi2_per_axis well above 1 say the spline cannot follow the motion.",
    ),
    robust_loss: str = typer.Option(
        "linear",
        "--robust-loss",
        help="Loss of the refinement: linear, huber, soft_l1 or cauchy (the robust ones down-weight outlier corners beyond 3 sigma; variance components and the correlation-widened 1-sigma need linear). A robust loss helps on real recordings with outlier corners (docs/method.md, section 3).",
    ),
    camera_topic: Optional[list[str]] = typer.Option(
        None, "--camera-topic", help="ROS bag: image topic (repeatable; default: every image topic)."
    ),
    imu_topic: Optional[str] = typer.Option(
        None, "--imu-topic", help="ROS bag: IMU topic (default: the only sensor_msgs/Imu topic)."
    ),
    imu_file: Optional[Path] = typer.Option(
        None,
        "--imu",
        help="Video: the IMU log (gyroflow GCSV, or CSV t,gx,gy,gz,ax,ay,az in the units below); without it the IMU track inside the video is read (telemetry-parser).",
    ),
    frame_times: Optional[Path] = typer.Option(
        None,
        "--frame-times",
        help="Video: CSV of frame timestamps [ns], one per frame (default: the container's times).",
    ),
    imu_time_unit: str = typer.Option("s", "--imu-time-unit", help="Plain IMU CSV: unit of t (s, ms, us, ns)."),
    gyro_unit: str = typer.Option("rad/s", "--gyro-unit", help="Plain IMU CSV: rad/s or deg/s."),
    accel_unit: str = typer.Option("m/s2", "--accel-unit", help="Plain IMU CSV: m/s2 or g."),
    out: Path = typer.Option(
        Path("graycal-out"), "--out", help="Output folder for calibration.json, the Kalibr files and report.html."
    ),
):
    from graycal.data.calibration_json import read_calibration
    from graycal.data.readers import ReaderOptions, read_dataset
    from graycal.estimate.batch.refine import RefineOptions
    from graycal.estimate.batch.sparse_lm import LOSSES
    from graycal.estimate.filter.calib_filter import MotionPrior
    from graycal.estimate.options import CalibrateOptions, NoiseMode, NoiseOptions
    from graycal.estimate.run_record import run_of
    from graycal.report.summary import print_rig, print_self_check, print_summary
    from graycal.workflow import run_calibrate, write_outputs

    modes = [m.value for m in NoiseMode]
    if noise not in modes:
        raise InputError("--noise", f"must be one of {', '.join(modes)}, got {noise!r}")
    for name, v in (
        ("--accel-noise-density", accel_noise_density),
        ("--gyro-noise-density", gyro_noise_density),
        ("--pixel-noise", pixel_noise),
        ("--motion-density", motion_density),
        ("--accel-random-walk", accel_random_walk),
        ("--gyro-random-walk", gyro_random_walk),
    ):
        if v is not None and not (0 < v < float("inf")):
            raise InputError(name, f"must be a positive finite number, got {v}")
    if robust_loss not in LOSSES:
        raise InputError("--robust-loss", f"must be one of {', '.join(LOSSES)}, got {robust_loss!r}")
    if knots_per_second is not None and not (2.0 <= knots_per_second <= 400.0):
        raise InputError("--knots-per-second", f"must be between 2 and 400, got {knots_per_second}")
    if jobs < 0:
        raise InputError("--jobs", f"must be >= 0, got {jobs}")
    if show_detections < 0:
        raise InputError("--show-detections", f"must be >= 0 (frames per camera), got {show_detections}")
    check_output_location(out)
    if fix and "none" in fix:
        if len(fix) > 1:
            raise InputError("--fix", "'none' (estimate every block) cannot be combined with block names")
        fix = []
        fixed = ()
    elif fix:
        from graycal.estimate.state.calibration_blocks import check_fixed_names

        check_fixed_names(tuple(fix))  # unknown names: exit 2 now, not after detection
        fixed = tuple(fix)
    else:
        fixed = None
    if camera_model is not None:
        from graycal.models.camera import camera_model_class

        camera_model_class(camera_model)
    ropts = ReaderOptions(
        tuple(camera_topic) if camera_topic else None,
        imu_topic,
        str(imu_file) if imu_file else None,
        str(frame_times) if frame_times else None,
        imu_time_unit,
        gyro_unit,
        accel_unit,
    )
    rec = read_dataset(dataset, target, ropts).cut(from_s, to_s)
    init = read_calibration(initial) if initial is not None else None
    opts = CalibrateOptions(
        fixed=fixed,
        noise=NoiseOptions(
            mode=NoiseMode(noise),
            start=NoiseParams(accel_noise_density, gyro_noise_density, pixel_noise_std_px=pixel_noise),
            identify_pixel_noise=identify_pixel_noise,
            identify_motion=identify_motion,
        ),
        refine=RefineOptions(loss=robust_loss, knots_per_second=knots_per_second) if refine else None,
        jobs=jobs,
        motion=None if motion_density is None else MotionPrior(motion_density, motion_density),
    )
    cameras = list(rec.cameras) if camera == "all" else [camera]
    truth_file = dataset / "truth.json" if dataset.is_dir() else None  # simulated datasets carry their truth
    truth = read_calibration(truth_file) if truth_file is not None and truth_file.exists() else None
    with removed_on_failure(out):
        with progress_factory() as progress:
            cal, runs, warnings, rec = run_calibrate(
                rec, cameras, opts, init, camera_model, progress, cache_root=out / "corners", joint=not separate
            )
        written = write_outputs(
            out, cal, runs, rec, truth, RandomWalkPrior(accel_random_walk, gyro_random_walk), show_detections
        )
    print_self_check(console, cal)
    for run in runs:
        print_summary(console, run.calibration, camera=run.camera)
    print_rig(console, cal)
    d = run_of(cal)
    for w in warnings + list(d.warnings):
        console.print(f"[yellow]warning:[/yellow] {w}")
    console.print(f"wrote {', '.join(written)} to {out}")
    if d.self_check is not None and not d.self_check.passed:
        raise SelfCheckFailed(list(d.self_check.reasons))
