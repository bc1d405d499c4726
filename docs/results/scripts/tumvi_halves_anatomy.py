"""Why do the two halves of the real TUM VI fisheye recording disagree beyond their 1-sigma?

    PYTHONPATH=src python docs/results/scripts/tumvi_halves_anatomy.py [--data DIR] [--seeds 3]
        [--skip real,twin,corners]

Three experiments, each calibrating cameras only with the default options (what
``graycal calibrate-cameras`` runs) and printing, per split of the frames into two sets, both
sets' focal length and principal point with their 1-sigma, the model difference to the official
calibration (< 60 / < 90 deg) and the rms and largest z of the eight lens parameters:

1. **real**: the 1038 real frames split by time (halves; alternating 3-s and 6-s blocks) and by
   view (the median of the target's tilt; of the camera's angular speed).
2. **twin**: the real trajectory rendered. Every real frame's pose (PnP with the fitted lens on
   the released target points) is rendered with the fitted lens as an equidistant fisheye, a
   flat as-printed AprilGrid and the real camera's look (the benchmark stand-in's:
   benchmarks/bench_fisheye.py), motion blur from the neighbouring frames' velocity over
   ``--exposure-ms``; detected by graycal's detector and split into halves, the target held
   (default) and released.
3. **corners**: corner-level replays of the same poses (Gaussian noise ``--noise-px``, seeds): the
   flat target or the measured print (docs/results/tumvi-target-points.csv); an equidistant lens
   or the same lens with a decentering ``DECENTERING`` (radial-tangential ``p1, p2`` applied to
   the equidistant image coordinate ``m``: ``m + (2 p1 x y + p2 (r² + 2x²), p1 (r² + 2y²) + 2 p2 x y)``),
   always fitted as equidistant.

Needs the ``tumvi-calib-imu1-cam1`` folder of ../shared/data (detection is cached under
``GRAYCAL_CACHE_DIR`` or ``~/.cache/graycal``); about 15 minutes on two cores.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from graycal.data.readers import read_dataset
from graycal.data.recording import CameraStream, CornerObservations
from graycal.estimate.cameras_only import CamerasOnlyOptions, calibrate_cameras
from graycal.estimate.filter.motion_init import pnp_pose
from graycal.estimate.released_target import TargetReleaseOptions, released_points_of
from graycal.evaluate.model_difference import model_difference_px
from graycal.geometry import so3
from graycal.models.camera import make_camera
from graycal.models.target import AprilGrid
from graycal.sim.render import RenderOptions, RollingShutterRenderer
from graycal.targets.texture import aprilgrid_texture
from graycal.workflow import detect_all

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[3] / "shared" / "data" / "tumvi-calib-imu1-cam1"
OFFICIAL = ("pinhole-equi", [190.4424, 190.4344, 252.5995, 254.9172], [0.003400, 0.001766, -0.002663, 0.000330])
DECENTERING = (7e-4, 3e-4)  # p1, p2 an equidistant + decentering fit of the real frames estimated
LOOK = RenderOptions(
    black_dn=12.0,
    white_dn=170.0,
    blur_sigma_px=0.7,
    vignetting=0.5,
    noise_std_dn=1.5,
    shot_noise_dn=0.3,
    jpeg_quality=90,
)
CAM = "cam1"


def calibrate(s: CameraStream, mode: str = "auto"):
    options = CamerasOnlyOptions(target=TargetReleaseOptions(mode=mode))
    return calibrate_cameras({CAM: s}, {CAM: "pinhole-equi"}, options, corners_per_tag=4)


def lens_of(result) -> tuple[np.ndarray, np.ndarray]:
    c, sd = result.calibration.cameras[CAM], result.calibration.camera_std[CAM]
    return np.r_[c.intrinsics, c.distortion], np.r_[sd.intrinsics, sd.distortion]


def compare(label: str, s: CameraStream, sets: list[np.ndarray], mode: str = "auto") -> float:
    """Calibrate both frame sets, print them and their z; the rms z."""
    fits = []
    for name, keep in zip("AB", sets):
        r = calibrate(s.frames(keep), mode)
        p, sd = lens_of(r)
        a = ("pinhole-equi", p[:4], p[4:])
        md = [model_difference_px(a, OFFICIAL, s.resolution, ang) for ang in (60.0, 90.0)]
        tp = r.calibration.diagnostics.target_points
        print(
            f"  {label} {name}: {keep.size} frames, fx {p[0]:.3f} ± {sd[0]:.3f}, cx, cy {p[2]:.3f}, {p[3]:.3f} "
            f"± {sd[2]:.3f}, {sd[3]:.3f}; to the official {md[0]:.3f} / {md[1]:.3f} px; "
            f"target {'released' if tp.released else 'held'}",
            flush=True,
        )
        fits.append((p, sd))
    z = (fits[1][0] - fits[0][0]) / np.hypot(fits[0][1], fits[1][1])
    rms = float(np.sqrt(np.mean(z**2)))
    print(f"  {label}: rms z {rms:.2f}, max |z| {np.abs(z).max():.2f}, z {np.array2string(z, precision=2)}", flush=True)
    return rms


def halves(n: int) -> list[np.ndarray]:
    return [np.arange(n // 2), np.arange(n // 2, n)]


def frame_poses(s: CameraStream, lens: np.ndarray, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``R_W_C``, ``c_W`` and a found-flag per frame: PnP with ``lens`` on the released points."""
    cam = make_camera("pinhole-equi", lens[:4], lens[4:])
    lookup = dict(zip(points.ids.tolist(), points.points_m)) if points is not None else {}
    o, n = s.corners, s.corners.n_frames
    R_W_C, c_W, ok = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros(n, bool)
    for k in range(n):
        ids, uv, p = o.frame(k)
        p = np.array([lookup.get(int(i), q) for i, q in zip(ids, p)]) if len(ids) else p
        res = pnp_pose(cam, p, uv) if len(ids) >= 8 else None
        if res is not None:
            R_W_C[k], c_W[k], ok[k] = res[0].T, -res[0].T @ res[1], True
    return R_W_C, c_W, ok


