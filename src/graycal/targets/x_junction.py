"""Sub-pixel X-junction corners by point symmetry.

An X-junction (a checkerboard corner; on a printed Kalibr AprilGrid, a tag corner where the
tag's black border touches the black square outside it) is point-symmetric about its centre
``c``: over a neighbourhood ``|d| <= R`` the scene satisfies ``I(c + d) = I(c - d)``. Every
imaging effect that is itself point-symmetric (defocus and motion blur, the pixel's own area)
keeps that symmetry, and so does every point-wise response (gamma, a black level, a gain that
is smooth across the window such as vignetting). The edges of a tag do not: for a blurred edge a
response curve moves the steepest point toward its dark or bright side, which makes edge-based
tags look larger or smaller than they are. The centre of symmetry does not move.

The refinement finds ``c`` minimising

    E(c) = Σ_j w_j (I(c + d_j) - I(c - d_j))²

over offsets ``d_j = R u_j`` on a half-disk of a unit grid (``u`` and ``-u`` are one pair),
``w_j = (1 - |u_j|²)²``, by Gauss-Newton steps ``-(Jᵀ W J)⁻¹ Jᵀ W r`` with
``J_j ≈ ∇I(c + d_j) - ∇I(c - d_j)``. ``I`` is the image smoothed by a Gaussian of
``smoothing_px`` (symmetric, so the centre is kept), read at float64 positions through its
cubic B-spline (``scipy.ndimage``; ``cv2.remap`` rounds positions to 1/32 px, and a bilinear
read's error depends on where a sample falls between pixels, which pairs of symmetric offsets
on one grid do not average out; docs/detection.md measures both). The fixed point ``Jᵀ W r = 0`` is where the symmetric reads agree whatever ``J`` is, so
the gradient only steers: it is read bilinearly from the smoothed image's central differences.

Light that changes across the window (vignetting, uneven illumination) breaks the symmetry
to first order in its gradient. A linear gain field fitted with the centre would remove that,
but its terms are nearly a shift of the centre and double the error where there is no gradient,
while the real fisheye frames have small ones; so it is not fitted (docs/detection.md).

The fit is also a test: ``asymmetry = E / Σ_j w_j ((I(c + d_j) - m)² + (I(c - d_j) - m)²)`` (``m``
the weighted mean of the reads) is about 0 for an X-junction up to noise and about 0.5 or more
for an L-junction (one quadrant of the other colour), so a caller can tell a target printed
without corner squares from one with them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from graycal._numba import HAVE_NUMBA
from graycal.targets import x_junction_kernels as kernels


@dataclass(frozen=True)
class XJunctionOptions:
    grid: int = 9  # unit-grid points per axis over [-1, 1]
    smoothing_px: float = 0.7  # Gaussian sigma applied before the reads
    iterations: int = 8  # at most, on bilinear reads, until a corner's step is below bilinear_tolerance_px
    bilinear_tolerance_px: float = 1e-3
    spline_steps: int = 2  # then on the spline's (0: bilinear reads only, no spline: a quick test)
    tolerance_px: float = 1e-4  # a corner stops its spline steps once its step is smaller
    max_asymmetry: float = 0.15  # above it the corner is no X-junction
    max_shift_fraction: float = 0.5  # a corner may move at most this fraction of its radius


@dataclass(frozen=True, eq=False)
class XJunctionFit:
    uv_px: np.ndarray  # (N, 2) the centres of symmetry
    ok: np.ndarray  # (N,) converged, symmetric and not moved too far
    asymmetry: np.ndarray  # (N,) E over the window's variance (module docstring)
    shift_px: np.ndarray  # (N,) distance from the start


def _unit_half_disk(grid: int) -> tuple[np.ndarray, np.ndarray]:
    """Offsets ``u`` (K, 2) on the unit grid's open disk with ``(u_x, u_y) > 0`` lexicographically
    (one of each pair ``±u``), and their weights ``(1 - |u|²)²``."""
    g = np.linspace(-1.0, 1.0, grid)
    U = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    r2 = (U**2).sum(axis=1)
    half = (U[:, 0] > 1e-12) | ((np.abs(U[:, 0]) <= 1e-12) & (U[:, 1] > 1e-12))
    keep = half & (r2 < 1.0)
    return U[keep], (1.0 - r2[keep]) ** 2


def _bilinear(images: tuple[np.ndarray, ...], x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """Each of ``images`` (H, W) read bilinearly at float64 positions ``x, y`` (clamped inside)."""
    h, w = images[0].shape
    x = np.clip(x, 0.0, w - 1.000001)
    y = np.clip(y, 0.0, h - 1.000001)
    x0, y0 = np.floor(x).astype(np.intp), np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    i00 = y0 * w + x0
    out = []
    for im in images:
        flat = im.ravel()
        a, b = flat[i00], flat[i00 + 1]
        c, d = flat[i00 + w], flat[i00 + w + 1]
        out.append((a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy)
    return out


def _crop_box(shape, uv0: np.ndarray, radius: np.ndarray, smoothing_px: float) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: the corners' bounding box plus their largest radius, the smoothing's
    reach and the spline filter's 8 px (its influence decays 0.27x per px), inside the image."""
    h, wd = shape[:2]
    pad = int(np.ceil(np.max(radius, initial=0.0) + 3.0 * smoothing_px + 8.0))
    return (
        int(max(0, np.floor(uv0[:, 0].min()) - pad)),
        int(max(0, np.floor(uv0[:, 1].min()) - pad)),
        int(min(wd, np.ceil(uv0[:, 0].max()) + pad + 1)),
        int(min(h, np.ceil(uv0[:, 1].max()) + pad + 1)),
    )


