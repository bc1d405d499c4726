"""Row 1 of the speed table: the 60-s reference scenario (100-Hz IMU, 25-Hz rolling-shutter
camera), corners given, default pipeline from the data alone.

    python benchmarks/bench_reference.py [--seed N]
"""

from _common import simulated_row

from graycal.sim.scenario import REFERENCE

if __name__ == "__main__":
    simulated_row("60-s reference scenario (100-Hz IMU), corners given", REFERENCE, goal_s=10.0)
