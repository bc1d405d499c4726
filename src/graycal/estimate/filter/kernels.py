"""Hot kernels of the calibration filter, compiled with numba, with plain-numpy twins.

The filter spends ~80 % of its time at the IMU rate: one motion prediction and one 6-D UKF
update per sample. ``imu_step`` does both in one compiled call; the plain-numpy twin is the
generic path (``CalibrationModel.predict`` + ``ukf.update`` with ``CalibrationModel.imu``),
which the tests compare against. Set ``GRAYCAL_NO_NUMBA=1`` to force the twin (or when numba
is missing). The math is the one of ``calib_filter`` (module docstring) and ``ukf``.

Layout conventions fixed here (asserted by the caller): the motion blocks lead the state in
``MOTION_BLOCKS`` order with order-4 chains (storage: p 0, v 3, a 6, j 9, R 12..20, ω 21,
α 24, ζ 27; tangent: p 0, v 3, a 6, j 9, R 12, ω 15, α 18, ζ 21). Values are read from an
augmented storage ``xa = [x | fixed blocks]`` so fixed and estimated blocks read alike.
"""

from __future__ import annotations

import numpy as np

from graycal._numba import HAVE_NUMBA, njit  # noqa: F401  (HAVE_NUMBA: the callers' switch)
from graycal.estimate.filter.ukf_kernels import backward_rows, forward_rows

# Where the motion blocks sit (MOTION_BLOCKS order, order-4 chains; ``compiled_path.ImuKernel`` asserts
# these against the layout). Storage: p 0, v 3, a 6, j 9, R_W_I 12..20 (row-major), omega 21,
# alpha 24, zeta 27; tangent: the same up to R_W_I 12, then omega 15, alpha 18, zeta 21.
S_R, S_OMEGA, S_END = 12, 21, 30
T_R, T_OMEGA, T_END = 12, 15, 24


@njit(cache=True)
def _rodrigues_into(f0, f1, f2, E):
    """E = Exp((f0, f1, f2)) without allocating."""
    t2 = f0 * f0 + f1 * f1 + f2 * f2
    if t2 < 1e-8:
        ca = 1.0 - t2 / 6.0
        cb = 0.5 - t2 / 24.0
    else:
        th = np.sqrt(t2)
        ca = np.sin(th) / th
        cb = (1.0 - np.cos(th)) / t2
    E[0, 0] = 1.0 - cb * (f1 * f1 + f2 * f2)
    E[1, 1] = 1.0 - cb * (f0 * f0 + f2 * f2)
    E[2, 2] = 1.0 - cb * (f0 * f0 + f1 * f1)
    E[0, 1] = -ca * f2 + cb * f0 * f1
    E[1, 0] = ca * f2 + cb * f0 * f1
    E[0, 2] = ca * f1 + cb * f0 * f2
    E[2, 0] = -ca * f1 + cb * f0 * f2
    E[1, 2] = -ca * f0 + cb * f1 * f2
    E[2, 1] = ca * f0 + cb * f1 * f2


@njit(cache=True)
def _exp(w):
    """``so3.exp`` of one rotation vector (a new matrix)."""
    E = np.empty((3, 3))
    _rodrigues_into(w[0], w[1], w[2], E)
    return E


@njit(cache=True)
def _right_jacobian_into(r0, r1, r2, J):
    """``J = J_r(r) = I - b K + c K²`` (``so3.right_jacobian``) without allocating."""
    t2 = r0 * r0 + r1 * r1 + r2 * r2
    t = np.sqrt(t2)
    if t < 1e-3:
        b = 0.5 - t2 / 24.0
        c = 1.0 / 6.0 - t2 / 120.0
    else:
        b = (1.0 - np.cos(t)) / t2
        c = (t - np.sin(t)) / (t2 * t)
    # K² = r rᵀ - t² I
    J[0, 0] = 1.0 + c * (r0 * r0 - t2)
    J[1, 1] = 1.0 + c * (r1 * r1 - t2)
    J[2, 2] = 1.0 + c * (r2 * r2 - t2)
    J[0, 1] = b * r2 + c * r0 * r1
    J[1, 0] = -b * r2 + c * r0 * r1
    J[0, 2] = -b * r1 + c * r0 * r2
    J[2, 0] = b * r1 + c * r0 * r2
    J[1, 2] = b * r0 + c * r1 * r2
    J[2, 1] = -b * r0 + c * r1 * r2


@njit(cache=True)
def _right_jacobian(w):
    """``so3.right_jacobian`` of one rotation vector (a new matrix)."""
    J = np.empty((3, 3))
    _right_jacobian_into(w[0], w[1], w[2], J)
    return J


