"""Row 5 of the speed table: Kalibr AprilGrid detection on rendered 512x512 images.

    python benchmarks/bench_detection.py [--frames N] [--jobs J]

Renders an AprilGrid recording once (its own scenario: 512x512, the board filling part of the
view), writes the images to a temporary folder as PNG, then times detection from the files
(decode + detect, ``jobs`` processes) and prints frames per second.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import Timer, peak_rss_mb

from graycal.data.asl_folder import read_asl_folder, write_asl_folder
from graycal.sim.scenario import scenario_from_dict
from graycal.sim.simulate import render_recording, simulate
from graycal.targets.detect import detect_stream

SCENARIO = {
    "duration_s": 10.0,
    "camera_rate_hz": 20.0,
    "target": {"kind": "aprilgrid", "rows": 6, "cols": 6, "spacing_m": 0.088, "tag_spacing": 0.3},
    "camera": {"resolution": [512, 512], "intrinsics": [300.0, 256.0, 256.0], "line_delay_s": 0.0},
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=0)
    args = ap.parse_args()
    sc = scenario_from_dict(SCENARIO)
    rec, truth = simulate(sc, seed=0)
    rec = render_recording(sc, rec, truth, 0)
    with tempfile.TemporaryDirectory() as d:
        write_asl_folder(rec, Path(d) / "ds", truth, overwrite=True)
        ds = read_asl_folder(Path(d) / "ds")
        cam = ds.cameras["cam0"]
        with Timer() as t:
            obs = detect_stream(ds.target, cam.images, jobs=args.jobs)
    n = cam.n_frames
    seen = int((obs.counts() > 0).sum())
    print(f"AprilGrid detection 512x512: {n} frames in {t.s:.1f} s = {n / t.s:.1f} frames/s "
          f"(goal >= 60: {'met' if n / t.s >= 60 else 'NOT met'}); target in {seen} frames; peak memory {peak_rss_mb():.0f} MB")  # fmt: skip


if __name__ == "__main__":
    main()
