"""The ``graycal`` command line (typer). Exit codes (DESIGN.md §3): 0 success, 2 bad input or
usage (one line on stderr naming the file and the problem), 1 internal failure."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from graycal.errors import GraycalError, InputError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Camera-IMU calibration by graybox system identification (UKF + noise identification).",
    pretty_exceptions_enable=False,
)
console = Console(stderr=True)


@app.command()
def simulate(
    out: Path = typer.Option(..., "--out", help="Dataset folder to write (must not exist or be empty)."),
    scenario: str = typer.Option("reference", "--scenario", help="'reference' or a scenario YAML (keys in docs/scenario.md)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise realisation."),
    stereo: bool = typer.Option(False, "--stereo", help="Add a second camera (cam1) for loop-closing studies."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a non-empty --out folder."),
):
    """Simulate a camera-IMU recording with known truth into an ASL/EuRoC dataset folder."""
    from graycal.data.asl_folder import write_asl_folder
    from graycal.sim.scenario import load_scenario
    from graycal.sim.simulate import simulate as run_simulation

    t0 = time.perf_counter()
    sc = load_scenario(scenario)
    rec, truth = run_simulation(sc, seed=seed, stereo=stereo)
    write_asl_folder(rec, out, truth, overwrite=overwrite)
    n_obs = sum(int(c.corners.counts().sum()) for c in rec.cameras.values())
    console.print(
        f"simulated '{sc.name}' (seed {seed}): {len(rec.imu)} IMU samples, "
        f"{', '.join(f'{n} {c.n_frames} frames' for n, c in rec.cameras.items())}, {n_obs} corners "
        f"-> {out} in {time.perf_counter() - t0:.1f} s"
    )


@app.command()
def demo(
    out: Path = typer.Option(Path("graycal-demo"), "--out", help="Folder for the simulated dataset and results."),
    seed: int = typer.Option(0, "--seed", help="Seed of the noise realisation."),
):
    """Simulate the reference scenario and calibrate it (no input needed)."""
    from graycal.demo import run_demo

    run_demo(out, seed, console)


def main() -> None:
    """Entry point: maps graycal's typed errors to exit codes and one-line messages."""
    try:
        app(standalone_mode=False)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except GraycalError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - last line of defence for users
        import click

        if isinstance(e, click.exceptions.ClickException):
            e.show()
            sys.exit(e.exit_code)
        if isinstance(e, click.exceptions.Abort):
            sys.exit(1)
        if os.environ.get("GRAYCAL_DEBUG"):
            raise
        print(f"internal error: {type(e).__name__}: {e} (set GRAYCAL_DEBUG=1 for a traceback)", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":  # pragma: no cover
    main()