def central_differences(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(I(x + 1) - I(x - 1)) / 2`` along x and along y, 0 on the first and last column / row
    (written into uninitialised arrays: a zeroed one costs a page fault per 4 kB here)."""
    gx, gy = np.empty_like(img), np.empty_like(img)
    np.subtract(img[:, 2:], img[:, :-2], out=gx[:, 1:-1])
    np.subtract(img[2:], img[:-2], out=gy[1:-1])
    gx[:, 1:-1] *= 0.5
    gy[1:-1] *= 0.5
    gx[:, [0, -1]] = 0.0
    gy[[0, -1]] = 0.0
    return gx, gy


class JunctionImage:
    """The part of a frame that a set of corners reads (:func:`_crop_box`), smoothed by
    ``smoothing_px``, its central-difference gradient, and its cubic B-spline coefficients,
    computed on first use. A crop made for all of a frame's corners serves every fit of a
    subset of them (:meth:`holds`): only the cost is shared."""

    def __init__(self, gray: np.ndarray, uv0: np.ndarray, radius: np.ndarray, options: XJunctionOptions):
        self.shape = gray.shape[:2]
        self.smoothing_px = options.smoothing_px
        self.box = x0, y0, x1, y1 = _crop_box(self.shape, uv0, radius, options.smoothing_px)
        img = gray[y0:y1, x0:x1].astype(np.float32)
        if options.smoothing_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), options.smoothing_px)
        self.img = img.astype(np.float64)
        self.gx, self.gy = central_differences(self.img)
        self.origin = np.array([x0, y0], float)
        self._spline: np.ndarray | None = None

    @property
    def spline(self) -> np.ndarray:
        if self._spline is None:
            self._spline = ndimage.spline_filter(self.img, order=3, mode="mirror")
        return self._spline

    def holds(self, gray: np.ndarray, uv0: np.ndarray, radius: np.ndarray, options: XJunctionOptions) -> bool:
        """Whether these corners of a frame of this shape, with these options, read inside this crop."""
        if gray.shape[:2] != self.shape or options.smoothing_px != self.smoothing_px:
            return False
        own = _crop_box(self.shape, uv0, radius, options.smoothing_px)
        return self.box[0] <= own[0] and self.box[1] <= own[1] and self.box[2] >= own[2] and self.box[3] >= own[3]


def refine_x_junctions(
    gray: np.ndarray,
    uv0_px: np.ndarray,
    radius_px: np.ndarray,
    options: XJunctionOptions = XJunctionOptions(),
    image: JunctionImage | None = None,
) -> XJunctionFit:
    """Centres of symmetry (module docstring) of the X-junctions near ``uv0_px`` (N, 2), each over
    a disk of ``radius_px`` (N,) that must lie inside the junction's symmetric neighbourhood. A
    start or radius that is not finite (or a radius <= 0) gives ``ok = False`` and NaN. ``image``:
    a crop of ``gray`` prepared for a larger set of the frame's corners, to be shared."""
    uv0 = np.asarray(uv0_px, float).reshape(-1, 2)
    radius = np.broadcast_to(np.asarray(radius_px, float), uv0.shape[:1])
    usable = np.isfinite(uv0).all(axis=1) & np.isfinite(radius) & (radius > 0)
    if not usable.all():
        fit = _refine(gray, uv0[usable], radius[usable], options, image)
        uv, asym, shift = np.full(uv0.shape, np.nan), np.full(usable.size, np.nan), np.full(usable.size, np.nan)
        ok = np.zeros(usable.size, bool)
        uv[usable], ok[usable], asym[usable], shift[usable] = fit.uv_px, fit.ok, fit.asymmetry, fit.shift_px
        return XJunctionFit(uv, ok, asym, shift)
    return _refine(gray, uv0, radius, options, image)


def _refine(gray, uv0: np.ndarray, radius: np.ndarray, options: XJunctionOptions, image) -> XJunctionFit:
    N = uv0.shape[0]
    if N == 0:
        z = np.zeros(0)
        return XJunctionFit(np.zeros((0, 2)), np.zeros(0, bool), z, z)
    h, wd = gray.shape[:2]
    if image is None or not image.holds(gray, uv0, radius, options):
        image = JunctionImage(gray, uv0, radius, options)
    img, gx, gy = image.img, image.gx, image.gy
    spline = image.spline if options.spline_steps > 0 else None
    u, w = _unit_half_disk(options.grid)
    d = radius.reshape(N, 1, 1) * u[None]  # (N, K, 2)
    c = uv0 - image.origin  # in the crop
    # most of the way on bilinear reads (a quarter of the spline's cost), the last steps on the spline's
    if HAVE_NUMBA:
        c = kernels.gauss_newton(img, gx, gy, c, d, w, radius, options.iterations, options.bilinear_tolerance_px, False)
        if spline is not None:
            c = kernels.gauss_newton(spline, gx, gy, c, d, w, radius, options.spline_steps, options.tolerance_px, True)
        asym = kernels.asymmetry(img if spline is None else spline, gx, c, d, w, spline is not None)
    else:
        bilinear = lambda x, y: _bilinear((img, gx, gy), x, y)
        c = _gauss_newton(c, d, w, radius, bilinear, options.iterations, options.bilinear_tolerance_px)
        if spline is None:
            asym = _asymmetry(c, d, w, lambda x, y: bilinear(x, y)[0])
        else:
            reads = lambda x, y: _reads(spline, gx, gy, x, y)
            c = _gauss_newton(c, d, w, radius, reads, options.spline_steps, options.tolerance_px)
            asym = _asymmetry(c, d, w, lambda x, y: _spline_read(spline, x, y))
    c = c + image.origin
    shift = np.linalg.norm(c - uv0, axis=1)
    reach = radius.reshape(N, 1) + 1.0
    inside = np.all((c >= reach) & (c <= np.array([wd - 1.0, h - 1.0]) - reach), axis=1)
    ok = (
        inside
        & np.isfinite(c).all(axis=1)
        & (asym <= options.max_asymmetry)
        & (shift <= options.max_shift_fraction * radius)
    )
    return XJunctionFit(c, ok, asym, shift)


def _asymmetry(c, d, w, read) -> np.ndarray:
    """The asymmetry (module docstring) of each corner ``c`` (N, 2) with the image ``read(x, y)``."""
    a, b = (read(c[:, None, 0] + s * d[..., 0], c[:, None, 1] + s * d[..., 1]) for s in (1.0, -1.0))
    m = (w * (a + b)).sum(axis=1, keepdims=True) / (2.0 * w.sum())
    spread = (w * ((a - m) ** 2 + (b - m) ** 2)).sum(axis=1)
    return (w * (a - b) ** 2).sum(axis=1) / np.maximum(spread, 1e-12)


def _gauss_newton(c, d, w, radius, read, iterations: int, tolerance_px: float) -> np.ndarray:
    """Gauss-Newton steps on ``E`` (module docstring) from ``c`` (N, 2) with the image and its
    gradient from ``read(x, y) -> (I, I_x, I_y)``; a corner stops once its step is below
    ``tolerance_px``, and no step is longer than half its radius."""
    c = c.copy()
    active = np.arange(c.shape[0])
    for _ in range(iterations):
        ca, da = c[active], d[active]
        (a, ax, ay), (b, bx, by) = (
            read(ca[:, None, 0] + s * da[..., 0], ca[:, None, 1] + s * da[..., 1]) for s in (1.0, -1.0)
        )
        jx, jy, r = ax - bx, ay - by, a - b
        sxx, sxy, syy = (w * jx * jx).sum(axis=1), (w * jx * jy).sum(axis=1), (w * jy * jy).sum(axis=1)
        gxr, gyr = (w * jx * r).sum(axis=1), (w * jy * r).sum(axis=1)
        det = sxx * syy - sxy * sxy
        ok = det > 1e-12 * np.maximum(sxx * syy, 1e-300)
        det = np.where(ok, det, 1.0)
        step = np.stack([-(syy * gxr - sxy * gyr) / det, -(sxx * gyr - sxy * gxr) / det], axis=1)
        step = np.where(ok[:, None] & np.isfinite(step), step, 0.0)
        lim = 0.5 * radius[active, None]
        c[active] = ca + np.clip(step, -lim, lim)
        active = active[np.any(np.abs(step) >= tolerance_px, axis=1)]
        if active.size == 0:
            break
    return c


def _spline_read(spline: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The image whose cubic B-spline coefficients are ``spline`` at positions ``x, y``."""
    return ndimage.map_coordinates(spline, [y.ravel(), x.ravel()], order=3, prefilter=False, mode="mirror").reshape(
        x.shape
    )


def _reads(spline, gx, gy, x, y):
    """The image (spline) and its gradient (bilinear) at ``x, y``."""
    return (_spline_read(spline, x, y), *_bilinear((gx, gy), x, y))
