"""Do the data contradict a block held fixed? A score (Lagrange-multiplier) test at the
refinement's solution, for each camera's fixed vector blocks (the principal point that
pinhole-radial holds at the image centre, ``--fix line_delay_s`` for a global shutter, ...).

With the whitened residuals ``f``, the Jacobian ``J`` of the estimated variables, the fixed
blocks' columns ``F`` (the same analytic columns the blocks would have if estimated) and the
extended information ``A_x = [[A, B], [Bᵀ, D]]`` (``A = Jᵀ J`` the solution's information,
``B = Jᵀ F``, ``D = Fᵀ F``): at the constrained optimum the gradient ``Jᵀ f`` is zero, and with
``g_f = Fᵀ f`` and the Schur complement ``S = D - Bᵀ A⁻¹ B`` (``(A_x⁻¹)_ff = S⁻¹``), for each
fixed block ``b`` (its entries of ``g_f`` and of ``S⁻¹``; all fixed blocks freed together)

    T_b = g_bᵀ (S⁻¹)_bb g_b  ~  χ²(dim b)   if the fixed value is right,

and ``δ = -A_x⁻¹ [0; g_f]`` is the Gauss-Newton step freeing the blocks would take:
``δ_f = -S⁻¹ g_f`` on the blocks themselves (the value the data prefer, to first order) and
``δ_e = A⁻¹ B S⁻¹ g_f`` on the estimates - how far fixing them has moved the camera's
extrinsics and time delay. With hundreds of thousands of corners ``T`` also detects effects
far below what matters (EuRoC's global-shutter cameras "prefer" a line delay of 0.2 µs/row),
so the self-check needs both: a small p-value and a shift of the extrinsics or the delay of
practical size. ``A⁻¹`` is the solution's own factor, bordered: one product ``Jᵀ F`` and
``dim f`` solves, no second assembly or factorisation and no extended copy of ``J``. With a
robust loss every product carries the IRLS row weights ``W`` of that information
(``B = Jᵀ W F``, ...).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.stats import chi2 as chi2_dist

from graycal.estimate.batch.normal_equations import BlockJacobian
from graycal.estimate.batch.problem import RefineProblem, block_key
from graycal.estimate.batch.robust_covariance import transpose_times
from graycal.estimate.diagnostics import FixedBlockTest

TESTED = ("principal_point", "focal", "distortion", "line_delay_s", "timeshift_cam_imu_s", "t_C_I")


def _fixed_columns(prob: RefineProblem, z: np.ndarray, n_rows: int) -> tuple[np.ndarray, list]:
    """``F (n_rows, w)``: every fixed tested block's whitened columns (zero outside its camera's
    corner rows; masked like them) and the tests ``(camera, block, first column, size, fixed
    value)``."""
    c_r, c_p, vals = prob.split(z)
    tmap = prob._tangent_map(z[6 * prob.n :])
    cols, tests, w = [], [], 0
    for s in prob.sets:
        names = [n for n in TESTED if block_key(s.camera, n) in prob.cal_layout.fixed]
        if not names:
            continue
        view = prob.camera_view(vals, s.camera)
        sl, ws = {}, 0
        for n in names:
            value = np.asarray(vals[block_key(s.camera, n)], dtype=float).reshape(-1)
            sl[n], ws = slice(ws, ws + value.size), ws + value.size
            tests.append((s.camera, n, w + sl[n].start, value.size, value))
        d_fix = s.local_jacobian(c_r, c_p, view, tmap, masked=True, slices=sl, width=ws)[2]
        cols.append((s, d_fix.reshape(-1, ws), w))
        w += ws
    F = np.zeros((n_rows, w))
    for s, d, w0 in cols:
        F[s.row0 : s.row0 + s.n_rows, w0 : w0 + d.shape[1]] = d
    return F, tests


def fixed_block_tests(
    prob: RefineProblem, z: np.ndarray, f: np.ndarray, J: BlockJacobian, factor, weights: np.ndarray | None = None
) -> list[FixedBlockTest]:
    """One :class:`FixedBlockTest` per fixed camera block of :data:`TESTED`. ``J``: the solution's Jacobian at ``z``;
    ``factor``: the factor of its information ``A`` (``refine._information_factor``);
    ``weights``: the robust loss's row weights of that information (None: ``W = I``)."""
    if not any((k[1] if isinstance(k, tuple) else k) in TESTED for k in prob.cal_layout.fixed):
        return []
    F, tests = _fixed_columns(prob, z, J.n_rows)
    if not tests:
        return []
    WF = F if weights is None else F * weights[:, None]
    B = transpose_times(J, WF)
    Y = factor.solve(B)  # A⁻¹ B
    S = F.T @ WF - B.T @ Y
    S_inv = cho_solve(cho_factor(0.5 * (S + S.T)), np.eye(S.shape[0]))
    g = WF.T @ f
    m, nc = J.n_motion, prob.nc
    out = []
    L = prob.cal_layout
    for cam, name, j, size, value in tests:
        idx = np.arange(j, j + size)
        C, gf = S_inv[np.ix_(idx, idx)], g[idx]
        T = float(gf @ C @ gf)
        d_e = Y[m : m + nc] @ (S_inv[:, idx] @ gf)  # the step of the estimated calibration if the block were freed

        def moved(block, scale):
            k = block_key(cam, block)
            return float(scale * np.max(np.abs(d_e[L.tangent_slice(k)]))) if k in L else 0.0

        out.append(
            FixedBlockTest(
                camera=cam,
                block=name,
                value=tuple(float(v) for v in value),
                chi2=T,
                dof=size,
                p_value=float(chi2_dist.sf(T, size)),
                preferred=tuple(float(v) for v in value - C @ gf),
                shift={
                    "rotation_deg": moved("R_C_I", 180.0 / np.pi),
                    "translation_mm": moved("t_C_I", 1e3),
                    "timeshift_ms": moved("timeshift_cam_imu_s", 1e3),
                },
            )
        )
    return out
