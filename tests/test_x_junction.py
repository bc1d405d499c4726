"""X-junction corners by point symmetry, the AprilGrid as Kalibr prints it, and the renderer's
imaging effects."""

from __future__ import annotations

import numpy as np

from graycal.geometry import so3
from graycal.models.camera import make_camera
from graycal.sim.render import RenderOptions, RollingShutterRenderer, sensor_image
from graycal.targets import AprilGrid
from graycal.targets.aprilgrid import AprilGridDetectOptions, detect_aprilgrid
from graycal.targets.texture import aprilgrid_texture
from graycal.targets.x_junction import refine_x_junctions


def _junction(centre, angle_rad, x_junction=True, size=41, sub=24, blur=1.0, gamma=1.0):
    """An 8-bit image of a junction at ``centre`` (px): two black quadrants (X) or one (L)
    between lines through it at ``angle_rad`` and ``angle_rad + 1.3``, area-sampled, blurred,
    through a response curve."""
    off = (np.arange(size * sub) + 0.5) / sub - 0.5
    X, Y = np.meshgrid(off - centre[0], off - centre[1])
    a = X * np.cos(angle_rad) + Y * np.sin(angle_rad)
    b = X * np.cos(angle_rad + 1.3) + Y * np.sin(angle_rad + 1.3)
    dark = (a > 0) & (b > 0)
    if x_junction:
        dark |= (a < 0) & (b < 0)
    img = np.where(dark, 0.0, 1.0).reshape(size, sub, size, sub).mean(axis=(1, 3)).astype(np.float32)
    return sensor_image(img, RenderOptions(noise_std_dn=0.0, blur_sigma_px=blur, gamma=gamma), None)


def test_the_centre_of_symmetry_is_found_under_blur_and_a_response_curve():
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(12):
        c = 20.0 + rng.uniform(-0.5, 0.5, 2)
        img = _junction(c, rng.uniform(0, np.pi), blur=1.2, gamma=2.2)
        fit = refine_x_junctions(img, (c + rng.uniform(-0.8, 0.8, 2))[None], np.array([5.0]))
        assert fit.ok[0] and fit.asymmetry[0] < 0.02
        errs.append(np.linalg.norm(fit.uv_px[0] - c))
    # measured: median 0.008 px, max 0.026 px (bilinear reads instead of the spline: 0.017 / 0.037);
    # a blurred edge under this curve moves ~0.5 px
    assert np.median(errs) < 0.012 and max(errs) < 0.04, errs


def test_an_l_junction_or_a_bad_start_is_refused():
    c = np.array([20.3, 19.6])
    fit = refine_x_junctions(_junction(c, 0.4, x_junction=False), c[None], np.array([5.0]))
    assert not fit.ok[0] and fit.asymmetry[0] > 0.3
    fit = refine_x_junctions(_junction(c, 0.4), np.array([[np.nan, 3.0], [20.0, 20.0]]), np.array([5.0, np.nan]))
    assert not fit.ok.any() and np.isnan(fit.uv_px).all()


def test_the_printed_aprilgrid_has_a_square_at_every_lane_crossing():
    t = AprilGrid(3, 4, 0.1, 0.3)
    tex = aprilgrid_texture(t, 0.002)
    p, g = t.pitch_m, 0.3 * 0.1

    def value(x, y):
        col, row = tex.plane_to_pixel(np.array(x), np.array(y))
        return tex.image[int(round(float(row))), int(round(float(col)))]

    for k in range(t.tag_cols + 1):  # squares along the bottom, top and an inner lane
        for j in (0, 2, t.tag_rows):
            assert value(k * p - g / 2, j * p - g / 2) < 0.05
    assert value(0.5 * (p - g), -g / 2) > 0.95  # the lane between two squares is white
    assert value(-g / 2, 0.5 * (p - g)) > 0.95
    plain = aprilgrid_texture(t, 0.002, corner_squares=False)
    col, row = plain.plane_to_pixel(np.array(p - g / 2), np.array(p - g / 2))
    assert plain.image[int(round(float(row))), int(round(float(col)))] > 0.95