@njit(cache=True)
def _rot(xa, d, s_off, pos, ndim):
    R = xa[s_off : s_off + 9].copy().reshape(3, 3)
    if pos >= 0:
        w = np.zeros(3)
        w[:ndim] = d[pos : pos + ndim]
        R = R @ _exp(w)
    return R


@njit(cache=True)
def chain_constants(dt, qs2, qr2):
    """Order-4 chain transition T, Taylor weights (dt, dt²/2, dt³/6) and the two Q blocks."""
    n = 4
    fact = np.array([1.0, 1.0, 2.0, 6.0])
    T = np.eye(n)
    for i in range(n):
        for j in range(i + 1, n):
            T[i, j] = dt ** (j - i) / fact[j - i]
    wts = np.array([dt, dt * dt / 2.0, dt * dt * dt / 6.0])
    Qs = np.empty((n, n))
    Qr = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            e = 2 * n - 1 - i - j
            v = dt**e / (fact[n - 1 - i] * fact[n - 1 - j] * e)
            Qs[i, j] = qs2 * v
            Qr[i, j] = qr2 * v
    return Qs, Qr, T, wts


@njit(cache=True)
def _rot_into(xa, d, s_off, pos, ndim, E, out):
    """out = stored rotation ⊞ deviation (3 or 2 tangent dims), without allocating."""
    for r in range(3):
        for c in range(3):
            out[r, c] = xa[s_off + 3 * r + c]
    if pos < 0:
        return
    f2 = d[pos + 2] if ndim == 3 else 0.0
    _rodrigues_into(d[pos], d[pos + 1], f2, E)
    for r in range(3):
        a0, a1, a2 = out[r, 0], out[r, 1], out[r, 2]
        for c in range(3):
            out[r, c] = a0 * E[0, c] + a1 * E[1, c] + a2 * E[2, c]


@njit(cache=True)
def predict(xa, P, dt, Q_tr, Q_rot, T, wts, rw_t, rw_q):
    """Motion-chain step of ``xa`` and ``P`` **in place** (returns nothing); the numpy twin is
    ``calib_model.CalibrationModel.predict``, which returns new arrays."""
    tr = np.empty((4, 3))
    for i in range(4):
        tr[i] = xa[3 * i : 3 * i + 3]
    tr = T @ tr
    for i in range(4):
        xa[3 * i : 3 * i + 3] = tr[i]
    rot = np.empty((3, 3))
    for i in range(3):
        rot[i] = xa[S_OMEGA + 3 * i : S_OMEGA + 3 + 3 * i]
    phi = wts[0] * rot[0] + wts[1] * rot[1] + wts[2] * rot[2]
    R = xa[S_R:S_OMEGA].copy().reshape(3, 3)
    xa[S_R:S_OMEGA] = (R @ _exp(phi)).reshape(9)
    rot = np.ascontiguousarray(T[1:, 1:]) @ rot
    for i in range(3):
        xa[S_OMEGA + 3 * i : S_OMEGA + 3 + 3 * i] = rot[i]
    F = np.eye(T_END)
    for i in range(4):
        for j in range(4):
            if T[i, j] != 0.0 and i != j:
                for a in range(3):
                    F[3 * i + a, 3 * j + a] = T[i, j]
                    F[T_R + 3 * i + a, T_R + 3 * j + a] = T[i, j]
    F[T_R:T_OMEGA, T_R:T_OMEGA] = _exp(-phi)
    Jr = _right_jacobian(phi)
    for k in range(3):
        F[T_R:T_OMEGA, T_OMEGA + 3 * k : T_OMEGA + 3 + 3 * k] = Jr * wts[k]
    top = np.ascontiguousarray(P[:T_END, :])
    P[:T_END, :] = F @ top
    left = np.ascontiguousarray(P[:, :T_END])
    P[:, :T_END] = left @ F.T.copy()
    for i in range(4):
        for j in range(4):
            for a in range(3):
                P[3 * i + a, 3 * j + a] += Q_tr[i, j]
                P[T_R + 3 * i + a, T_R + 3 * j + a] += Q_rot[i, j]
    for k in range(rw_t.size):
        for a in range(3):
            P[rw_t[k] + a, rw_t[k] + a] += rw_q[k] * dt


@njit(cache=True)
def boxplus_all(xa, dx, blk_kind, blk_s, blk_t, blk_n):
    """``xa[:S] ⊞ dx`` in place over every estimated block (kinds 0 vec, 1 rot, 2 dir)."""
    _boxplus_all(xa, dx, blk_kind, blk_s, blk_t, blk_n)


