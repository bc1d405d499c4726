"""A frame's lens curvature from the straightness of the tags' sides (the plumb-line method).

A lens maps a tag's straight sides to curves. Under an equidistant fisheye of 190 px focal
length a 30-px side bows by a few tenths of a pixel, and the intersection of straight lines
fitted to the edge points sits outside the true corner, more so with the distance from the
image centre; that bias does not average out over frames (docs/detection.md, "Numbers behind
the detector's design"). A parabola per side removes the
bias but extrapolates to the corner and nearly doubles the corner noise. Instead a radial map
with three parameters per frame, fitted to *all* the frame's sides, straightens them first:

- pixels are normalised about the image centre ``o`` by the half-diagonal ``rho``:
  ``z = (x - o) / rho``, ``r = |z|``;
- the radial map ``r_u = g(r) = T_a(r) + (q + s r^2) r^5`` sends ``z`` to ``z_u = z g(r) / r``,
  with ``T_a(r) = tan(a r) / a`` for ``a > 0`` (barrel; exact for an equidistant lens with
  ``a = rho / f`` and ``q = s = 0``), ``tanh(|a| r) / |a|`` for ``a < 0`` (pincushion) and ``r``
  for ``a = 0``. ``q`` takes the sign change of an ordinary lens (``k1 > 0``, ``k2 < 0``:
  pincushion at the centre, barrel at the border), which ``a`` alone cannot: the border sides
  of such a frame then pulled ``a`` away from what the central ones needed. ``s`` follows a
  strong barrel lens to its border (EuRoC-like ``k1 = -0.28, k2 = 0.07``: the corners beyond
  350 px from the centre were 0.064 px inside the true ones with ``(a, q)``, 0.020 with
  ``(a, q, s)``);
- ``(p, q, s)``, ``p = a |a|`` (the bow grows with ``a^2``, so the residuals are nearly linear
  in ``p``), minimise the squared distances of all edge points from their side's straight line
  in ``z_u``, each distance taken back to image pixels through the map's local Jacobian
  (:meth:`RadialMap.residuals_px`; in ``z_u`` itself the map's magnification would favour the
  map that shrinks the points, and its anisotropy biased a one-parameter ``a`` low by 12 % when
  tried). Gauss-Newton from zero (forward differences; at most 5 steps, ending when the cost
  falls by less than 1e-4 of itself), halving a step that does not lower the cost or that
  leaves the map's domain (``a r < 0.98 pi / 2`` and ``g' > 0`` out to 1.1 times the largest
  edge point's radius);
- the map is kept only if it lowers the cost by more than 30 of the straight fit's residual
  variances (a 5-sigma change for three parameters); otherwise the frame is treated as
  straight;
- a side whose ``lambda_min / lambda_max`` (its points' scatter across over along it) before
  straightening is over 30 times the frame's median is left out of the fit: its points strayed
  onto another edge (such sides are far beyond the threshold, a real bow well below it).

The lines are then fitted to ``z_u`` and their intersections mapped back (:meth:`to_pixels`,
Newton on ``g(r) = r_u``). A tag found later (predicted from the grid) that reaches beyond 1.1
times the largest radius the map was fitted on is fitted with straight lines, as before. What
three parameters leave (another lens family, the principal point away from the image centre)
is a small part of an already small bow.
"""

from __future__ import annotations

import numpy as np

_MAX_ANGLE = 0.98 * np.pi / 2
_OUTLIER_RATIO = 30.0
_KEEP_CHI2 = 30.0