def test_imaging_effects_do_what_the_docstring_says():
    flat = np.full((60, 80), 0.5, np.float32)
    base = sensor_image(flat, RenderOptions(noise_std_dn=0.0), None).astype(float)
    assert np.all(base == 125.0)
    vig = sensor_image(flat, RenderOptions(noise_std_dn=0.0, vignetting=0.4), None).astype(float)
    assert vig[30, 40] > 124 and abs(vig[0, 0] - (25 + 200 * 0.5 * 0.6)) <= 1.0
    gam = sensor_image(flat, RenderOptions(noise_std_dn=0.0, gamma=2.0), None).astype(float)
    assert abs(gam[0, 0] - 255 * (125 / 255) ** 0.5) <= 0.5
    rng = np.random.default_rng(1)
    shot = sensor_image(flat, RenderOptions(noise_std_dn=0.0, shot_noise_dn=0.5), rng).astype(float)
    assert abs(shot.std() - np.sqrt(0.5 * 125)) < 0.6
    edge = np.tile(np.repeat(np.float32([0.0, 1.0]), 40), (60, 1))
    jpg = sensor_image(edge, RenderOptions(noise_std_dn=0.0, jpeg_quality=30), None).astype(float)
    raw = sensor_image(edge, RenderOptions(noise_std_dn=0.0), None).astype(float)
    assert 0 < np.abs(jpg - raw).max() < 60  # compressed, and still the same picture


