"""Time one calibration-filter pass over the 60-s reference scenario.

    python benchmarks/bench_filter.py [--repeat N] [--duration S]

Prints seconds per pass and passes per second (single thread; BLAS held to one thread).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    rec, truth = simulate(REFERENCE.replace(duration_s=args.duration), seed=0)
    opts = FilterOptions(fixed=("principal_point",), keep_S=False)
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = run_calibration_filter(rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, opts)
        times.append(time.perf_counter() - t0)
    best = min(times)
    print(
        f"filter pass over {args.duration:.0f} s ({res.n_frames_used} frames, {len(res.imu_records)} IMU samples, "
        f"{res.layout.tangent_size} states): best {best:.2f} s, median {np.median(times):.2f} s, {1.0 / best:.2f} passes/s"
    )


if __name__ == "__main__":
    main()
