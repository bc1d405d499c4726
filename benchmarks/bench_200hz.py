"""Row 2 of the speed table: a 60-s scenario with a 200-Hz IMU and a 30-Hz camera, corners
given, default pipeline from the data alone.

    python benchmarks/bench_200hz.py [--seed N]
"""

from __future__ import annotations

import argparse

from _common import Timer, default_pipeline, report, warm_up

from graycal.sim.scenario import scenario_from_dict
from graycal.sim.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    warm_up()
    sc = scenario_from_dict({"imu": {"rate_hz": 200.0}, "camera_rate_hz": 30.0})
    rec, truth = simulate(sc, seed=args.seed)
    with Timer() as t:
        cal = default_pipeline(rec, "cam0", "pinhole-radial", None)
    report("60-s scenario, 200-Hz IMU, 30-Hz camera, corners given", t.s, cal, goal_s=15.0)


if __name__ == "__main__":
    main()
