"""Shared by the benchmark scripts: stage times from a calibration's diagnostics, peak memory."""

from __future__ import annotations

import resource
import sys
import time

from graycal.estimate.run_record import run_of


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far [MB] (Linux reports KB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def children_peak_rss_mb() -> float:
    """The largest peak resident memory of a finished worker process [MB] (forked workers share
    their parent's pages until they write them, so this overstates what they add)."""
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0


def report(name: str, wall_s: float, cal=None, goal_s: float | None = None, extra: str = "") -> None:
    """One line per benchmark: wall time, the stages of the run record's ``timings_s``, peak
    memory and the goal."""
    stages = ""
    if cal is not None:
        t = run_of(cal).timings_s
        stages = ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in t.items())
    goal = f" (goal <= {goal_s:g} s: {'met' if wall_s <= goal_s else 'NOT met'})" if goal_s else ""
    child = children_peak_rss_mb()
    workers = f" (largest worker process: {child:.0f} MB)" if child > 0 else ""
    print(
        f"{name}: {wall_s:.1f} s wall{goal}; {stages}; peak memory {peak_rss_mb():.0f} MB{workers}{extra}", flush=True
    )


class Timer:
    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.s = time.perf_counter() - self.t0
        return False


def default_pipeline(rec, camera: str, camera_model: str, fixed):
    """Calibrate ``camera`` as ``graycal calibrate`` does by default (no prior, noise from the
    refinement's variance components, ``jobs=0``: the random walk's probes in a forked process
    while the check filter runs)."""
    from graycal.estimate.pipeline import CalibrateOptions, calibrate

    opts = CalibrateOptions(camera=camera, fixed=fixed)  # the CLI's defaults
    return calibrate(rec, opts, None, camera_model)[0]


def warm_up() -> None:
    """Compile (or load from the cache) the numba kernels on a 3-s recording, so a benchmark
    times the work and not the compiler."""
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate

    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=0)
    try:
        default_pipeline(rec, "cam0", "pinhole-radial", None)
    except Exception as e:  # noqa: BLE001 - a 3-s recording may be refused; the kernels are compiled by then
        print(f"(warm-up: {type(e).__name__})", file=sys.stderr)


def simulated_row(title: str, scenario, goal_s: float) -> None:
    """A speed-table row on a simulated recording: ``--seed`` from the command line, warm-up,
    the default pipeline on ``cam0`` from the data alone, one report line."""
    import argparse

    from graycal.sim.simulate import simulate

    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    warm_up()
    rec, truth = simulate(scenario, seed=args.seed)
    with Timer() as t:
        cal = default_pipeline(rec, "cam0", truth.cameras["cam0"].camera_model, None)
    report(title, t.s, cal, goal_s=goal_s)
