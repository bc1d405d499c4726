"""Compiled kernels of the X-junction fit (``targets/x_junction.py``), corner by corner.

Each kernel has a plain-numpy twin in ``x_junction.py`` that a test holds equal to it (1e-9 px):
:func:`gauss_newton` is ``_gauss_newton`` on ``_bilinear`` reads (``spline=False``) or on
``_reads`` (``spline=True``: the value from the cubic B-spline coefficients, the gradient
bilinear), and :func:`asymmetry` is the asymmetry of the module docstring there.

The spline read is ``scipy.ndimage.map_coordinates(order=3, prefilter=False, mode="mirror")``
restated: the four taps ``floor(x) - 1 .. floor(x) + 2`` per axis with the cubic B-spline's
weights at ``t = x - floor(x)``,

    ((1 - t)³, 3t³ - 6t² + 4, -3t³ + 3t² + 3t + 1, t³) / 6,

a tap outside the coefficients reflected about the first or last one (``-1 -> 1``).
"""

from __future__ import annotations

import numpy as np

from graycal._numba import njit


@njit(cache=True)
def _mirror(i, n):  # pragma: no cover - numba
    if n == 1:
        return 0
    period = 2 * (n - 1)
    i = abs(i) % period
    return period - i if i >= n else i


@njit(cache=True)
def _spline_value(coef, x, y):  # pragma: no cover - numba
    h, wd = coef.shape
    ix, iy = int(np.floor(x)), int(np.floor(y))
    tx, ty = x - ix, y - iy
    wx = (
        (1 - tx) ** 3 / 6.0,
        (3 * tx**3 - 6 * tx**2 + 4) / 6.0,
        (-3 * tx**3 + 3 * tx**2 + 3 * tx + 1) / 6.0,
        tx**3 / 6.0,
    )
    wy = (
        (1 - ty) ** 3 / 6.0,
        (3 * ty**3 - 6 * ty**2 + 4) / 6.0,
        (-3 * ty**3 + 3 * ty**2 + 3 * ty + 1) / 6.0,
        ty**3 / 6.0,
    )
    out = 0.0
    inside = ix >= 1 and iy >= 1 and ix + 2 < wd and iy + 2 < h
    for a in range(4):
        row = iy - 1 + a if inside else _mirror(iy - 1 + a, h)
        s = 0.0
        for b in range(4):
            s += wx[b] * coef[row, ix - 1 + b if inside else _mirror(ix - 1 + b, wd)]
        out += wy[a] * s
    return out


@njit(cache=True)
def _read(values, gx, gy, x, y, spline, with_gradient):  # pragma: no cover - numba
    """The image at ``(x, y)`` (spline or bilinear) and, if asked, its bilinear gradient; the
    bilinear reads clamp the position inside the image as ``_bilinear`` does."""
    h, wd = gx.shape
    xc = min(max(x, 0.0), wd - 1.000001)
    yc = min(max(y, 0.0), h - 1.000001)
    x0, y0 = int(np.floor(xc)), int(np.floor(yc))
    fx, fy = xc - x0, yc - y0
    w00, w01, w10, w11 = (1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy
    if spline:
        i = _spline_value(values, x, y)
    else:
        i = w00 * values[y0, x0] + w01 * values[y0, x0 + 1] + w10 * values[y0 + 1, x0] + w11 * values[y0 + 1, x0 + 1]
    if not with_gradient:
        return i, 0.0, 0.0
    ix = w00 * gx[y0, x0] + w01 * gx[y0, x0 + 1] + w10 * gx[y0 + 1, x0] + w11 * gx[y0 + 1, x0 + 1]
    iy = w00 * gy[y0, x0] + w01 * gy[y0, x0 + 1] + w10 * gy[y0 + 1, x0] + w11 * gy[y0 + 1, x0 + 1]
    return i, ix, iy


@njit(cache=True)
def gauss_newton(values, gx, gy, c0, d, w, radius, iterations, tolerance_px, spline):  # pragma: no cover - numba
    """``_gauss_newton`` from ``c0`` (N, 2): the same steps, corner by corner."""
    N, K = d.shape[0], d.shape[1]
    c = c0.copy()
    for n in range(N):
        for _ in range(iterations):
            sxx = sxy = syy = gxr = gyr = 0.0
            for k in range(K):
                a, ax, ay = _read(values, gx, gy, c[n, 0] + d[n, k, 0], c[n, 1] + d[n, k, 1], spline, True)
                b, bx, by = _read(values, gx, gy, c[n, 0] - d[n, k, 0], c[n, 1] - d[n, k, 1], spline, True)
                r, jx, jy = a - b, ax - bx, ay - by  # I(c + d) - I(c - d) and its derivatives
                sxx += w[k] * jx * jx
                sxy += w[k] * jx * jy
                syy += w[k] * jy * jy
                gxr += w[k] * jx * r
                gyr += w[k] * jy * r
            det = sxx * syy - sxy * sxy
            if not det > 1e-12 * max(sxx * syy, 1e-300):
                break  # the numpy twin's step is 0 here: the corner stays and stops
            sx = -(syy * gxr - sxy * gyr) / det
            sy = -(sxx * gyr - sxy * gxr) / det
            if not (np.isfinite(sx) and np.isfinite(sy)):
                break
            lim = 0.5 * radius[n]
            c[n, 0] += min(max(sx, -lim), lim)
            c[n, 1] += min(max(sy, -lim), lim)
            if abs(sx) < tolerance_px and abs(sy) < tolerance_px:
                break
    return c


@njit(cache=True)
def asymmetry(values, gx, c, d, w, spline):  # pragma: no cover - numba
    """Each corner's asymmetry (``x_junction`` module docstring) at ``c`` (N, 2); ``gx`` only
    lends its shape to the bilinear clamp."""
    N, K = d.shape[0], d.shape[1]
    out = np.empty(N)
    wsum = 0.0
    for k in range(K):
        wsum += w[k]
    for n in range(N):
        a = np.empty(K)
        b = np.empty(K)
        m = 0.0
        for k in range(K):
            a[k] = _read(values, gx, gx, c[n, 0] + d[n, k, 0], c[n, 1] + d[n, k, 1], spline, False)[0]
            b[k] = _read(values, gx, gx, c[n, 0] - d[n, k, 0], c[n, 1] - d[n, k, 1], spline, False)[0]
            m += w[k] * (a[k] + b[k])
        m /= 2.0 * wsum
        e = spread = 0.0
        for k in range(K):
            e += w[k] * (a[k] - b[k]) ** 2
            spread += w[k] * ((a[k] - m) ** 2 + (b[k] - m) ** 2)
        out[n] = e / max(spread, 1e-12)
    return out
