"""Compiled kernels of the corner residuals and their local derivatives (``corner_set``).

The refinement evaluates every corner's geometry about 50 times per run (residuals, trial
steps, Jacobians); in numpy that is a dozen temporaries of shape (N, 3, 3) per call for N ≈ 2·10⁵
corners on EuRoC. These loops do the same per corner in scalars. ``CornerSet`` keeps the numpy
expressions as the twin (``GRAYCAL_NO_NUMBA=1``, and the tests compare the two).

With the spline weights ``w_j``, ``w'_j`` of segment ``i`` at the corner's row time ``t``
(``bspline``: ``w_j = Σ_m P[j, m] u^m``, ``w'_j = Σ_m m P[j, m] u^(m-1) / h``):

    r = Σ_j w_j c_r[i+j],   p = Σ_j w_j c_p[i+j],   ṙ, ṗ the same with w'
    R = R_0 Exp(r),   p_I = Rᵀ (p_W - p),   p_C = R_C_I p_I + t_C_I
    ω = J_r(r) ṙ,     dp_I/dt = -ω × p_I - Rᵀ ṗ

and, for the whitened projection Jacobian ``J_p = ∂res/∂p_C`` (2 x 3) with ``JR = J_p R_C_I``
(row ``a``: ``JR_a``):

    ∂res_a/∂r = (JR_a × p_I) J_r(r),   ∂res_a/∂p = -JR_a Rᵀ,   ∂res_a/∂t = JR_a · dp_I/dt
"""

from __future__ import annotations

import numpy as np

from graycal._numba import HAVE_NUMBA, njit
from graycal.estimate.filter.kernels import _right_jacobian_into, _rodrigues_into

__all__ = ["HAVE_NUMBA", "BROWN_MODELS", "corner_geometry", "corner_local", "fill_calibration_columns", "project_brown"]

BROWN_MODELS = ("pinhole-radtan", "pinhole-radial")  # the camera models project_brown evaluates
MIN_DEPTH = 1e-9  # pinhole_radtan's depth clamp


@njit(cache=True)
def corner_geometry(
    t, t0, h, n_seg, P, c_r, c_p, R_0, p_W, R_C_I, t_C_I, local, p_C, i_out, w_out, p_I, R_out, Jr_out, dpdt
):  # pragma: no cover - compiled
    """``p_C (N, 3)`` of every corner at its row time ``t (N,)`` (module docstring); with
    ``local`` also the segment ``i_out``, weights ``w_out (N, k+1)``, ``p_I``, ``R_out``,
    ``Jr_out = J_r(r)`` and ``dpdt = dp_I/dt``. Spline: start ``t0``, spacing ``h``, ``n_seg``
    segments, segment polynomials ``P`` (``bspline.segment_polynomials``)."""
    N = t.shape[0]
    k1 = P.shape[0]
    w = np.empty(k1)
    w1 = np.empty(k1)
    E = np.empty((3, 3))
    R = np.empty((3, 3))
    for n in range(N):
        x = (t[n] - t0) / h
        i = int(np.floor(x))
        if i < 0:
            i = 0
        if i > n_seg - 1:
            i = n_seg - 1
        u = x - i
        for j in range(k1):
            s = 0.0
            s1 = 0.0
            um = 1.0
            um1 = 0.0  # u^(m-1) for m >= 1
            for m in range(k1):
                s += P[j, m] * um
                if m >= 1:
                    s1 += m * P[j, m] * um1
                um1 = um
                um *= u
            w[j] = s
            w1[j] = s1 / h
        r0 = r1 = r2 = q0 = q1 = q2 = 0.0
        rd0 = rd1 = rd2 = pd0 = pd1 = pd2 = 0.0
        for j in range(k1):
            a = w[j]
            b = w1[j]
            cr = c_r[i + j]
            cp = c_p[i + j]
            r0 += a * cr[0]
            r1 += a * cr[1]
            r2 += a * cr[2]
            q0 += a * cp[0]
            q1 += a * cp[1]
            q2 += a * cp[2]
            rd0 += b * cr[0]
            rd1 += b * cr[1]
            rd2 += b * cr[2]
            pd0 += b * cp[0]
            pd1 += b * cp[1]
            pd2 += b * cp[2]
        _rodrigues_into(r0, r1, r2, E)
        for a in range(3):
            for b in range(3):
                R[a, b] = R_0[a, 0] * E[0, b] + R_0[a, 1] * E[1, b] + R_0[a, 2] * E[2, b]
        d0 = p_W[n, 0] - q0
        d1 = p_W[n, 1] - q1
        d2 = p_W[n, 2] - q2
        x0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2  # p_I = Rᵀ (p_W - p)
        x1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
        x2 = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
        for a in range(3):
            p_C[n, a] = R_C_I[a, 0] * x0 + R_C_I[a, 1] * x1 + R_C_I[a, 2] * x2 + t_C_I[a]
        if not local:
            continue
        i_out[n] = i
        for j in range(k1):
            w_out[n, j] = w[j]
        p_I[n, 0] = x0
        p_I[n, 1] = x1
        p_I[n, 2] = x2
        for a in range(3):
            for b in range(3):
                R_out[n, a, b] = R[a, b]
        J = Jr_out[n]
        _right_jacobian_into(r0, r1, r2, J)
        o0 = J[0, 0] * rd0 + J[0, 1] * rd1 + J[0, 2] * rd2  # ω = J_r ṙ
        o1 = J[1, 0] * rd0 + J[1, 1] * rd1 + J[1, 2] * rd2
        o2 = J[2, 0] * rd0 + J[2, 1] * rd1 + J[2, 2] * rd2
        v0 = R[0, 0] * pd0 + R[1, 0] * pd1 + R[2, 0] * pd2  # Rᵀ ṗ
        v1 = R[0, 1] * pd0 + R[1, 1] * pd1 + R[2, 1] * pd2
        v2 = R[0, 2] * pd0 + R[1, 2] * pd1 + R[2, 2] * pd2
        dpdt[n, 0] = -(o1 * x2 - o2 * x1) - v0
        dpdt[n, 1] = -(o2 * x0 - o0 * x2) - v1
        dpdt[n, 2] = -(o0 * x1 - o1 * x0) - v2


