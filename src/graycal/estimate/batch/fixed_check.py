"""Do the data contradict a block held fixed? A score (Lagrange-multiplier) test at the
refinement's solution, for each camera's fixed vector blocks (the principal point that
pinhole-radial holds at the image centre, ``--fix line_delay_s`` for a global shutter, ...).

With the whitened residuals ``f``, the Jacobian extended by the fixed block's columns ``J_f``
(the same analytic columns the block would have if estimated) and the extended information
``A = [J J_f]ᵀ [J J_f]``: at the constrained optimum the gradient ``g = [J J_f]ᵀ f`` is zero on
the estimated variables, so

    T = g_fᵀ (A⁻¹)_ff g_f  ~  χ²(dim f)   if the fixed value is right,

and ``δ = -A⁻¹ g`` is the Gauss-Newton step freeing the block would take: ``δ_f = -(A⁻¹)_ff g_f``
on the block itself (the value the data prefer, to first order) and ``δ_e = -(A⁻¹)_ef g_f``
on the estimates - how far fixing it has moved the camera's extrinsics and time delay. With
hundreds of thousands of corners ``T`` also detects effects far below what matters (EuRoC's
global-shutter cameras "prefer" a line delay of 0.2 µs/row), so the self-check needs both: a
small p-value and a shift of the extrinsics or the delay of practical size. One extra
assembly and factorisation of the normal equations; no second solve.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.stats import chi2 as chi2_dist

from graycal.estimate.batch.normal_equations import BlockJacobian
from graycal.estimate.batch.problem import RefineProblem, block_key, corner_group

TESTED = ("principal_point", "focal", "distortion", "line_delay_s", "timeshift_cam_imu_s", "t_C_I")


def fixed_block_tests(prob: RefineProblem, z: np.ndarray, f: np.ndarray, J: BlockJacobian, factorise) -> list[dict]:
    """One record per fixed camera block of :data:`TESTED`: camera, block, fixed value, the
    statistic ``chi2`` on ``dof``, its ``p_value``, the ``preferred`` value (fixed + δ_f) and the
    ``shift`` of the extrinsics and delay. ``J``: the solution's Jacobian at ``z`` (extended, not
    recomputed); ``factorise``: the information's factor (``refine._information_factor``)."""
    if not any(k.split("/", 1)[-1] in TESTED for k in prob.cal_layout.fixed):
        return []
    c_r, c_p, vals = prob.split(z)
    tmap = prob._tangent_map(z[6 * prob.n :])
    groups, tests, nc = dict(J.groups), [], prob.nc
    for s in prob.sets:
        names = [n for n in TESTED if block_key(s.camera, n) in prob.cal_layout.fixed]
        if not names:
            continue
        view = prob.camera_view(vals, s.camera)
        *_, at = s.residuals(c_r, c_p, view, local=True)
        sl, w = {}, 0
        for n in names:
            size = int(np.size(vals[block_key(s.camera, n)]))
            sl[n], w = slice(w, w + size), w + size
        d_fix = s.calibration_columns(view, tmap, at, slices=sl, width=w)
        g = corner_group(s.camera, prob.cameras)
        (b,) = groups[g]
        cols = np.r_[b.cols, nc + np.arange(w)]  # d_fix is masked already: the block's 0/1 mask again changes nothing
        groups[g] = [replace(b, Jc_all=np.concatenate([b.Jc_all, d_fix], axis=2), cols=cols)]
        tests += [(s.camera, n, nc + sl[n].start, sl[n].stop - sl[n].start) for n in names]
        nc += w
    if not tests:
        return []
    prior = None if J.prior is None else (J.prior[0], np.pad(J.prior[1], ((0, 0), (0, nc - prob.nc))))
    A, g = BlockJacobian(J.n_motion, nc, J.n_rows, groups, prior).normal_equations(f)
    cov = factorise(A).border_covariance()
    out = []
    L = prob.cal_layout
    for cam, name, j, m in tests:
        idx = np.arange(j, j + m)
        C, gf = cov[np.ix_(idx, idx)], g[J.n_motion + idx]
        T = float(gf @ C @ gf)
        d_e = -cov[: prob.nc, idx] @ gf  # the step of the estimated calibration if the block were freed

        def moved(block, scale):
            k = block_key(cam, block)
            return float(scale * np.max(np.abs(d_e[L.tangent_slice(k)]))) if k in L else 0.0

        value = np.asarray(vals[block_key(cam, name)], dtype=float).reshape(-1)
        out.append(
            {
                "camera": cam,
                "block": name,
                "value": value.tolist(),
                "chi2": T,
                "dof": m,
                "p_value": float(chi2_dist.sf(T, m)),
                "preferred": (value - C @ gf).tolist(),
                "shift": {
                    "rotation_deg": moved("R_C_I", 180.0 / np.pi),
                    "translation_mm": moved("t_C_I", 1e3),
                    "timeshift_ms": moved("timeshift_cam_imu_s", 1e3),
                },
            }
        )
    return out
