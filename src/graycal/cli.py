"""The ``graycal`` command line (typer). Exit codes (README.md): 0 success, 2 bad input
or usage (one line on stderr naming the file and the problem), 3 finished but the self-check
failed (outputs written, one ``self-check failed:`` line per reason on stderr), 1 internal failure."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Optional

# OpenCV's and FFmpeg's own log lines would break the one-line error contract on stderr; set
# before anything imports cv2 (a user's own setting wins)
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import typer  # noqa: E402
from rich.console import Console  # noqa: E402

from graycal.data.csv_table import check_output_location
from graycal.errors import GraycalError, InputError, SelfCheckFailed

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Camera-IMU calibration by graybox system identification (UKF + noise identification).",
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
console = Console(stderr=True)


@app.command()
def simulate(
    out: Path = typer.Option(..., "--out", help="Dataset folder to write (must not exist or be empty)."),
    scenario: str = typer.Option("reference", "--scenario", help="'reference' or a scenario YAML (keys in docs/scenario.md)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise realisation."),
    stereo: bool = typer.Option(False, "--stereo", help="Add a second camera (cam1) for loop-closing studies."),
    render: bool = typer.Option(False, "--render", help="Write rendered rolling-shutter images (mav0/camN/data/*.png) instead of corners.csv; calibrate then detects the target in them. About 0.3-0.5 s per frame."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a non-empty --out folder."),
):
    """Simulate a camera-IMU recording with known truth into an ASL/EuRoC dataset folder
    (target, lens, motion, IMU and rendering from the scenario: docs/scenario.md)."""
    from graycal.data.asl_folder import write_asl_folder
    from graycal.sim.scenario import load_scenario
    from graycal.sim.simulate import simulate as run_simulation

    check_output_location(out)
    t0 = time.perf_counter()
    sc = load_scenario(scenario)
    rec, truth = run_simulation(sc, seed=seed, stereo=stereo)
    n_obs = sum(int(c.corners.counts().sum()) for c in rec.cameras.values())
    if render:
        from graycal.sim.simulate import render_recording

        rec = render_recording(sc, rec, truth, seed)
        n_img = sum(c.n_frames for c in rec.cameras.values())
        _with_progress(lambda progress: write_asl_folder(rec, out, truth, overwrite=overwrite, progress=progress), f"rendering {n_img} images")
    else:
        write_asl_folder(rec, out, truth, overwrite=overwrite)
    console.print(
        f"simulated '{sc.name}' (seed {seed}): {len(rec.imu)} IMU samples, "
        f"{', '.join(f'{n} {c.n_frames} frames' for n, c in rec.cameras.items())}, {n_obs} corners{' (rendered as images)' if render else ''} "
        f"-> {out} in {time.perf_counter() - t0:.1f} s"
    )


NOISE_MODES = ("identify", "identify-filter", "fixed")

PRIOR_HELP = (
    "The starting guess's 1-sigma is wide enough for datasheet or CAD values: rotation 5 deg, "
    "translation 40 mm, time delay 20 ms, focal length 5 %, principal point 10 px, distortion 0.05, "
    "line delay 40 us, IMU scales 0.1, misalignments 0.05, gyro bias 0.15 rad/s, accel bias 0.3 m/s^2, "
    "gravity direction 5 deg."
)


@app.command(help="Calibrate every camera-IMU pair of a recording (detection, initialisation, filter, noise identification) and write calibration.json, camchain-imucam.yaml, imu.yaml and report.html. " + PRIOR_HELP)
def calibrate(
    dataset: Path = typer.Argument(..., help="ASL/EuRoC folder (mav0/imu0, mav0/camN with images and/or corners.csv), per-frame corner files (imu0.csv, camN/<ts>.csv), a ROS1 .bag or ROS2 bag folder, or a video file (with --imu)."),
    initial: Optional[Path] = typer.Option(None, "--initial", help="Starting guess in calibration.json's schema (missing IMU entries: scale 1, misalignment 0, bias 0); checked against the data. Without it graycal initialises from the data alone."),
    camera: str = typer.Option("all", "--camera", help="Camera to calibrate against the IMU (cam0, cam1, ...), or 'all'."),
    camera_model: Optional[str] = typer.Option(None, "--camera-model", help="pinhole-radial, pinhole-radtan or pinhole-equi (default: sensor.yaml's, else pinhole-radtan)."),
    target: Optional[Path] = typer.Option(None, "--target", help="Kalibr target YAML (aprilgrid, checkerboard) or graycal's charuco YAML (default: target.yaml in the dataset)."),
    fix: Optional[list[str]] = typer.Option(None, "--fix", help="Hold a parameter block fixed (repeatable; replaces the model's default, which for pinhole-radial is principal_point). --fix line_delay_s for a global-shutter camera."),
    noise: str = typer.Option("identify", "--noise", help="'identify': gyro, accelerometer and corner noise re-estimated from the batch refinement's own residuals (variance components, docs/method.md), the filter run at the starting densities below; 'identify-filter': first the filter-likelihood identification (the reference method; slower), then variance components, both reported; 'fixed': the given densities as they are."),
    accel_noise_density: float = typer.Option(0.1, "--accel-noise-density", help="Accelerometer noise density [m/s^2/sqrt(Hz)]: the value with --noise fixed, the starting point with identify."),
    gyro_noise_density: float = typer.Option(1.745e-3, "--gyro-noise-density", help="Gyro noise density [rad/s/sqrt(Hz)]: the value with --noise fixed, the starting point with identify."),
    jobs: int = typer.Option(0, "--jobs", help="Processes for detection and noise identification (0: all cores)."),
    identify_motion: bool = typer.Option(False, "--identify-motion/--fixed-motion", help="Also identify how smooth the motion is (the motion prior's densities) with the noise (experimental)."),
    motion_density: float = typer.Option(100.0, "--motion-density", help="Motion prior: density of the snap [m/s^4/sqrt(Hz)] and of the angular jerk's rate [rad/s^4/sqrt(Hz)]. 100 suits the simulator's motion; hand-held real recordings (EuRoC) need ~1000. Too small lags (biases the time delay), too large lets the state follow the accelerometer noise (biases the lever arm)."),
    pixel_noise: float = typer.Option(1.0, "--pixel-noise", help="Corner noise, 1-sigma per coordinate [px] (the start with --identify-pixel-noise)."),
    identify_pixel_noise: bool = typer.Option(True, "--identify-pixel-noise/--fixed-pixel-noise", help="Re-estimate the corners' noise in the refinement (variance components; real detections are often 0.2-0.5 px, which makes every 1-sigma honest), also with --noise fixed; with --noise identify-filter also in the filter-likelihood search. --fixed-pixel-noise holds it at --pixel-noise."),
    refine: bool = typer.Option(True, "--refine/--no-refine", help="Batch refinement after the filter: the calibration re-estimated over the whole recording with a spline trajectory and every IMU sample as a measurement (docs/method.md). --no-refine keeps the filter's estimate (about half the run time)."),
    knots_per_second: Optional[float] = typer.Option(None, "--knots-per-second", help="Refinement: knots per second of the trajectory spline (degree 5; ~1/6 of it is the fastest motion it follows, in Hz). Default: half the IMU rate, at most 100; at most half the IMU rate. The diagnostics' refine_gyro/accel_chi2_per_axis well above 1 say the spline cannot follow the motion."),
    robust_loss: str = typer.Option("linear", "--robust-loss", help="Loss of the refinement: linear, huber, soft_l1 or cauchy (the robust ones down-weight outlier corners beyond 3 sigma). On real recordings cauchy is recommended: on EuRoC it closes the stereo loop to 0.09 deg against 0.31 deg with linear (docs/method.md)."),
    camera_topic: Optional[list[str]] = typer.Option(None, "--camera-topic", help="ROS bag: image topic (repeatable; default: every image topic)."),
    imu_topic: Optional[str] = typer.Option(None, "--imu-topic", help="ROS bag: IMU topic (default: the only sensor_msgs/Imu topic)."),
    imu_file: Optional[Path] = typer.Option(None, "--imu", help="Video: the IMU log (gyroflow GCSV, or CSV t,gx,gy,gz,ax,ay,az in the units below)."),
    frame_times: Optional[Path] = typer.Option(None, "--frame-times", help="Video: CSV of frame timestamps [ns], one per frame (default: the container's times)."),
    imu_time_unit: str = typer.Option("s", "--imu-time-unit", help="Plain IMU CSV: unit of t (s, ms, us, ns)."),
    gyro_unit: str = typer.Option("rad/s", "--gyro-unit", help="Plain IMU CSV: rad/s or deg/s."),
    accel_unit: str = typer.Option("m/s2", "--accel-unit", help="Plain IMU CSV: m/s2 or g."),
    out: Path = typer.Option(Path("graycal-out"), "--out", help="Output folder for calibration.json, the Kalibr files and report.html."),
):
    from graycal.data.calibration_json import read_calibration
    from graycal.data.readers import ReaderOptions, read_dataset
    from graycal.estimate.calib_filter import MotionPrior
    from graycal.estimate.pipeline import CalibrateOptions
    from graycal.estimate.refine import RefineOptions
    from graycal.estimate.sparse_lm import LOSSES
    from graycal.models.params import NoiseParams
    from graycal.report.summary import print_self_check, print_summary
    from graycal.workflow import run_calibrate, write_outputs

    if noise not in NOISE_MODES:
        raise InputError("--noise", f"must be one of {', '.join(NOISE_MODES)}, got {noise!r}")
    for name, v in (("--accel-noise-density", accel_noise_density), ("--gyro-noise-density", gyro_noise_density), ("--pixel-noise", pixel_noise), ("--motion-density", motion_density)):
        if not (0 < v < float("inf")):
            raise InputError(name, f"must be a positive finite number, got {v}")
    if robust_loss not in LOSSES:
        raise InputError("--robust-loss", f"must be one of {', '.join(LOSSES)}, got {robust_loss!r}")
    if knots_per_second is not None and not (2.0 <= knots_per_second <= 400.0):
        raise InputError("--knots-per-second", f"must be between 2 and 400, got {knots_per_second}")
    if jobs < 0:
        raise InputError("--jobs", f"must be >= 0, got {jobs}")
    check_output_location(out)
    if fix:
        from graycal.estimate.pipeline import check_fixed_names

        check_fixed_names(tuple(fix))  # unknown names: exit 2 now, not after detection
    if camera_model is not None:
        from graycal.models.camera import camera_model_class

        camera_model_class(camera_model)
    ropts = ReaderOptions(tuple(camera_topic) if camera_topic else None, imu_topic, str(imu_file) if imu_file else None,
                          str(frame_times) if frame_times else None, imu_time_unit, gyro_unit, accel_unit)
    rec = read_dataset(dataset, target, ropts)
    init = read_calibration(initial) if initial is not None else None
    opts = CalibrateOptions(
        fixed=tuple(fix) if fix else None,
        noise=NoiseParams(accel_noise_density, gyro_noise_density, pixel_noise_std_px=pixel_noise),
        identify_noise=noise == "identify-filter" or (noise == "identify" and not refine),
        variance_components=(("corners",) if identify_pixel_noise else ()) + (("gyro", "accel") if noise != "fixed" else ()),
        refine=refine,
        jobs=jobs,
        identify_motion=identify_motion,
        identify_pixel_noise=identify_pixel_noise and noise == "identify-filter",
        refine_options=RefineOptions(loss=robust_loss, knots_per_second=knots_per_second),
        motion=MotionPrior(motion_density, motion_density),
    )
    cameras = list(rec.cameras) if camera == "all" else [camera]
    truth_file = dataset / "truth.json" if dataset.is_dir() else None  # simulated datasets carry their truth
    truth = read_calibration(truth_file) if truth_file is not None and truth_file.exists() else None
    with _removed_on_failure(out):
        with _progress_factory() as progress:
            cal, runs, warnings, rec = run_calibrate(rec, cameras, opts, init, camera_model, progress, cache_root=out / "corners")
        written = write_outputs(out, cal, runs, rec, truth)
    print_self_check(console, cal)
    for run in runs:
        print_summary(console, run.calibration, camera=run.camera)
    for w in warnings + list(cal.diagnostics.get("warnings", [])):
        console.print(f"[yellow]warning:[/yellow] {w}")
    console.print(f"wrote {', '.join(written)} to {out}")
    check = cal.diagnostics.get("self_check", {"passed": True, "reasons": []})
    if not check["passed"]:
        raise SelfCheckFailed(check["reasons"])


class _removed_on_failure:
    """Context manager: if the body fails, whatever it created in ``out`` goes (the corner cache
    of a bag or video, a half-made folder); what was there before stays."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.before = set(self.out.iterdir()) if self.out.is_dir() else None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            return False
        import shutil

        if self.before is None:
            shutil.rmtree(self.out, ignore_errors=True)
        elif self.out.is_dir():
            for p in set(self.out.iterdir()) - self.before:
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        return False


