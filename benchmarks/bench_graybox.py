"""Time the full graybox on the 60-s reference scenario: noise identification (parallel over
``--jobs`` processes) + the filter at the identified noise + batch refinement.

    python benchmarks/bench_graybox.py [--jobs N] [--duration S]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from graycal.estimate.options import NoiseMode, NoiseOptions
from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
from graycal.estimate.run_record import run_of
from graycal.sim.perturb import perturbed_guess
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=0)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    rec, truth = simulate(REFERENCE.replace(duration_s=args.duration), seed=0)
    guess = perturbed_guess(truth, 0)
    start = replace(
        truth.noise,
        accel_noise_density=truth.noise.accel_noise_density / 3,
        gyro_noise_density=truth.noise.gyro_noise_density * 3,
    )
    t0 = time.perf_counter()
    cal, _ = calibrate_from_initial(
        rec,
        guess,
        CalibrateOptions(
            noise=NoiseOptions(NoiseMode.FILTER_LIKELIHOOD, start, identify_pixel_noise=False), jobs=args.jobs
        ),
    )
    wall = time.perf_counter() - t0
    d = run_of(cal)
    stages = ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in d.timings_s.items())
    nid = d.noise_identification
    print(
        f"graybox on {args.duration:.0f} s: {wall:.1f} s wall ({stages}); {nid.noise_iterations} identification iterations, "
        f"{len(nid.noise_evaluations)} filter runs; identified accel {cal.noise.accel_noise_density:.4g} (truth "
        f"{truth.noise.accel_noise_density:.4g}), gyro {cal.noise.gyro_noise_density:.4g} (truth {truth.noise.gyro_noise_density:.4g})"
    )


if __name__ == "__main__":
    main()