@njit(cache=True)
def _boxplus_all(xa, dx, blk_kind, blk_s, blk_t, blk_n):
    for b in range(blk_kind.size):
        s, t, n = blk_s[b], blk_t[b], blk_n[b]
        if blk_kind[b] == 0:
            xa[s : s + n] += dx[t : t + n]
        else:
            w = np.zeros(3)
            w[:n] = dx[t : t + n]
            R = xa[s : s + 9].copy().reshape(3, 3) @ _exp(w)
            xa[s : s + 9] = R.reshape(9)


@njit(cache=True)
def imu_model(R, Rg, g_mag, vals, out):
    """Scalar twin of ``models.imu`` (``gyro_measurement``, ``accel_measurement``) into ``out``
    (6,): ``y_g = S_g (I + M_g) ω + b_g`` and ``y_a = S_a (I + M_a) R_W_Iᵀ (a_W − g_W)`` with
    ``g_W = |g| R_g e_z``. ``vals`` rows: ω, a_W, gyro scale, misalignment, bias, accel scale,
    misalignment, bias (misalignment ``(m_xy, m_xz, m_yz)``, upper triangle)."""
    g0 = vals[1, 0] - g_mag * Rg[0, 2]
    g1 = vals[1, 1] - g_mag * Rg[1, 2]
    g2 = vals[1, 2] - g_mag * Rg[2, 2]
    f0 = R[0, 0] * g0 + R[1, 0] * g1 + R[2, 0] * g2
    f1 = R[0, 1] * g0 + R[1, 1] * g1 + R[2, 1] * g2
    f2 = R[0, 2] * g0 + R[1, 2] * g1 + R[2, 2] * g2
    w0, w1, w2 = vals[0, 0], vals[0, 1], vals[0, 2]
    out[0] = vals[2, 0] * (w0 + vals[3, 0] * w1 + vals[3, 1] * w2) + vals[4, 0]
    out[1] = vals[2, 1] * (w1 + vals[3, 2] * w2) + vals[4, 1]
    out[2] = vals[2, 2] * w2 + vals[4, 2]
    out[3] = vals[5, 0] * (f0 + vals[6, 0] * f1 + vals[6, 1] * f2) + vals[7, 0]
    out[4] = vals[5, 1] * (f1 + vals[6, 2] * f2) + vals[7, 1]
    out[5] = vals[5, 2] * f2 + vals[7, 2]


@njit(cache=True)
def imu_step(
    xa,
    P,
    dt,
    Q_tr,
    Q_rot,
    T,
    wts,
    rw_t,
    rw_q,
    z,
    R_meas,
    wm,
    wc,
    c,
    reads,
    q_s,
    q_pos,
    g_mag,
    blk_kind,
    blk_s,
    blk_t,
    blk_n,
):
    """Predict by ``dt`` then update with the IMU sample ``z = [y_g, y_a]``; returns
    ``(nis, log det S)``. ``q_s``/``q_pos``: storage offset in ``xa`` and position within
    ``reads`` (-1 if fixed) of R_W_I, omega_I, a_W_I, gravity_dir, gyro s/m/b, accel s/m/b."""
    if dt > 0.0:
        predict(xa, P, dt, Q_tr, Q_rot, T, wts, rw_t, rw_q)
    k = reads.size
    Prr = np.empty((k, k))
    for i in range(k):
        for j in range(k):
            Prr[i, j] = P[reads[i], reads[j]]
    Prr = 0.5 * (Prr + Prr.T)
    L = np.linalg.cholesky(Prr)
    ns = 2 * k + 1
    D = np.zeros((ns, k))
    sc = np.sqrt(c)
    for i in range(k):
        D[1 + i] = sc * L[:, i]
        D[1 + k + i] = -sc * L[:, i]
    Z = np.empty((ns, 6))
    R = np.empty((3, 3))
    Rg = np.empty((3, 3))
    E = np.empty((3, 3))
    vals = np.empty((8, 3))  # omega, a, gyro s m b, accel s m b
    for i in range(ns):
        d = D[i]
        _rot_into(xa, d, q_s[0], q_pos[0], 3, E, R)
        _rot_into(xa, d, q_s[3], q_pos[3], 2, E, Rg)
        for n, qi in enumerate((1, 2, 4, 5, 6, 7, 8, 9)):
            so, po = q_s[qi], q_pos[qi]
            for a in range(3):
                vals[n, a] = xa[so + a] + (d[po + a] if po >= 0 else 0.0)
        imu_model(R, Rg, g_mag, vals, Z[i])
    zhat = wm @ Z
    dZ = Z - zhat
    nu = z - zhat
    S = np.ascontiguousarray(dZ.T * wc) @ dZ + R_meas
    Cr = np.ascontiguousarray(D.T * wc) @ dZ
    Pr = np.empty((P.shape[0], k))
    for j in range(k):
        Pr[:, j] = P[:, reads[j]]
    C = Pr @ _cho_solve(L, Cr)  # P_{:,r} P_rr⁻¹ C_r
    S = 0.5 * (S + S.T)
    Ls = np.linalg.cholesky(S)
    W = forward_rows(Ls, np.ascontiguousarray(C.T))  # Ls⁻¹ Cᵀ: K ν = Wᵀ Ls⁻¹ ν, K S Kᵀ = Wᵀ W
    wn = np.ascontiguousarray(forward_rows(Ls, nu.reshape(-1, 1))[:, 0])
    WT = np.ascontiguousarray(W.T)
    dx = WT @ wn
    _boxplus_all(xa, dx, blk_kind, blk_s, blk_t, blk_n)
    P -= WT @ W
    P[:, :] = 0.5 * (P + P.T)
    logdet = 0.0
    for i in range(6):
        logdet += 2.0 * np.log(Ls[i, i])
    return wn @ wn, logdet