@njit(cache=True)
def corner_local(J_p, R_C_I, p_I, R, Jr, dpdt, V, JR, JRxp, d_t):  # pragma: no cover - compiled
    """From the whitened ``J_p (N, 2, 3)``: ``V = [∂res/∂r, ∂res/∂p] (N, 2, 6)``, ``JR = J_p R_C_I``,
    ``JRxp`` its rows crossed with ``p_I`` (N, 2, 3) and ``d_t = ∂res/∂t (N, 2)``."""
    N = J_p.shape[0]
    for n in range(N):
        x0, x1, x2 = p_I[n, 0], p_I[n, 1], p_I[n, 2]
        for a in range(2):
            g0 = J_p[n, a, 0] * R_C_I[0, 0] + J_p[n, a, 1] * R_C_I[1, 0] + J_p[n, a, 2] * R_C_I[2, 0]
            g1 = J_p[n, a, 0] * R_C_I[0, 1] + J_p[n, a, 1] * R_C_I[1, 1] + J_p[n, a, 2] * R_C_I[2, 1]
            g2 = J_p[n, a, 0] * R_C_I[0, 2] + J_p[n, a, 1] * R_C_I[1, 2] + J_p[n, a, 2] * R_C_I[2, 2]
            JR[n, a, 0] = g0
            JR[n, a, 1] = g1
            JR[n, a, 2] = g2
            c0 = g1 * x2 - g2 * x1
            c1 = g2 * x0 - g0 * x2
            c2 = g0 * x1 - g1 * x0
            JRxp[n, a, 0] = c0
            JRxp[n, a, 1] = c1
            JRxp[n, a, 2] = c2
            for b in range(3):
                V[n, a, b] = c0 * Jr[n, 0, b] + c1 * Jr[n, 1, b] + c2 * Jr[n, 2, b]
                V[n, a, 3 + b] = -(g0 * R[n, b, 0] + g1 * R[n, b, 1] + g2 * R[n, b, 2])
            d_t[n, a] = g0 * dpdt[n, 0] + g1 * dpdt[n, 1] + g2 * dpdt[n, 2]


