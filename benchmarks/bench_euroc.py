"""Row 3 of the speed table: the shared EuRoC recording, cam0 (72 s, 200-Hz IMU), corners given,
default pipeline (``--camera-model pinhole-radtan --fix line_delay_s``).

    python benchmarks/bench_euroc.py [DATASET] [--camera cam0|cam1|all]

``--camera all``: both cameras and the IMU in one refinement (``estimate.joint``; goal: 1.5x
one camera's time).

DATASET defaults to ../shared/data/euroc-imu-april, else the copy in tests/data.
"""

from __future__ import annotations

import argparse
import tarfile
import tempfile
from pathlib import Path

from _common import Timer, default_pipeline, report, warm_up

from graycal.data.readers import read_dataset

ROOT = Path(__file__).resolve().parents[1]


def dataset_path(given: str | None) -> Path:
    if given:
        return Path(given)
    shared = ROOT.parent / "shared" / "data" / "euroc-imu-april"
    if shared.is_dir():
        return shared
    out = Path(tempfile.mkdtemp(prefix="graycal-euroc-"))
    with tarfile.open(ROOT / "tests" / "data" / "euroc-imu-april.tar.xz") as tar:
        tar.extractall(out, filter="data")
    return next(p.parent for p in out.rglob("config.yaml"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?")
    ap.add_argument("--camera", default="cam0")
    args = ap.parse_args()
    warm_up()
    rec = read_dataset(dataset_path(args.dataset))
    if args.camera == "all":
        from graycal.estimate.joint import calibrate_rig
        from graycal.estimate.pipeline import CalibrateOptions

        opts = CalibrateOptions(fixed=("line_delay_s",))  # the CLI's defaults (jobs=0: cameras side by side)
        with Timer() as t:
            runs = calibrate_rig(rec, list(rec.cameras), opts, camera_model="pinhole-radtan")
        report("EuRoC both cameras jointly (72 s, 200-Hz IMU), corners given", t.s, runs[0].calibration, goal_s=30.0)
        return
    with Timer() as t:
        cal = default_pipeline(rec, args.camera, "pinhole-radtan", ("line_delay_s",))
    report(f"EuRoC {args.camera} (72 s, 200-Hz IMU), corners given", t.s, cal, goal_s=20.0)


if __name__ == "__main__":
    main()
