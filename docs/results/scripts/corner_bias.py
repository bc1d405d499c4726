"""Bias and spread of AprilGrid corners on rendered views of the printed grid (issue 28).

    python docs/results/scripts/corner_bias.py [--views 12] [pinhole] [fisheye]

For each lens (the 1280x960 pinhole of the detection tests, the 512x512 fisheye stand-in of the
TUM VI camera) and imaging condition, static views of a 6x6 Kalibr AprilGrid with its corner
squares are rendered from random poses and detected with each corner refinement. Printed per
row: the corners found, the median and 95th percentile of the error, the mean offset, the
per-tag scale bias (the mean outward offset of a tag's four corners from its centre: > 0, the
tag looks larger than it is) by tag size in pixels, and the radial bias (offset along the line
from the principal point) by image radius, each with its standard error.
"""

from __future__ import annotations

import argparse

import numpy as np

from graycal.geometry import so3
from graycal.models.camera import make_camera
from graycal.sim.render import RenderOptions, RollingShutterRenderer
from graycal.targets import AprilGrid
from graycal.targets.aprilgrid import AprilGridDetectOptions, detect_aprilgrid
from graycal.targets.texture import aprilgrid_texture

GRID = AprilGrid(6, 6, 0.088, 0.3)
LENSES = {
    "pinhole": (make_camera("pinhole-radial", (700.0, 640.0, 480.0), (0.1, -0.1)), (1280, 960), (0.7, 2.2)),
    "fisheye": (
        make_camera("pinhole-equi", (190.0, 190.0, 254.9, 256.9), (0.0034, 0.0007, -0.0021, 0.0002)),
        (512, 512),
        (0.3, 1.0),
    ),
}
CONDITIONS = {
    "clean": RenderOptions(),
    "blur 1.0, gamma 2.2": RenderOptions(blur_sigma_px=1.0, gamma=2.2),
    "blur 0.7, gamma 0.6": RenderOptions(blur_sigma_px=0.7, gamma=0.6),
    "real look": RenderOptions(
        black_dn=12,
        white_dn=170,
        blur_sigma_px=0.7,
        vignetting=0.5,
        noise_std_dn=1.5,
        shot_noise_dn=0.3,
        jpeg_quality=90,
    ),
}
METHODS = {"x-junction": AprilGridDetectOptions(), "edge-lines": AprilGridDetectOptions(corner_refinement="edge-lines")}


def views(lens: str, render: RenderOptions, n: int, seed: int):
    cam, res, dist = LENSES[lens]
    renderer = RollingShutterRenderer(cam, res, aprilgrid_texture(GRID, 0.0004), render)
    _, p_W = GRID.points_W()
    w, h = GRID.size_m()
    rng = np.random.default_rng(seed)
    for _ in range(n):
        R = np.diag([1.0, -1.0, -1.0]) @ so3.exp(rng.normal(0.0, 1.0, 3) * np.array([0.35, 0.35, 0.7]))
        c = np.array([w / 2, h / 2, 0.0]) + R @ np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), -rng.uniform(*dist)])
        img = renderer.render(lambda t: (np.repeat(R[None], t.size, 0), np.repeat(c[None], t.size, 0)), 0, 0, 0, rng)
        yield img, cam.project((p_W - c) @ R)[0], np.asarray(cam.intrinsics)[-2:]  # principal point


def binned(values, keys, edges) -> str:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (keys >= lo) & (keys < hi)
        if m.sum() >= 8:
            out.append(f"{lo:g}-{hi:g}: {values[m].mean():+.4f} ± {values[m].std() / np.sqrt(m.sum()):.4f} ({m.sum()})")
    return "; ".join(out)


def measure(frames, options) -> str:
    err, off, scale, size, radial, radius = [], [], [], [], [], []
    for img, uv, pp in frames:
        ids, pix = detect_aprilgrid(GRID, img, options)
        d = pix - uv[ids]
        err.append(np.linalg.norm(d, axis=1))
        off.append(d)
        r = uv[ids] - pp
        radius.append(np.linalg.norm(r, axis=1))
        radial.append(np.sum(d * r, axis=1) / np.maximum(radius[-1], 1e-9))
        for tag in np.unique(ids // 4):
            m = ids // 4 == tag
            if m.sum() == 4:
                q = uv[ids[m]]
                out = (q - q.mean(axis=0)) / np.linalg.norm(q - q.mean(axis=0), axis=1, keepdims=True)
                scale.append(np.mean(np.sum(d[m] * out, axis=1)))
                size.append(np.mean(np.linalg.norm(q - np.roll(q, 1, axis=0), axis=1)))
    err, off, radial, radius = map(np.concatenate, (err, off, radial, radius))
    if err.size == 0:
        return "no corners found"
    scale, size = np.array(scale), np.array(size)
    return (
        f"{err.size} corners, median {np.median(err):.4f} px, p95 {np.percentile(err, 95):.4f} px, "
        f"mean offset ({off[:, 0].mean():+.4f}, {off[:, 1].mean():+.4f}) px\n"
        f"    per-tag scale by tag size [px]: {binned(scale, size, [12, 20, 30, 45, 70, 200])}\n"
        f"    radial by image radius [px]: {binned(radial, radius, [0, 80, 150, 200, 260, 400, 800])}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("lens", nargs="*", choices=[[], *LENSES], help="pinhole and/or fisheye (default: both)")
    args = ap.parse_args()
    for lens in args.lens or LENSES:
        for cond, render in CONDITIONS.items():
            frames = list(views(lens, render, args.views, seed=7))
            for method, options in METHODS.items():
                print(f"{lens}, {cond}, {method}: {measure(frames, options)}", flush=True)


if __name__ == "__main__":
    main()
