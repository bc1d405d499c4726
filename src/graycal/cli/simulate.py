"""``graycal simulate`` and ``graycal demo``."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from graycal.cli.app import app
from graycal.console import console, progress_factory, with_progress
from graycal.data.csv_table import check_output_location
from graycal.errors import SelfCheckFailed


@app.command()
def simulate(
    out: Path = typer.Option(..., "--out", help="Dataset folder to write (must not exist or be empty)."),
    scenario: str = typer.Option(
        "reference", "--scenario", help="'reference' or a scenario YAML (keys in docs/scenario.md)."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise realisation."),
    stereo: bool = typer.Option(False, "--stereo", help="Add a second camera (cam1) for loop-closing studies."),
    render: bool = typer.Option(
        False,
        "--render",
        help="Write rendered rolling-shutter images (mav0/camN/data/*.png) instead of corners.csv; calibrate then detects the target in them. About 0.3-0.5 s per frame.",
    ),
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
        with_progress(
            lambda progress: write_asl_folder(rec, out, truth, overwrite=overwrite, progress=progress),
            f"rendering {n_img} images",
        )
    else:
        write_asl_folder(rec, out, truth, overwrite=overwrite)
    console.print(
        f"simulated '{sc.name}' (seed {seed}): {len(rec.imu)} IMU samples, "
        f"{', '.join(f'{n} {c.n_frames} frames' for n, c in rec.cameras.items())}, {n_obs} corners{' (rendered as images)' if render else ''} "
        f"-> {out} in {time.perf_counter() - t0:.1f} s"
    )


@app.command()
def demo(
    out: Path = typer.Option(Path("graycal-demo"), "--out", help="Folder for the simulated dataset and results."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise realisation."),
):
    """Simulate the reference scenario and calibrate it (no input needed): calibration.json, the
    Kalibr files and report.html in --out."""
    from graycal.demo import run_demo
    from graycal.estimate.run_record import run_of

    check_output_location(out)
    cal = run_demo(out, seed, console, progress_factory)
    check = run_of(cal).self_check
    if check is not None and not check.passed:
        raise SelfCheckFailed(list(check.reasons))