class _progress_factory:
    """Context manager giving ``label -> progress callback``: one rich bar per stage on a TTY;
    otherwise (logs, nohup, CI) plain lines on stdout, at most one per minute per stage plus
    the last, so a long unattended run shows how far it is."""

    def __enter__(self):
        if not console.is_terminal:
            return _log_progress
        from rich.progress import BarColumn, Progress, TimeRemainingColumn

        self.bar = Progress("[progress.description]{task.description}", BarColumn(), "{task.completed}/{task.total}", TimeRemainingColumn(), console=console)
        self.bar.start()

        def factory(label: str):
            task = self.bar.add_task(label, total=None)
            return lambda done, total: self.bar.update(task, completed=done, total=total)

        return factory

    def __exit__(self, *exc):
        if hasattr(self, "bar"):
            self.bar.stop()
        return False


def _log_progress(label: str, every_s: float = 60.0):
    """Progress callback writing ``label: done/total, elapsed, eta`` lines to stdout (stderr
    stays for the one-line error); nothing at 0, then at most one line per ``every_s``, and
    the last."""
    t0 = time.monotonic()
    last = [t0]

    def report(done: int, total: int | None) -> None:
        now = time.monotonic()
        final = total is not None and done >= total
        if done <= 0 or (not final and now - last[0] < every_s):
            return
        last[0] = now
        el = now - t0
        eta = f", about {el / done * (total - done):.0f} s left" if total and 0 < done < total else ""
        print(f"{label}: {done}/{total if total is not None else '?'} after {el:.0f} s{eta}", flush=True)

    return report