@njit(cache=True)
def _cho_solve(L, B):
    """``(L Lᵀ)⁻¹ B`` for a lower Cholesky factor ``L``."""
    return backward_rows(L, forward_rows(L, B))


@njit(cache=True)
def _value(xa, d, s_off, pos, n):
    v = xa[s_off : s_off + n].copy()
    if pos >= 0:
        v += d[pos : pos + n]
    return v


@njit(cache=True)
def _pose_at_into(de, p, v, a, j, w, al, ze, E):
    """The motion ``de`` past the state's time: ``E = Exp(ω de + α de²/2 + ζ de³/6)`` (so
    ``R(t) = R_W_I E``); returns ``p(t) = p + v de + a de²/2 + j de³/6``."""
    d2 = de * de / 2.0
    d3 = de * d2 / 3.0
    _rodrigues_into(
        w[0] * de + al[0] * d2 + ze[0] * d3, w[1] * de + al[1] * d2 + ze[1] * d3, w[2] * de + al[2] * d2 + ze[2] * d3, E
    )
    return (
        p[0] + v[0] * de + a[0] * d2 + j[0] * d3,
        p[1] + v[1] * de + a[1] * d2 + j[1] * d3,
        p[2] + v[2] * de + a[2] * d2 + j[2] * d3,
    )


@njit(cache=True)
def _frame_transform_into(de, p, v, a, j, R, w, al, ze, Rci, tci, E, M, b):
    """The map ``p_C = M p_W + b`` at ``de`` past the state's time (:func:`_pose_at_into`):
    ``p_C = R_C_I R(t)ᵀ (p_W - p(t)) + t_C_I``, so ``M = R_C_I (R_W_I E)ᵀ``, ``b = t_C_I - M p(t)``."""
    pt = _pose_at_into(de, p, v, a, j, w, al, ze, E)
    RE = R @ E
    for r in range(3):
        for c in range(3):
            M[r, c] = Rci[r, 0] * RE[c, 0] + Rci[r, 1] * RE[c, 1] + Rci[r, 2] * RE[c, 2]
        b[r] = tci[r] - (M[r, 0] * pt[0] + M[r, 1] * pt[1] + M[r, 2] * pt[2])


@njit(cache=True)
def _row_camera_point(de, p, v, a, j, R, w, al, ze, Rci, tci, E, pw):
    """``p_C`` of one target point ``pw`` at its own row time ``de`` (no composed map: one
    point per pose), ``p_C = R_C_I Eᵀ R_W_Iᵀ (p_W - p(t)) + t_C_I``."""
    pt0, pt1, pt2 = _pose_at_into(de, p, v, a, j, w, al, ze, E)
    q0, q1, q2 = pw[0] - pt0, pw[1] - pt1, pw[2] - pt2
    u0 = R[0, 0] * q0 + R[1, 0] * q1 + R[2, 0] * q2
    u1 = R[0, 1] * q0 + R[1, 1] * q1 + R[2, 1] * q2
    u2 = R[0, 2] * q0 + R[1, 2] * q1 + R[2, 2] * q2
    i0 = E[0, 0] * u0 + E[1, 0] * u1 + E[2, 0] * u2
    i1 = E[0, 1] * u0 + E[1, 1] * u1 + E[2, 1] * u2
    i2 = E[0, 2] * u0 + E[1, 2] * u1 + E[2, 2] * u2
    c0 = Rci[0, 0] * i0 + Rci[0, 1] * i1 + Rci[0, 2] * i2 + tci[0]
    c1 = Rci[1, 0] * i0 + Rci[1, 1] * i1 + Rci[1, 2] * i2 + tci[1]
    c2 = Rci[2, 0] * i0 + Rci[2, 1] * i1 + Rci[2, 2] * i2 + tci[2]
    return c0, c1, c2


