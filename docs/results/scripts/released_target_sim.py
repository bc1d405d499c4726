"""Does releasing the target's corners recover the lens where the printed target is not the
specified one? Simulated corners of the fisheye stand-in (benchmarks/bench_fisheye.py's camera,
corner level, Gaussian pixel noise) projected from a target deformed as TUM VI's printed grid
was measured to be (docs/results/tumvi-target-points.csv), labelled with the nominal points as a
detector labels them; and from a flat target. Each recording calibrated cameras only with the
target nominal and with the default (``auto``) release.

    PYTHONPATH=src python docs/results/scripts/released_target_sim.py [--seeds 4] [--frames 600]

Prints per run: the focal length's error in its 1-sigma, the model difference to the truth
(< 60 / < 90 deg), the release test's statistic, and the halves' rms z (first and second half).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
from pathlib import Path

import numpy as np

import graycal.sim.simulate as sim
from graycal.data.recording import CameraStream, CornerObservations
from graycal.estimate.cameras_only import CamerasOnlyOptions, calibrate_cameras
from graycal.estimate.released_target import TargetReleaseOptions
from graycal.evaluate.model_difference import model_difference_px

HERE = Path(__file__).resolve().parent
POINTS = np.loadtxt(HERE.parent / "tumvi-target-points.csv", delimiter=",", skiprows=1)


def scenario(frames: int, noise_px: float):
    import sys

    sys.path.insert(0, str(HERE.parents[2] / "benchmarks"))
    from bench_fisheye import scenario as fisheye_stand_in

    sc = fisheye_stand_in(frames)
    return dc.replace(sc, camera=dc.replace(sc.camera, pixel_noise_std_px=noise_px), render=None)


def simulate_deformed(sc, seed: int, deformed: bool):
    """The recording, its corners projected from the deformed target (``deformed``) and
    labelled with the nominal points."""
    original = sim.simulate_corners
    offsets = {int(i): p - q for i, p, q in zip(POINTS[:, 0], POINTS[:, 1:4], POINTS[:, 4:7])}

    def corners(traj, cam, t, ids, p_W, noise, rng):
        d = np.array([offsets.get(int(i), np.zeros(3)) for i in ids]) if deformed else 0.0
        o = original(traj, cam, t, ids, p_W + d, noise, rng)
        nominal = p_W[np.searchsorted(ids, o.corner_id)]
        return CornerObservations.from_frame_index(o.n_frames, o.frame_index(), o.corner_id, o.uv_px, nominal)

    sim.simulate_corners = corners
    try:
        return sim.simulate(sc, seed=seed)
    finally:
        sim.simulate_corners = original


def calibrate(stream: CameraStream, mode: str):
    opts = CamerasOnlyOptions(target=TargetReleaseOptions(mode=mode))
    res = calibrate_cameras({"cam0": stream}, {"cam0": "pinhole-equi"}, opts, corners_per_tag=4)
    c, s = res.calibration.cameras["cam0"], res.calibration.camera_std["cam0"]
    return np.r_[c.intrinsics, c.distortion], np.r_[s.intrinsics, s.distortion], res.diagnostics.target_points


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--noise", type=float, default=0.02)
    args = ap.parse_args()
    sc = scenario(args.frames, args.noise)
    print(
        "| target | seed | mode | fx error / 1-sigma | diff. to truth < 60 / < 90 deg [px] | released (statistic / threshold) | halves rms z |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for deformed in (True, False):
        for seed in range(1, args.seeds + 1):
            rec, truth = simulate_deformed(sc, seed, deformed)
            t = truth.cameras["cam0"]
            true = ("pinhole-equi", t.intrinsics, t.distortion)
            stream = rec.cameras["cam0"]
            n = stream.corners.n_frames
            for mode in ("nominal", "auto"):
                p, sd, tp = calibrate(stream, mode)
                model = ("pinhole-equi", p[:4], p[4:])
                d = [model_difference_px(model, true, t.resolution, a) for a in (60.0, 90.0)]
                halves = [calibrate(stream.frames(k), mode)[:2] for k in (np.arange(n // 2), np.arange(n // 2, n))]
                z = (halves[1][0] - halves[0][0]) / np.hypot(halves[0][1], halves[1][1])
                rel = (
                    "-"
                    if tp is None or tp.mode == "nominal"
                    else f"{'yes' if tp.released else 'no'} ({tp.statistic:.0f} / {tp.threshold:.0f})"
                )
                print(
                    f"| {'TUM VI deformation' if deformed else 'flat'} | {seed} | {mode} | "
                    f"{(p[0] - t.intrinsics[0]) / sd[0]:+.2f} | {d[0]:.3f} / {d[1]:.3f} | {rel} | "
                    f"{np.sqrt(np.mean(z[np.isfinite(z)] ** 2)):.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
