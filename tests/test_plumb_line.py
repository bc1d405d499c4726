"""The frame-wide radial map that straightens the tags' sides before their lines are fitted."""

from __future__ import annotations

import numpy as np

from graycal.models.camera import make_camera
from graycal.targets.plumb_line import RadialMap, fit_radial_map

W = H = 512


def _sides(cam, seed: int, n_tags: int = 40, noise_px: float = 0.03, spread: float = 0.45):
    """Edge points (T, 4, 24, 2) of ``n_tags`` random 100-mm squares 0.3-0.6 m in front of
    ``cam`` (centres up to ``spread`` times the depth off the axis), their sides' 10-90 %
    stretch projected exactly, plus pixel noise."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.1, 0.9, 24)
    out = []
    while len(out) < n_tags:
        centre = np.array([*rng.uniform(-spread, spread, 2), 1.0]) * rng.uniform(0.3, 0.6)
        a = rng.uniform(0, np.pi)
        u, v = 0.05 * np.array([np.cos(a), np.sin(a), 0.0]), 0.05 * np.array([-np.sin(a), np.cos(a), 0.0])
        corners = [centre - u - v, centre + u - v, centre + u + v, centre - u + v]
        pts = np.stack([c0 + s[:, None] * (c1 - c0) for c0, c1 in zip(corners, np.roll(corners, -1, axis=0))])
        uv, ok = cam.project(pts.reshape(-1, 3))
        if ok.all() and (uv > 5).all() and (uv < W - 6).all():
            out.append(uv.reshape(4, 24, 2))
    e = np.array(out)
    return e + rng.normal(0.0, noise_px, e.shape), np.ones(e.shape[:3])


def test_the_map_and_its_inverse_agree():
    """Inside the map's domain (``a r < pi / 2``: for ``a = 1.9`` out to 0.8 of the half-diagonal)."""
    rng = np.random.default_rng(0)
    ang, rad = rng.uniform(0, 2 * np.pi, 200), 0.75 * 0.5 * np.hypot(W, H) * np.sqrt(rng.uniform(0, 1, 200))
    x = 255.5 + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    for a, q, s in ((1.9, -0.2, 0.1), (-0.5, 0.3, 0.0), (0.4, 0.0, -0.05), (0.0, 0.0, 0.0)):
        m = RadialMap(a, q, s, np.array([255.5, 255.5]), 0.5 * np.hypot(W, H))
        np.testing.assert_allclose(m.to_pixels(m.straighten(x)), x, atol=1e-9)


def test_an_equidistant_fisheye_is_recovered_and_its_sides_become_straight():
    """For an equidistant lens ``tan(a r) / a`` with ``a = rho / f`` is exact: the fit finds a
    map equal to it within 1 % over the radii it saw (``a``, ``q`` and ``s`` trade off a little), and
    what is left across each straightened side is the pixel noise."""
    cam = make_camera("pinhole-equi", (190.0, 190.0, 255.5, 255.5), (0.0, 0.0, 0.0, 0.0))
    rho = 0.5 * np.hypot(W, H)
    for seed in range(3):
        e, m = _sides(cam, seed=seed, spread=1.0)
        lens = fit_radial_map(e, m, W, H)
        r = np.linspace(0.02, lens.r_fit, 50)
        exact = RadialMap(rho / 190.0, 0.0, 0.0, lens.o, rho)
        assert lens.r_fit > 0.4 and np.max(np.abs(lens.g(r)[0] / exact.g(r)[0] - 1.0)) < 0.01, (lens.a, lens.q)
        zx, zy, rr = lens.normalised(e)
        rms = np.sqrt(np.mean(lens.residuals_px(zx, zy, rr, m) ** 2))
        rms0 = np.sqrt(np.mean(lens.identity().residuals_px(zx, zy, rr, m) ** 2))
        assert rms < 0.031 and rms0 > 0.045, (rms, rms0)  # the 0.03-px noise left (0.028 measured); 0.057 bent


def test_straight_sides_keep_the_identity():
    """A pinhole without distortion: no map lowers the cost by more than the noise allows, so
    the frame is treated as straight (no curvature fitted to noise)."""
    cam = make_camera("pinhole-radtan", (300.0, 300.0, 255.5, 255.5), (0.0, 0.0, 0.0, 0.0))
    for seed in range(3):
        e, m = _sides(cam, seed=seed)
        lens = fit_radial_map(e, m, W, H)
        assert lens.a == lens.q == lens.s == 0.0, (seed, lens.a, lens.q, lens.s)
