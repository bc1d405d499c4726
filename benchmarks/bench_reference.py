"""Row 1 of the speed table: the 60-s reference scenario (100-Hz IMU, 25-Hz rolling-shutter
camera), corners given, default pipeline from the data alone.

    python benchmarks/bench_reference.py [--seed N]
"""

from __future__ import annotations

import argparse

from _common import Timer, default_pipeline, report, warm_up

from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    warm_up()
    rec, truth = simulate(REFERENCE, seed=args.seed)
    with Timer() as t:
        cal = default_pipeline(rec, "cam0", "pinhole-radial", None)
    report("60-s reference scenario (100-Hz IMU), corners given", t.s, cal, goal_s=10.0)


if __name__ == "__main__":
    main()
