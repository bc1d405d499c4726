"""Row 7 of the speed table: the numba kernels' compile time on a fresh machine, and the load
time from the on-disk cache on the second run.

    python benchmarks/bench_first_run.py

Runs the same short calibration twice in fresh interpreters that share an empty
``NUMBA_CACHE_DIR``: the first compiles every kernel, the second loads them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

SNIPPET = """
import time
t0 = time.perf_counter()
from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
rec, truth = simulate(REFERENCE.replace(duration_s=2.0), seed=0)
t1 = time.perf_counter()
run_calibration_filter(rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, FilterOptions(fixed=("principal_point",)))
from graycal.estimate.batch import normal_equations, refine  # noqa: F401  (their kernels load or compile when first called)
print(f"{t1 - t0:.2f} {time.perf_counter() - t1:.2f}")
"""


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("first run (compiles)", "second run (cache)"):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", SNIPPET], env=env, capture_output=True, text=True, check=True)
            wall = time.perf_counter() - t0
            setup, filt = (float(x) for x in out.stdout.split())
            print(
                f"{label}: {wall:.1f} s wall (imports + 2-s simulation {setup:.1f} s, first filter pass {filt:.1f} s)"
            )


if __name__ == "__main__":
    main()