@njit(cache=True, inline="always")
def _brown_pixel(c0, c1, c2, fx, fy, cx, cy, k1, k2, p1, p2):
    """Pixel of the camera-frame point ``(c0, c1, c2)`` through the pinhole radial-tangential
    model (``pinhole_radtan``; ``p1 = p2 = 0`` for pinhole-radial)."""
    z = c2 if c2 > 1e-9 else 1e-9
    x = c0 / z
    y = c1 / z
    r2 = x * x + y * y
    rad = 1.0 + k1 * r2 + k2 * r2 * r2
    mx = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    my = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return fx * mx + cx, fy * my + cy


@njit(cache=True)
def camera_predict(xa, D, q_s, q_pos, n_focal, n_dist, t_ref, t_cam, uv, p_W):
    """Predicted corners ``(n_sigma, 2N)`` for the pinhole radial / radtan family.

    ``q_s``/``q_pos`` (see ``imu_step``) for: p, v, a, j, R_W_I, omega, alpha, zeta, R_C_I,
    t_C_I, timeshift, line delay, focal, principal point, distortion. Same math as
    ``CalibrationModel.project`` with ``pinhole-radial`` / ``pinhole-radtan``; the inner loop
    is written in scalars (no allocation per corner).
    """
    ns = D.shape[0]
    N = uv.shape[0]
    Z = np.empty((ns, 2 * N))
    E = np.empty((3, 3))
    M = np.empty((3, 3))
    b = np.empty(3)
    for i in range(ns):
        d = D[i]
        p = _value(xa, d, q_s[0], q_pos[0], 3)
        v = _value(xa, d, q_s[1], q_pos[1], 3)
        a = _value(xa, d, q_s[2], q_pos[2], 3)
        j = _value(xa, d, q_s[3], q_pos[3], 3)
        R = _rot(xa, d, q_s[4], q_pos[4], 3)
        w = _value(xa, d, q_s[5], q_pos[5], 3)
        al = _value(xa, d, q_s[6], q_pos[6], 3)
        ze = _value(xa, d, q_s[7], q_pos[7], 3)
        Rci = _rot(xa, d, q_s[8], q_pos[8], 3)
        tci = _value(xa, d, q_s[9], q_pos[9], 3)
        dt = _value(xa, d, q_s[10], q_pos[10], 1)[0]
        ld = _value(xa, d, q_s[11], q_pos[11], 1)[0]
        f = _value(xa, d, q_s[12], q_pos[12], n_focal)
        c = _value(xa, d, q_s[13], q_pos[13], 2)
        k = _value(xa, d, q_s[14], q_pos[14], n_dist)
        fx = f[0]
        fy = f[n_focal - 1]
        k1, k2 = k[0], k[1]
        p1 = k[2] if n_dist == 4 else 0.0
        p2 = k[3] if n_dist == 4 else 0.0
        if ld == 0.0:  # a global shutter: one exposure time, one map p_W -> p_C for all corners
            _frame_transform_into((t_cam - t_ref) + dt, p, v, a, j, R, w, al, ze, Rci, tci, E, M, b)
        for m in range(N):
            if ld == 0.0:
                c0 = M[0, 0] * p_W[m, 0] + M[0, 1] * p_W[m, 1] + M[0, 2] * p_W[m, 2] + b[0]
                c1 = M[1, 0] * p_W[m, 0] + M[1, 1] * p_W[m, 1] + M[1, 2] * p_W[m, 2] + b[1]
                c2 = M[2, 0] * p_W[m, 0] + M[2, 1] * p_W[m, 1] + M[2, 2] * p_W[m, 2] + b[2]
            else:  # a rolling shutter: each corner's row its own time and pose
                c0, c1, c2 = _row_camera_point(
                    (t_cam - t_ref) + dt + uv[m, 1] * ld, p, v, a, j, R, w, al, ze, Rci, tci, E, p_W[m]
                )
            Z[i, 2 * m], Z[i, 2 * m + 1] = _brown_pixel(c0, c1, c2, fx, fy, c[0], c[1], k1, k2, p1, p2)
    return Z
