"""``graycal evaluate ...``: the reference experiments."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from graycal.cli.app import evaluate_app
from graycal.console import console, progress_factory
from graycal.data.csv_table import check_output_location
from graycal.errors import InputError

_RUNS = typer.Option(100, "--runs", help="Number of runs (seeds seed, seed+1, ...).")
_SCEN = typer.Option(
    "reference",
    "--scenario",
    help="'reference' or a scenario YAML; with montecarlo --random-extrinsics also a scenario family: 'reference', 'gentle', 'vigorous', 'short' or 'wild' (a random recording per seed, docs/scenario.md).",
)
_SEED = typer.Option(0, "--seed", help="First seed.")
_DUR = typer.Option(None, "--duration", help="Override the scenario's duration [s] (shorter runs for a quick check).")
_JOBS = typer.Option(0, "--jobs", help="Local worker processes (0: all cores).")
_SCHED = typer.Option(
    None,
    "--scheduler",
    help="Address of a running Dask scheduler (tcp://HOST:PORT) to run on instead (extra [cluster]).",
)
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
def evaluate_montecarlo(
    runs: int = _RUNS,
    scenario: str = _SCEN,
    seed: int = _SEED,
    duration: Optional[float] = _DUR,
    jobs: int = _JOBS,
    scheduler: Optional[str] = _SCHED,
    out: Path = _OUT,
    noise: str = typer.Option("identify", "--noise", help="'identify' (from a start 3x off) or 'true' (given)."),
    random_extrinsics: bool = typer.Option(
        False,
        "--random-extrinsics",
        help="A random R_C_I (any rotation) and time delay in [-300, 300] ms per run, the whole pipeline from the data alone (no starting guess); adds the initialisation errors.",
    ),
):
    """Fixed true noise, a new noise realisation per run: mean/std of every estimate, NEES, 3-sigma coverage."""
    from graycal.evaluate.commands import montecarlo

    _check_runs(runs, jobs, out)
    if noise not in ("identify", "true"):
        raise InputError("--noise", f"must be 'identify' or 'true', got {noise!r}")
    from graycal.sim.families import FAMILIES

    if random_extrinsics and scenario in FAMILIES:
        from graycal.evaluate.commands import family_montecarlo

        if duration is not None:
            raise InputError(
                "--duration", f"a scenario family draws its own durations; drop --duration with --scenario {scenario}"
            )
        with progress_factory() as progress:
            summary, outcomes = family_montecarlo(
                out, runs, scenario, seed, jobs, scheduler, progress("Monte Carlo runs")
            )
        _report_outcomes(outcomes, out)
        if summary:
            s = summary[0]
            console.print(
                f"{s['right']} right ({s['right but flagged (false alarm)']} of them false alarms), {s['flagged']} flagged "
                f"by the self-check, {s['refused']} refused, {s['silently wrong']} silently wrong, {s['crashed']} crashed"
            )
        return
    if scenario in FAMILIES and scenario != "reference":
        raise InputError("--scenario", f"{scenario!r} is a scenario family: use it with --random-extrinsics")
    with progress_factory() as progress:
        _, outcomes = montecarlo(
            out,
            runs,
            scenario,
            seed,
            duration,
            noise == "identify",
            jobs,
            scheduler,
            progress("Monte Carlo runs"),
            random_extrinsics,
        )
    _report_outcomes(outcomes, out)


@evaluate_app.command("noise-study")
def evaluate_noise_study(
    runs: int = _RUNS,
    scenario: str = _SCEN,
    seed: int = _SEED,
    duration: Optional[float] = _DUR,
    jobs: int = _JOBS,
    scheduler: Optional[str] = _SCHED,
    out: Path = _OUT,
):
    """Densities drawn in [0.001, 0.2] per run: identified noise vs fixed 0.2/0.2 and 0.001/0.001."""
    from graycal.evaluate.commands import noise_study

    _check_runs(runs, jobs, out)
    with progress_factory() as progress:
        _, outcomes = noise_study(out, runs, scenario, seed, duration, jobs, scheduler, progress("noise-study runs"))
    _report_outcomes(outcomes, out)


@evaluate_app.command("loop-closing")
def evaluate_loop_closing(
    runs: int = typer.Option(10, "--runs", help="Sequences N (N x N pairs); with --dataset the number of parts."),
    scenario: str = _SCEN,
    seed: int = _SEED,
    duration: Optional[float] = _DUR,
    jobs: int = _JOBS,
    scheduler: Optional[str] = _SCHED,
    out: Path = _OUT,
    dataset: Optional[Path] = typer.Option(
        None,
        "--dataset",
        help="A real two-camera recording (cam0, cam1) to split into --runs parts instead of simulating.",
    ),
    stereo_transform: Optional[Path] = typer.Option(
        None, "--stereo-transform", help="YAML with T_cam0_cam1 (4x4, or {data: [16]}); default: DATASET/config.yaml."
    ),
    camera_model: str = typer.Option("pinhole-radtan", "--camera-model"),
    fix: Optional[list[str]] = typer.Option(None, "--fix"),
    motion_density: float = typer.Option(1000.0, "--motion-density"),
    accel_noise_density: float = typer.Option(0.002, "--accel-noise-density"),
    gyro_noise_density: float = typer.Option(1.7e-4, "--gyro-noise-density"),
):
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
    with progress_factory() as progress:
        _, outcomes = loop_closing(
            out,
            runs,
            scenario,
            seed,
            duration,
            jobs,
            scheduler,
            progress("sequences"),
            dataset,
            T01,
            (
                camera_model,
                tuple(fix) if fix else ("line_delay_s",),
                motion_density,
                accel_noise_density,
                gyro_noise_density,
            ),
        )
    _report_outcomes(outcomes, out)


@evaluate_app.command("prediction")
def evaluate_prediction(
    dataset: Path = typer.Argument(..., help="Dataset (any supported input; corners detected if needed)."),
    calibration: Optional[list[Path]] = typer.Option(
        None, "--calibration", help="A calibration.json to test (repeatable)."
    ),
    compare: Optional[list[Path]] = typer.Option(
        None, "--compare", help="A Kalibr camchain-imucam.yaml to test (repeatable; IMU intrinsics neutral)."
    ),
    camera: str = typer.Option("cam0", "--camera"),
    target: Optional[Path] = typer.Option(None, "--target", help="Target file (default: the dataset's target.yaml)."),
    accel_noise_density: float = typer.Option(
        0.0,
        "--accel-noise-density",
        help="Filter noise [m/s^2/sqrt(Hz)] (0: each calibration's own, else the truth's, else 0.1).",
    ),
    gyro_noise_density: float = typer.Option(
        0.0, "--gyro-noise-density", help="Filter noise [rad/s/sqrt(Hz)] (0: as above)."
    ),
    out: Path = _OUT,
):
    """One-step motion-prediction error (px) of a pose-only UKF run with each calibration held fixed;
    with a simulated dataset also the truth and a perturbed truth (0.5 deg, 5 mm, 2 ms)."""
    from graycal.evaluate.commands import prediction

    rows = prediction(
        out,
        dataset,
        target,
        camera,
        list(calibration or []) + list(compare or []),
        accel_noise_density,
        gyro_noise_density,
    )
    for r in rows:
        console.print(f"{r['calibration']}: RMSE {r['rmse_px']:.3f} px{' (diverged)' if r['diverged'] else ''}")
