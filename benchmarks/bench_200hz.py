"""Row 2 of the speed table: a 60-s scenario with a 200-Hz IMU and a 30-Hz camera, corners
given, default pipeline from the data alone.

    python benchmarks/bench_200hz.py [--seed N]
"""

from _common import simulated_row

from graycal.sim.scenario import scenario_from_dict

if __name__ == "__main__":
    sc = scenario_from_dict({"imu": {"rate_hz": 200.0}, "camera_rate_hz": 30.0})
    simulated_row("60-s scenario, 200-Hz IMU, 30-Hz camera, corners given", sc, goal_s=15.0)