def _scale_bias(options: AprilGridDetectOptions, render: RenderOptions, views=5, seed=4):
    """Per-tag scale bias [px] (mean outward offset of a tag's corners from its centre) and the
    median corner error of rendered views of a printed grid (1280x960, f = 700 px)."""
    cam = make_camera("pinhole-radial", (700.0, 640.0, 480.0), (0.1, -0.1))
    t = AprilGrid(6, 6, 0.088, 0.3)
    renderer = RollingShutterRenderer(cam, (1280, 960), aprilgrid_texture(t, 0.0004), render)
    ids_all, p_W = t.points_W()
    rng = np.random.default_rng(seed)
    scale, errs = [], []
    for _ in range(views):
        R = np.diag([1.0, -1.0, -1.0]) @ so3.exp(rng.normal(0.0, 1.0, 3) * np.array([0.35, 0.35, 0.7]))
        c = np.array([0.31, 0.31, 0.0]) + R @ np.array([0.0, 0.0, -rng.uniform(0.9, 1.8)])
        img = renderer.render(lambda s: (np.repeat(R[None], s.size, 0), np.repeat(c[None], s.size, 0)), 0, 0, 0, rng)
        uv, _ = cam.project((p_W - c) @ R)
        ids, pix = detect_aprilgrid(t, img, options)
        d = pix - uv[ids]
        errs.append(np.linalg.norm(d, axis=1))
        for tag in np.unique(ids // 4):
            m = ids // 4 == tag
            if m.sum() == 4:
                out = uv[ids[m]] - uv[ids[m]].mean(axis=0)
                scale.append(np.mean(np.sum(d[m] * out / np.linalg.norm(out, axis=1, keepdims=True), axis=1)))
    return np.array(scale), np.concatenate(errs)


def test_printed_tags_look_their_true_size_under_blur_and_a_response_curve():
    """Blur and a camera's response curve move a tag's edges (tags of 25-50 px here look
    0.5 px smaller along their edge lines); the centres of symmetry of the corner squares'
    X-junctions do not move."""
    render = RenderOptions(blur_sigma_px=1.0, gamma=2.2, noise_std_dn=2.0)
    scale, errs = _scale_bias(AprilGridDetectOptions(), render)
    assert scale.size > 60
    # measured: scale bias +0.0004 px, median error 0.012 px; edge lines -0.59 px / 0.58 px
    assert abs(scale.mean()) < 0.005 and np.median(errs) < 0.03, (scale.mean(), np.median(errs))
    edge_scale, _ = _scale_bias(AprilGridDetectOptions(corner_refinement="edge-lines"), render, views=2)
    assert edge_scale.mean() < -0.2


def test_a_grid_printed_without_corner_squares_keeps_its_edge_line_corners():
    cam = make_camera("pinhole-radial", (700.0, 640.0, 480.0), (0.1, -0.1))
    t = AprilGrid(6, 6, 0.088, 0.3)
    renderer = RollingShutterRenderer(cam, (1280, 960), aprilgrid_texture(t, 0.0004, corner_squares=False))
    R, c = np.diag([1.0, -1.0, -1.0]), np.array([0.31, 0.31, 1.0])
    img = renderer.render(
        lambda s: (np.repeat(R[None], s.size, 0), np.repeat(c[None], s.size, 0)), 0, 0, 0, np.random.default_rng(0)
    )
    a_ids, a_uv = detect_aprilgrid(t, img)
    e_ids, e_uv = detect_aprilgrid(t, img, AprilGridDetectOptions(corner_refinement="edge-lines"))
    assert a_ids.size > 130 and np.array_equal(a_ids, e_ids) and np.array_equal(a_uv, e_uv)


def test_the_compiled_kernels_equal_their_numpy_twins():
    """Both Gauss-Newton phases (bilinear reads; spline values with bilinear gradients) and the
    asymmetry, compiled against numpy, on a smooth image without symmetry, with corners whose
    reads reach the image border (the spline's mirrored taps)."""
    from scipy import ndimage

    from graycal.targets import x_junction as xj
    from graycal.targets import x_junction_kernels as kernels

    rng = np.random.default_rng(0)
    img = np.cumsum(np.cumsum(rng.normal(0.0, 1.0, (80, 90)), axis=0), axis=1)
    gx, gy = xj.central_differences(img)
    spline = ndimage.spline_filter(img, order=3, mode="mirror")
    u, w = xj._unit_half_disk(9)
    c0 = np.vstack([rng.uniform(15.0, 60.0, (50, 2)), [[3.0, 40.0], [86.0, 2.5]]])
    radius = np.append(rng.uniform(1.5, 6.0, 50), [4.0, 4.0])
    d = radius[:, None, None] * u[None]
    bilinear = lambda x, y: xj._bilinear((img, gx, gy), x, y)
    reads = lambda x, y: xj._reads(spline, gx, gy, x, y)
    compiled = kernels.gauss_newton(img, gx, gy, c0, d, w, radius, 8, 1e-3, False)
    twin = xj._gauss_newton(c0, d, w, radius, bilinear, 8, 1e-3)
    assert np.abs(compiled - c0).max() > 0.5  # the steps moved the corners
    np.testing.assert_allclose(compiled, twin, atol=1e-9)
    compiled_s = kernels.gauss_newton(spline, gx, gy, twin, d, w, radius, 3, 1e-4, True)
    twin_s = xj._gauss_newton(twin, d, w, radius, reads, 3, 1e-4)
    assert np.abs(twin_s - twin).max() > 1e-3
    np.testing.assert_allclose(compiled_s, twin_s, atol=1e-9)
    for values, spline_read, read in (
        (img, False, lambda x, y: bilinear(x, y)[0]),
        (spline, True, lambda x, y: xj._spline_read(spline, x, y)),
    ):
        np.testing.assert_allclose(
            kernels.asymmetry(values, gx, twin_s, d, w, spline_read), xj._asymmetry(twin_s, d, w, read), atol=1e-9
        )


def test_a_frame_whose_corners_were_all_dropped_keeps_them_dropped():
    """Every tag found by aruco but each corner already dropped (NaN) before the X-fit: nothing
    to fit, the frame stays as it is (a real fisheye frame of TUM VI did this)."""
    from graycal.targets import aprilgrid as ag

    img = np.full((120, 160), 128, np.uint8)
    det = ag._FrameDetector(AprilGrid(6, 6, 0.088, 0.3), img, ag.AprilGridDetectOptions())
    found = {3: np.full((4, 2), np.nan), 7: np.full((4, 2), np.nan)}
    out = det.x_junctions(found)
    assert set(out) == {3, 7} and all(np.isnan(q).all() for q in out.values())