def _with_progress(work, label: str):
    """Run ``work(progress)`` with one rich progress bar on a TTY (log lines otherwise)."""
    with _progress_factory() as progress:
        return work(progress(label))


@app.command()
def demo(
    out: Path = typer.Option(Path("graycal-demo"), "--out", help="Folder for the simulated dataset and results."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise realisation."),
):
    """Simulate the reference scenario and calibrate it (no input needed): calibration.json, the
    Kalibr files and report.html in --out."""
    from graycal.demo import run_demo

    check_output_location(out)
    cal = run_demo(out, seed, console, _progress_factory)
    if not cal.diagnostics["self_check"]["passed"]:
        raise SelfCheckFailed(cal.diagnostics["self_check"]["reasons"])


evaluate_app = typer.Typer(help="The reference experiments: Monte Carlo, noise study, loop closing (Markdown + CSV tables, PNG plots in --out).", no_args_is_help=True)
app.add_typer(evaluate_app, name="evaluate")

_RUNS = typer.Option(100, "--runs", help="Number of runs (seeds seed, seed+1, ...).")
_SCEN = typer.Option("reference", "--scenario", help="'reference' or a scenario YAML; with montecarlo --random-extrinsics also a scenario family: 'reference', 'gentle' or 'vigorous' (a random recording per seed, docs/scenario.md).")
_SEED = typer.Option(0, "--seed", help="First seed.")
_DUR = typer.Option(None, "--duration", help="Override the scenario's duration [s] (shorter runs for a quick check).")
_JOBS = typer.Option(0, "--jobs", help="Local worker processes (0: all cores).")
_SCHED = typer.Option(None, "--scheduler", help="Address of a running Dask scheduler (tcp://HOST:PORT) to run on instead (extra [cluster]).")
_OUT = typer.Option(..., "--out", help="Folder for summary.md, the CSV tables and plots (replaced).")


def _check_runs(runs: int, jobs: int, out: Path | None = None) -> None:
    if out is not None:
        check_output_location(out)
    if runs < 1:
        raise InputError("--runs", f"must be >= 1, got {runs}")
    if jobs < 0:
        raise InputError("--jobs", f"must be >= 0, got {jobs}")


def _report_outcomes(outcomes, out: Path) -> None:
    failed = [o for o in outcomes if not o.ok]
    for o in failed:
        console.print(f"[yellow]failed run[/yellow] seed {o.task[1]}: {o.error}")
    console.print(f"{len(outcomes) - len(failed)} of {len(outcomes)} runs succeeded; tables in {out / 'summary.md'}")


@evaluate_app.command("montecarlo")
def evaluate_montecarlo(runs: int = _RUNS, scenario: str = _SCEN, seed: int = _SEED, duration: Optional[float] = _DUR, jobs: int = _JOBS,
                        scheduler: Optional[str] = _SCHED, out: Path = _OUT,
                        noise: str = typer.Option("identify", "--noise", help="'identify' (from a start 3x off) or 'true' (given)."),
                        random_extrinsics: bool = typer.Option(False, "--random-extrinsics", help="A random R_C_I (any rotation) and time delay in [-300, 300] ms per run, the whole pipeline from the data alone (no starting guess); adds the initialisation errors.")):
    """Fixed true noise, a new noise realisation per run: mean/std of every estimate, NEES, 3-sigma coverage."""
    from graycal.evaluate.commands import montecarlo

    _check_runs(runs, jobs, out)
    if noise not in ("identify", "true"):
        raise InputError("--noise", f"must be 'identify' or 'true', got {noise!r}")
    from graycal.sim.families import FAMILIES

    if random_extrinsics and scenario in FAMILIES:
        from graycal.evaluate.commands import family_montecarlo

        if duration is not None:
            raise InputError("--duration", f"a scenario family draws its own durations; drop --duration with --scenario {scenario}")
        with _progress_factory() as progress:
            summary, outcomes = family_montecarlo(out, runs, scenario, seed, jobs, scheduler, progress("Monte Carlo runs"))
        _report_outcomes(outcomes, out)
        if summary:
            s = summary[0]
            console.print(f"{s['right']} right, {s['flagged']} flagged by the self-check, {s['silently wrong']} silently wrong "
                          f"({s['right but flagged (false alarm)']} false alarms)")
        return
    if scenario in FAMILIES and scenario != "reference":
        raise InputError("--scenario", f"{scenario!r} is a scenario family: use it with --random-extrinsics")
    with _progress_factory() as progress:
        _, outcomes = montecarlo(out, runs, scenario, seed, duration, noise == "identify", jobs, scheduler, progress("Monte Carlo runs"), random_extrinsics)
    _report_outcomes(outcomes, out)


@evaluate_app.command("noise-study")
def evaluate_noise_study(runs: int = _RUNS, scenario: str = _SCEN, seed: int = _SEED, duration: Optional[float] = _DUR, jobs: int = _JOBS,
                         scheduler: Optional[str] = _SCHED, out: Path = _OUT):
    """Densities drawn in [0.001, 0.2] per run: identified noise vs fixed 0.2/0.2 and 0.001/0.001."""
    from graycal.evaluate.commands import noise_study

    _check_runs(runs, jobs, out)
    with _progress_factory() as progress:
        _, outcomes = noise_study(out, runs, scenario, seed, duration, jobs, scheduler, progress("noise-study runs"))
    _report_outcomes(outcomes, out)


@evaluate_app.command("loop-closing")
def evaluate_loop_closing(runs: int = typer.Option(10, "--runs", help="Sequences N (N x N pairs); with --dataset the number of parts."), scenario: str = _SCEN, seed: int = _SEED,
                          duration: Optional[float] = _DUR, jobs: int = _JOBS, scheduler: Optional[str] = _SCHED, out: Path = _OUT,
                          dataset: Optional[Path] = typer.Option(None, "--dataset", help="A real two-camera recording (cam0, cam1) to split into --runs parts instead of simulating."),
                          stereo_transform: Optional[Path] = typer.Option(None, "--stereo-transform", help="YAML with T_cam0_cam1 (4x4, or {data: [16]}); default: DATASET/config.yaml."),
                          camera_model: str = typer.Option("pinhole-radtan", "--camera-model"), fix: Optional[list[str]] = typer.Option(None, "--fix"),
                          motion_density: float = typer.Option(1000.0, "--motion-density"), accel_noise_density: float = typer.Option(0.002, "--accel-noise-density"),
                          gyro_noise_density: float = typer.Option(1.7e-4, "--gyro-noise-density")):
    """cam0-IMU and cam1-IMU calibrated separately on N sequences (simulated stereo, or parts of a
    real recording): N x N loop-closing errors T_I_C0 T_C0_C1 T_C1_I."""
    from graycal.evaluate.commands import loop_closing

    _check_runs(runs, jobs, out)
    T01 = None
    if dataset is not None:
        import numpy as np
        import yaml

        src = stereo_transform or dataset / "config.yaml"
        try:
            d = yaml.safe_load(Path(src).read_text())
            m = d["T_cam0_cam1"]
            T01 = np.array(m["data"] if isinstance(m, dict) else m, float).reshape(4, 4)
        except FileNotFoundError:
            raise InputError(src, "file not found (pass --stereo-transform FILE with T_cam0_cam1)") from None
        except (yaml.YAMLError, KeyError, TypeError, ValueError):
            raise InputError(src, "needs T_cam0_cam1 as a 4x4 matrix or {data: [16 numbers]}") from None
    with _progress_factory() as progress:
        _, outcomes = loop_closing(out, runs, scenario, seed, duration, jobs, scheduler, progress("sequences"), dataset, T01,
                                   (camera_model, tuple(fix) if fix else ("line_delay_s",), motion_density, accel_noise_density, gyro_noise_density))
    _report_outcomes(outcomes, out)


@evaluate_app.command("prediction")
def evaluate_prediction(
    dataset: Path = typer.Argument(..., help="Dataset (any supported input; corners detected if needed)."),
    calibration: Optional[list[Path]] = typer.Option(None, "--calibration", help="A calibration.json to test (repeatable)."),
    compare: Optional[list[Path]] = typer.Option(None, "--compare", help="A Kalibr camchain-imucam.yaml to test (repeatable; IMU intrinsics neutral)."),
    camera: str = typer.Option("cam0", "--camera"),
    target: Optional[Path] = typer.Option(None, "--target", help="Target file (default: the dataset's target.yaml)."),
    accel_noise_density: float = typer.Option(0.0, "--accel-noise-density", help="Filter noise [m/s^2/sqrt(Hz)] (0: each calibration's own, else the truth's, else 0.1)."),
    gyro_noise_density: float = typer.Option(0.0, "--gyro-noise-density", help="Filter noise [rad/s/sqrt(Hz)] (0: as above)."),
    out: Path = _OUT,
):
    """One-step motion-prediction error (px) of a pose-only UKF run with each calibration held fixed;
    with a simulated dataset also the truth and a perturbed truth (0.5 deg, 5 mm, 2 ms)."""
    from graycal.evaluate.commands import prediction

    rows = prediction(out, dataset, target, camera, list(calibration or []) + list(compare or []), accel_noise_density, gyro_noise_density)
    for r in rows:
        console.print(f"{r['calibration']}: RMSE {r['rmse_px']:.3f} px{' (diverged)' if r['diverged'] else ''}")


def _click_exception_types() -> tuple[tuple[type, ...], tuple[type, ...], tuple[type, ...]]:
    """``(ClickException, UsageError, Abort)`` classes of every click the installed typer may
    raise: typer >= 0.20 ships its own vendored copy (``typer._click``), older typers use the
    ``click`` package. Both are caught so a typo is a usage error (exit 2), never "internal"."""
    mods = []
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            mods.append(__import__(name, fromlist=["ClickException"]))
        except ImportError:
            continue
    return (tuple(m.ClickException for m in mods), tuple(m.UsageError for m in mods), tuple(getattr(m, "Abort") for m in mods if hasattr(m, "Abort")))


def usage_error_line(e: Exception) -> str:
    """One line for a usage error: the problem, then the command's usage and where help is."""
    ctx = getattr(e, "ctx", None)
    usage = ""
    if ctx is not None:
        try:
            usage = " ".join(ctx.get_usage().split())
        except Exception:  # noqa: BLE001 - the message without the usage is still the message
            usage = ""
        usage = f" ({usage}; --help for more)" if usage else ""
    return f"error: {e.format_message()}{usage}"


def main() -> None:
    """Entry point: maps graycal's typed errors to exit codes and one-line messages
    (2 bad input or usage, 3 self-check failed - raised by the command itself, 1 our bug)."""
    click_errors, usage_errors, aborts = _click_exception_types()
    import warnings

    if not os.environ.get("GRAYCAL_DEBUG"):
        warnings.filterwarnings("ignore", category=RuntimeWarning)  # numpy's overflow/invalid notes on bad data: the checks say it in words
    try:
        app(standalone_mode=False)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except SelfCheckFailed as e:
        for reason in e.reasons:
            print(f"self-check failed: {reason}", file=sys.stderr)
        sys.exit(3)
    except GraycalError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except SystemExit:
        raise
    except usage_errors as e:
        if type(e).__name__ == "NoArgsIsHelpError":  # bare `graycal` / `graycal evaluate`: the help is the answer
            e.show()
            sys.exit(2)
        print(usage_error_line(e), file=sys.stderr)
        sys.exit(2)
    except click_errors as e:
        e.show()
        sys.exit(e.exit_code)
    except aborts:
        print("aborted", file=sys.stderr)
        sys.exit(1)
    except Exception as e:  # noqa: BLE001 - last line of defence for users
        if os.environ.get("GRAYCAL_DEBUG"):
            raise
        print(f"internal error: {type(e).__name__}: {e} (set GRAYCAL_DEBUG=1 for a traceback)", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":  # pragma: no cover
    main()