@njit(cache=True)
def fill_calibration_columns(
    out, JRxp, tmap_R, o_R, J_p, o_t, J_par, par_cols, d_t, o_dt, v, o_ld
):  # pragma: no cover - compiled
    """``CornerSet.calibration_columns`` into ``out (N, 2, width)``: ``-JRxp tmap_R`` from column
    ``o_R``, ``J_p`` from ``o_t``, ``J_par[:, :, j]`` into ``par_cols[j]``, ``d_t`` into ``o_dt``
    and ``d_t v`` into ``o_ld`` (an offset or column of -1: not asked for); the rest 0."""
    N = out.shape[0]
    for n in range(N):
        for a in range(2):
            row = out[n, a]
            row[:] = 0.0
            if o_R >= 0:
                for b in range(tmap_R.shape[1]):
                    row[o_R + b] = -(
                        JRxp[n, a, 0] * tmap_R[0, b] + JRxp[n, a, 1] * tmap_R[1, b] + JRxp[n, a, 2] * tmap_R[2, b]
                    )
            if o_t >= 0:
                for b in range(3):
                    row[o_t + b] = J_p[n, a, b]
            for j in range(par_cols.shape[0]):
                if par_cols[j] >= 0:
                    row[par_cols[j]] = J_par[n, a, j]
            if o_dt >= 0:
                row[o_dt] = d_t[n, a]
            if o_ld >= 0:
                row[o_ld] = d_t[n, a] * v[n]


@njit(cache=True)
def project_brown(params, n_focal, p_C, jac, uv, J_point, J_params):  # pragma: no cover - compiled
    """``CameraModel.project_params`` of one parameter set for the Brown family (``pinhole-radtan``,
    ``pinhole-radial``), in scalars: ``params = [f | fx, fy] + [cx, cy] + [k1, k2(, p1, p2)]``
    (``n_focal`` focal lengths) - the formulas of ``pinhole_radtan.normalise`` and
    ``radtan_distort``; uv (N, 2) and, with ``jac``, ``J_point (N, 2, 3)``, ``J_params (N, 2, P)``."""
    fx = params[0]
    fy = params[n_focal - 1]
    cx = params[n_focal]
    cy = params[n_focal + 1]
    k = n_focal + 2
    n_dist = params.shape[0] - k
    k1, k2 = params[k], params[k + 1]
    p1 = params[k + 2] if n_dist == 4 else 0.0
    p2 = params[k + 3] if n_dist == 4 else 0.0
    for n in range(p_C.shape[0]):
        Z = p_C[n, 2]
        Zs = Z if Z > MIN_DEPTH else MIN_DEPTH
        inv = 1.0 / Zs
        x = p_C[n, 0] * inv
        y = p_C[n, 1] * inv
        r2 = x * x + y * y
        d = 1.0 + k1 * r2 + k2 * r2 * r2
        mx = x * d + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        my = y * d + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        uv[n, 0] = fx * mx + cx
        uv[n, 1] = fy * my + cy
        if not jac:
            continue
        dd = k1 + 2.0 * k2 * r2
        cross = 2.0 * x * y * dd + 2.0 * p1 * x + 2.0 * p2 * y
        a00 = d + 2.0 * x * x * dd + 2.0 * p1 * y + 6.0 * p2 * x
        a11 = d + 2.0 * y * y * dd + 6.0 * p1 * y + 2.0 * p2 * x
        # J_m_xy @ [[inv, 0, -x inv], [0, inv, -y inv]], times (fx, fy) per row
        J_point[n, 0, 0] = fx * a00 * inv
        J_point[n, 0, 1] = fx * cross * inv
        J_point[n, 0, 2] = -fx * (a00 * x + cross * y) * inv
        J_point[n, 1, 0] = fy * cross * inv
        J_point[n, 1, 1] = fy * a11 * inv
        J_point[n, 1, 2] = -fy * (cross * x + a11 * y) * inv
        for a in range(2):
            for j in range(J_params.shape[2]):
                J_params[n, a, j] = 0.0
        if n_focal == 1:
            J_params[n, 0, 0] = mx
            J_params[n, 1, 0] = my
        else:
            J_params[n, 0, 0] = mx
            J_params[n, 1, 1] = my
        J_params[n, 0, n_focal] = 1.0
        J_params[n, 1, n_focal + 1] = 1.0
        J_params[n, 0, k] = fx * x * r2
        J_params[n, 1, k] = fy * y * r2
        J_params[n, 0, k + 1] = fx * x * r2 * r2
        J_params[n, 1, k + 1] = fy * y * r2 * r2
        if n_dist == 4:
            J_params[n, 0, k + 2] = fx * 2.0 * x * y
            J_params[n, 1, k + 2] = fy * (r2 + 2.0 * y * y)
            J_params[n, 0, k + 3] = fx * (r2 + 2.0 * x * x)
            J_params[n, 1, k + 3] = fy * 2.0 * x * y