def view_statistics(R_W_C, c_W, ok, t_s) -> dict[str, np.ndarray]:
    """Per frame: the target's tilt [deg] (its normal against the optical axis) and the camera's
    angular speed [deg/s] from its neighbours (NaN where a pose is missing)."""
    tilt = np.where(ok, np.degrees(np.arccos(np.clip(np.abs(R_W_C[:, 2, 2]), 0.0, 1.0))), np.nan)
    speed = np.full(t_s.size, np.nan)
    for k in range(1, t_s.size - 1):
        if ok[k - 1] and ok[k + 1]:
            angle = np.linalg.norm(so3.log(R_W_C[k - 1].T @ R_W_C[k + 1]))
            speed[k] = np.degrees(angle) / (t_s[k + 1] - t_s[k - 1])
    return {"tilt": tilt, "speed": speed}


def median_split(v: np.ndarray) -> list[np.ndarray]:
    med = np.nanmedian(v)
    v = np.where(np.isfinite(v), v, med)
    return [np.flatnonzero(v <= med), np.flatnonzero(v > med)]


def real_splits(s: CameraStream, views: dict[str, np.ndarray]) -> None:
    print("1. the real frames", flush=True)
    n, t = s.corners.n_frames, s.t_s - s.t_s[0]
    compare("halves", s, halves(n))
    for block in (3.0, 6.0):
        k = np.floor(t / block).astype(int)
        compare(f"alternating {block:g}-s blocks", s, [np.flatnonzero(k % 2 == 0), np.flatnonzero(k % 2 == 1)])
    for name, v in views.items():
        first, second = (np.nanmedian(v[h]) for h in halves(n))
        print(f"  {name}: median {first:.1f} in the first half, {second:.1f} in the second", flush=True)
        compare(f"{name} below / above its median", s, median_split(v))


def twin(s: CameraStream, lens, poses, exposure_s: float, root: Path) -> None:
    """Render the real trajectory (module docstring, 2.), detect it as a user's folder, halves."""
    print("2. the rendered twin of the real trajectory", flush=True)
    R_W_C, c_W, ok = poses
    cam = make_camera("pinhole-equi", lens[:4], lens[4:])
    look = replace(LOOK, exposure_s=exposure_s, exposure_samples=5 if exposure_s > 0 else 3)
    renderer = RollingShutterRenderer(cam, s.resolution, aprilgrid_texture(AprilGrid(6, 6, 0.088, 0.3), 0.0004), look)
    folder = root / "mav0" / CAM
    (folder / "data").mkdir(parents=True)
    (root / "target.yaml").write_text(
        "target_type: aprilgrid\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n"
    )
    rng, rows, t = np.random.default_rng(1), ["#timestamp [ns],filename"], s.t_s
    for k in np.flatnonzero(ok):
        a = k - 1 if k > 0 and ok[k - 1] else k
        b = k + 1 if k + 1 < t.size and ok[k + 1] else k
        dt = max(t[b] - t[a], 1e-9)
        w, v = so3.log(R_W_C[a].T @ R_W_C[b]) / dt, (c_W[b] - c_W[a]) / dt

        def pose(tr, k=k, w=w, v=v):
            return R_W_C[k][None] @ so3.exp(tr[:, None] * w[None]), c_W[k][None] + tr[:, None] * v[None]

        ns = int(round((t[k] - t[0]) * 1e9)) + 10**18
        cv2.imwrite(str(folder / "data" / f"{ns}.png"), renderer.render(pose, 0.0, 0.0, 0.0, rng))
        rows.append(f"{ns},{ns}.png")
    (folder / "data.csv").write_text("\n".join(rows) + "\n")
    rec = read_dataset(root, None, require_imu=False)
    rec, _, _ = detect_all(rec, [CAM], 2, lambda *_a, **_k: None, None)
    rendered = rec.cameras[CAM]
    print(f"  {rendered.corners.n_frames} frames rendered, truth fx {lens[0]:.3f}, cx, cy {lens[2]:.3f}, {lens[3]:.3f}")
    for mode in ("auto", "released"):
        compare(f"twin halves, target {mode}", rendered, halves(rendered.corners.n_frames), mode)


