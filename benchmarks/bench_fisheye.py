"""Row 4 of the speed table, on a stand-in: detect + calibrate one fisheye camera from 1038 images.

    python benchmarks/bench_fisheye.py [--frames 1038] [--keep DIR]

The issue's row is a real 52-s fisheye recording (1038 images, detection + calibration of one
camera; goal <= 60 s and <= 0.5 GB). That recording is not on this machine, so this script
renders one like it: 512x512 equidistant fisheye (``pinhole-equi``, focal 190 px), global
shutter, 20 Hz, 200-Hz IMU, a 6x6 Kalibr AprilGrid of 88-mm tags as printed (corner squares),
1038 frames, with the real images' look (dark, blurred, vignetted, noisy, JPEG-compressed). The images go
to a temporary ASL folder as PNG (rendering is not timed), then ``graycal calibrate`` runs on
it as a user would type it, in a child process: its wall time, the stages it prints and its peak memory (the child's, not this script's) are printed.

The child's peak is its own high-water mark (``VmHWM``, read at its exit by :data:`PEAK_PROBE`),
or a detection worker's if larger. Not ``RUSAGE_CHILDREN`` of this script: a child started by
``fork``/``vfork`` inherits the starter's high-water mark across ``exec``, so that would report
this script's own peak after rendering (511 MB, while the calibration's was 482 MB).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import Timer

from graycal.data.asl_folder import write_asl_folder
from graycal.sim.scenario import scenario_from_dict
from graycal.sim.simulate import render_recording, simulate

RATE_HZ = 20.0
PEAK_PROBE = """
import atexit, resource, sys
def _peak():
    hwm = next(int(ln.split()[1]) for ln in open("/proc/self/status") if ln.startswith("VmHWM"))
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    sys.stderr.write(f"PEAK_KB {max(hwm, kids)}\\n")
atexit.register(_peak)
sys.argv = ["graycal", *sys.argv[1:]]
from graycal.cli import main
main()
"""  # the CLI as `python -m graycal.cli` runs it, printing its peak resident memory at exit


def scenario(frames: int):
    return scenario_from_dict(
        {
            "name": "fisheye-stand-in",
            "duration_s": frames / RATE_HZ,
            "camera_rate_hz": RATE_HZ,
            "target": {"kind": "aprilgrid", "rows": 6, "cols": 6, "spacing_m": 0.088, "tag_spacing": 0.3},
            "camera": {
                "camera_model": "pinhole-equi",
                "resolution": [512, 512],
                "intrinsics": [190.0, 190.0, 254.9, 256.9],
                "distortion": [0.0034, 0.0007, -0.0021, 0.0002],
                "line_delay_s": 0.0,
                "pixel_noise_std_px": 0.0,
            },
            "imu": {"rate_hz": 200.0, "accel_noise_density": 0.0028, "gyro_noise_density": 0.00016},
            "motion": {"distance_m": 0.6},
            # the real camera's look: a dark frame with the printed grid's X-junctions, lens blur,
            # vignetting toward the 195-deg border, sensor noise and 8-bit JPEG
            "render": {
                "black_dn": 12.0,
                "white_dn": 170.0,
                "blur_sigma_px": 0.7,
                "vignetting": 0.5,
                "noise_std_dn": 1.5,
                "shot_noise_dn": 0.3,
                "jpeg_quality": 90,
                "corner_squares": True,
            },
        }
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1038)
    ap.add_argument("--keep", help="write the rendered folder here and keep it")
    args = ap.parse_args()
    sc = scenario(args.frames)
    rec, truth = simulate(sc, seed=0)
    rec = render_recording(sc, rec, truth, 0)
    with tempfile.TemporaryDirectory() as d:
        ds = Path(args.keep) if args.keep else Path(d) / "ds"
        with Timer() as tr:
            write_asl_folder(rec, ds, truth, overwrite=True)
        print(f"rendered {args.frames} frames in {tr.s:.0f} s (not timed below)", flush=True)
        out = Path(d) / "out"
        cmd = [sys.executable, "-c", PEAK_PROBE, "calibrate", str(ds), "--out", str(out)]
        cmd += ["--camera-model", "pinhole-equi", "--fix", "line_delay_s"]
        with Timer() as t:
            run = subprocess.run(cmd, capture_output=True, text=True, env=os.environ | {"COLUMNS": "200"})
        kb = [int(ln.split()[1]) for ln in run.stderr.splitlines() if ln.startswith("PEAK_KB ")]
        peak = kb[-1] / 1024.0 if kb else float("nan")
        rc = run.returncode
        stages = "; ".join(
            ln.strip() for ln in run.stdout.splitlines() if ln.strip().startswith(("stages:", "detecting"))
        )
        if rc != 0:
            print(run.stdout[-2000:], run.stderr[-2000:], sep="\n")
    met = t.s <= 60.0 and peak <= 500.0
    print(f"fisheye stand-in, {args.frames} images, detect + calibrate (exit {rc}): {t.s:.1f} s wall, "
          f"peak memory {peak:.0f} MB (goal <= 60 s and <= 500 MB: {'met' if met else 'NOT met'}); {stages}")  # fmt: skip


if __name__ == "__main__":
    main()