class RadialMap:
    """``z <-> z_u`` of the module docstring for ``(a, q, s)`` about centre ``o`` [px], scale
    ``rho`` [px]; ``r_fit``: the largest normalised radius of the points it was fitted to."""

    def __init__(self, a: float, q: float, s: float, o: np.ndarray, rho: float, r_fit: float = np.inf):
        self.a, self.q, self.s = float(a), float(q), float(s)
        self.o, self.rho, self.r_fit = np.asarray(o, dtype=float), float(rho), float(r_fit)

    def identity(self) -> RadialMap:
        return RadialMap(0.0, 0.0, 0.0, self.o, self.rho)

    def covers(self, x_px: np.ndarray) -> np.ndarray:
        """Per leading index of ``x_px`` (T, ..., 2): every point within 1.1 times the fitted
        radius (beyond it the polynomial is an extrapolation and ``tan`` may near its pole)."""
        r = np.linalg.norm((x_px - self.o) / self.rho, axis=-1)
        return (r <= 1.1 * self.r_fit).reshape(r.shape[0], -1).all(axis=1)

    def g(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``g(r)`` and ``g'(r)``."""
        a = self.a
        if a > 0:
            t = np.tan(a * r)
            tv, ts = t / a, 1.0 + t * t
        elif a < 0:
            t = np.tanh(-a * r)
            tv, ts = t / -a, 1.0 - t * t
        else:
            tv, ts = r, np.ones_like(r)
        r2 = r * r
        r4 = r2 * r2
        return tv + (self.q + self.s * r2) * r4 * r, ts + (5.0 * self.q + 7.0 * self.s * r2) * r4

    def valid(self, r_max: float) -> bool:
        """The map is one-to-one up to 1.1 times radius ``r_max`` (and ``tan`` short of its pole)."""
        if self.a * 1.1 * r_max >= _MAX_ANGLE:
            return False
        return bool(np.all(self.g(np.linspace(0.0, 1.1 * r_max, 64))[1] > 0.05))

    def straighten(self, x_px: np.ndarray) -> np.ndarray:
        """Pixels ``(..., 2)`` -> ``z_u`` (normalised, straightened)."""
        z = (x_px - self.o) / self.rho
        r = np.maximum(np.linalg.norm(z, axis=-1), 1e-12)
        return z * (self.g(r)[0] / r)[..., None]

    def to_pixels(self, z_u: np.ndarray) -> np.ndarray:
        """``z_u (..., 2)`` -> pixels (the inverse of :meth:`straighten`): Newton on ``g(r) = r_u``,
        8 steps from ``T_a^{-1}(r_u)`` (``atan(a r_u) / a``, ``atanh``, or ``r_u``), the inverse
        without the polynomial, a small term where the map was fitted."""
        r_u = np.maximum(np.linalg.norm(z_u, axis=-1), 1e-12)
        a = self.a
        if a > 0:
            r = np.arctan(a * r_u) / a
        elif a < 0:
            r = np.arctanh(np.minimum(-a * r_u, 1.0 - 1e-9)) / -a
        else:
            r = r_u.copy()
        for _ in range(8):
            gv, gs = self.g(r)
            r = r - (gv - r_u) / gs
        return self.o + self.rho * z_u * (r / r_u)[..., None]

    def normalised(self, x_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``z = (x - o) / rho`` of pixels ``(..., 2)`` as its components and ``r = |z|``."""
        zx, zy = (x_px[..., 0] - self.o[0]) / self.rho, (x_px[..., 1] - self.o[1]) / self.rho
        return zx, zy, np.maximum(np.hypot(zx, zy), 1e-12)

    def residuals_px(self, zx: np.ndarray, zy: np.ndarray, r: np.ndarray, m: np.ndarray) -> np.ndarray:
        """Each edge point's distance [px] (..., n) from its side's straight line in ``z_u``,
        taken back to the image to first order: a residual ``rho (z_u - c) . nu`` across the line
        of normal ``nu`` is ``|J^T nu|`` times the image distance, ``J = h I + (g' - h) r_hat
        r_hat^T`` the map's Jacobian (``h = g / r``); zero where ``m`` is 0. The points are
        given by :meth:`normalised`."""
        gv, slope = self.g(r)
        h = gv / r
        ux, uy = zx * h, zy * h
        (cx, cy), theta, _ = _tls(ux, uy, m)
        qx, qy = (ux - cx[..., None]) * m, (uy - cy[..., None]) * m
        theta = theta[..., None]
        nx, ny = -np.sin(theta), np.cos(theta)
        res = qx * nx + qy * ny
        radial = (slope - h) * (zx * nx + zy * ny) / r
        jx, jy = h * nx + radial * zx / r, h * ny + radial * zy / r
        return self.rho * res / np.hypot(jx, jy)


def _tls(x: np.ndarray, y: np.ndarray, m: np.ndarray):
    """Total-least-squares line of points ``(x, y)`` (..., n) with weights ``m`` (0 or 1): its
    centroid ``(c_x, c_y)``, the angle ``theta`` of its direction (the principal axis of the
    scatter: ``theta = atan2(2 s_xy, s_xx - s_yy) / 2``) and ``lambda_min / lambda_max`` of the
    scatter, each (...)."""
    count = np.maximum(m.sum(axis=-1), 1.0)
    cx, cy = (m * x).sum(-1) / count, (m * y).sum(-1) / count
    qx, qy = (x - cx[..., None]) * m, (y - cy[..., None]) * m
    sxx, syy, sxy = (qx * qx).sum(-1), (qy * qy).sum(-1), (qx * qy).sum(-1)
    half_tr, diff = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
    ratio = (half_tr - diff) / np.maximum(half_tr + diff, 1e-300)
    return (cx, cy), 0.5 * np.arctan2(2.0 * sxy, sxx - syy), ratio


def side_lines(z: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_tls` of each side's points ``z`` (..., n, 2): centroid ``c`` (..., 2), unit
    direction ``d`` (..., 2) and ``lambda_min / lambda_max``."""
    (cx, cy), theta, ratio = _tls(z[..., 0], z[..., 1], m)
    return np.stack([cx, cy], axis=-1), np.stack([np.cos(theta), np.sin(theta)], axis=-1), ratio


def fit_radial_map(e_px: np.ndarray, m: np.ndarray, width: int, height: int, iterations: int = 5) -> RadialMap:
    """The frame's :class:`RadialMap` from the edge points ``e_px`` (T, 4, n, 2) of its tags'
    sides (weights ``m`` (T, 4, n); sides with fewer than 5 points are left out); the straight
    map where the data do not call for another (module docstring)."""
    o = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    rho = 0.5 * float(np.hypot(width, height))
    straight = RadialMap(0.0, 0.0, 0.0, o, rho)
    use = m.sum(axis=-1) >= 5
    if use.sum() < 8:
        return straight
    e, w = e_px[use], m[use]
    r0 = side_lines((e - o) / rho, w)[2]
    keep = r0 <= _OUTLIER_RATIO * np.median(r0)
    e, w = e[keep], w[keep]
    r_max = float(np.max(np.linalg.norm((e - o) / rho, axis=-1)))

    def make(x):
        return RadialMap(np.sign(x[0]) * np.sqrt(abs(x[0])), x[1], x[2], o, rho, r_max)

    zx, zy, r = straight.normalised(e)

    def resid(x):
        return make(x).residuals_px(zx, zy, r, w).ravel()

    x = np.zeros(3)
    f = resid(x)
    cost0 = cost = float(f @ f)
    dof = max(float(w.sum()) - 2.0 * w.shape[0] - 3.0, 1.0)
    for _ in range(iterations):
        J = np.stack([(resid(x + dx) - f) / 1e-4 for dx in np.eye(x.size) * 1e-4], axis=1)
        step = -np.linalg.lstsq(J, f, rcond=None)[0]
        for _ in range(8):
            xn = x + step
            if make(xn).valid(r_max):
                fn = resid(xn)
                cn = float(fn @ fn)
                if cn < cost:
                    break
            step = 0.5 * step
        else:
            break
        done = cost - cn < 1e-4 * cost
        x, f, cost = xn, fn, cn
        if done:
            break
    if cost0 - cost <= _KEEP_CHI2 * cost0 / dof:
        return straight
    return make(x)