def decentred(uv: np.ndarray, lens: np.ndarray, p1: float, p2: float) -> np.ndarray:
    """``uv`` of the equidistant lens with the decentering of the module docstring added."""
    f, c = lens[:2], lens[2:4]
    x, y = ((uv - c) / f).T
    r2 = x * x + y * y
    m = np.stack([x + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], -1)
    return c + f * m


def corner_replays(s: CameraStream, lens, poses, seeds: int, noise_px: float) -> None:
    print("3. corner-level replays of the real poses", flush=True)
    R_W_C, c_W, ok = poses
    cam = make_camera("pinhole-equi", lens[:4], lens[4:])
    table = np.loadtxt(HERE.parent / "tumvi-target-points.csv", delimiter=",", skiprows=1)
    printed = {int(i): p for i, p in zip(table[:, 0], table[:, 1:4])}
    o = s.corners
    for shape in ("flat", "printed"):
        for decentering in ((0.0, 0.0), DECENTERING):
            zs = []
            for seed in range(1, seeds + 1):
                rng = np.random.default_rng(seed)
                uv_all = np.array(o.uv_px, float)
                for k in np.flatnonzero(ok):
                    a, b = o.offsets[k], o.offsets[k + 1]
                    ids, _, p = o.frame(k)
                    if shape == "printed":
                        p = np.array([printed.get(int(i), q) for i, q in zip(ids, p)])
                    uv = decentred(cam.project((p - c_W[k]) @ R_W_C[k])[0], lens, *decentering)
                    uv_all[a:b] = uv + rng.normal(0.0, noise_px, uv.shape)
                keep = np.flatnonzero(ok)
                sim = CameraStream(s.name, s.t_s, None, _with_uv(o, uv_all), s.resolution, s.camera_model, None).frames(
                    keep
                )
                label = f"{shape} target, decentering {decentering}, seed {seed}"
                zs.append(compare(label, sim, halves(keep.size)))
            print(f"  {shape} target, decentering {decentering}: rms z over seeds {np.round(zs, 2)}", flush=True)


def _with_uv(o: CornerObservations, uv: np.ndarray) -> CornerObservations:
    return CornerObservations.from_frame_index(o.n_frames, o.frame_index(), o.corner_id, uv, o.p_W_m)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--noise-px", type=float, default=0.02)
    ap.add_argument("--exposure-ms", type=float, default=0.0)
    ap.add_argument("--skip", default="", help="comma-separated: real, twin, corners")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    cache = Path(os.environ.get("GRAYCAL_CACHE_DIR", Path.home() / ".cache" / "graycal"))
    rec = read_dataset(args.data, None, require_imu=False)
    rec, _, _ = detect_all(rec, [CAM], 2, lambda *_a, **_k: None, cache)
    s = rec.cameras[CAM]
    full = calibrate(s)
    lens, _ = lens_of(full)
    poses = frame_poses(s, lens, released_points_of(full.calibration))
    print(
        f"the whole recording: fx {lens[0]:.3f}, cx, cy {lens[2]:.3f}, {lens[3]:.3f}; {poses[2].sum()} poses",
        flush=True,
    )
    if "real" not in skip:
        real_splits(s, view_statistics(*poses, s.t_s))
    if "twin" not in skip:
        with tempfile.TemporaryDirectory() as tmp:
            twin(s, lens, poses, args.exposure_ms * 1e-3, Path(tmp))
    if "corners" not in skip:
        corner_replays(s, lens, poses, args.seeds, args.noise_px)


if __name__ == "__main__":
    main()
