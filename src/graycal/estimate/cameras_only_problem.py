"""The cameras-only bundle adjustment's residuals and sparse Jacobian (``cameras_only``).

Frames of different cameras exposed together form an epoch ``e`` with one target pose
``T_C0_W(e) = [R_e | t_e]`` in camera 0's frame; camera ``n`` sees the target through
``T_Cn_C0 = [R_n | t_n]`` (identity for camera 0):

    p_0 = R_e p_W + t_e,     p_n = R_n p_0 + t_n,     r = (π_n(p_n) - uv) / σ_n.

**Variables** ``z = [(δ_e, τ_e) per epoch | per camera its free intrinsics, then (φ_n, t_n)]``,
rotations as right perturbations of the start (``R_e = R̄_e Exp(δ_e)``, ``R_n = R̄_n Exp(φ_n)``).
Analytic Jacobian: ``∂p_0/∂δ_e = -R_e [p_W]×``, ``∂p_0/∂τ_e = I``, ``∂p_n/∂p_0 = R_n``,
``∂p_n/∂φ_n = -R_n [p_0]×``, ``∂p_n/∂t_n = I``, times the model's ``J_point``; the intrinsics'
columns are its ``J_params``. Solved by Levenberg-Marquardt on the sparse normal equations
(``batch.sparse_lm``, in ``cameras_only``), with the corners beyond ``outlier_chi2`` dropped and each camera's
``σ_n`` re-estimated from its residuals (``σ_n² = Σ r² / (rows - share of the parameters)``)
between solves. The covariance of the camera blocks is the inverse of the Schur complement of
the (block-diagonal) pose part of ``JᵀJ``, inflated where the residuals are correlated over
time as in the refinement (``batch.robust_covariance``; rows clustered by their epoch's time).

With the target released (``released_target``) ``p_W`` is the nominal corner plus its offset
``δ_i``, and ``∂p_0/∂δ_i = R_e``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy import sparse

from graycal.errors import InsufficientDataError
from graycal.estimate.batch.robust_covariance import CovarianceInflation, inflation_from_scores, window_scores
from graycal.estimate.batch.sparse_lm import BandedBorderFactor
from graycal.estimate.released_target import ReleasedColumns, release_columns
from graycal.estimate.state.calibration_blocks import lens_parameter_blocks
from graycal.geometry import so3
from graycal.models.camera import camera_model_class


def _chordal_mean(Rs: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


class CamerasOnlyProblem:
    """The bundle adjustment's residuals and sparse Jacobian (module docstring)."""

    def __init__(self, streams, models, params, poses, epochs, fixed):
        self.cams = list(streams)
        self.models = {c: camera_model_class(models[c]) for c in self.cams}
        self.params0 = params
        self.E = len(epochs)
        R_n, t_n = {self.cams[0]: np.eye(3)}, {self.cams[0]: np.zeros(3)}
        for c in self.cams[1:]:
            pairs = [
                (poses[c][e[c]], poses[self.cams[0]][e[self.cams[0]]]) for e in epochs if c in e and self.cams[0] in e
            ]
            if len(pairs) < 3:
                raise InsufficientDataError(
                    c,
                    f"sees the target together with {self.cams[0]} in {len(pairs)} epochs (need 3; are the cameras synchronised?)",
                )
            Rs = np.array([Rc @ R0.T for (Rc, _), (R0, _) in pairs])
            R = _chordal_mean(Rs)
            ts = np.array([tc - R @ t0 for (_, tc), (_, t0) in pairs])
            R_n[c], t_n[c] = R, np.median(ts, axis=0)
        self.R_n0, self.t_n0 = R_n, t_n
        self.t_epoch = np.array([min(float(streams[c].t_s[k]) for c, k in e.items()) for e in epochs])
        self.R_e0, self.t_e0 = np.zeros((self.E, 3, 3)), np.zeros((self.E, 3))
        for i, e in enumerate(epochs):
            c = self.cams[0] if self.cams[0] in e else next(iter(e))
            R, t = poses[c][e[c]]
            self.R_e0[i], self.t_e0[i] = R_n[c].T @ R, R_n[c].T @ (t - t_n[c])
        # observations
        self.obs = {}
        for c in self.cams:
            obs = streams[c].corners
            rows = [(i, np.arange(obs.offsets[e[c]], obs.offsets[e[c] + 1])) for i, e in enumerate(epochs) if c in e]
            sel = np.concatenate([r for _, r in rows])
            self.obs[c] = {
                "epoch": np.concatenate([np.full(r.size, i) for i, r in rows]),
                "uv": obs.uv_px[sel],
                "p_W": obs.p_W_m[sel],
                "corner_id": obs.corner_id[sel],
                "keep": np.ones(sel.size),
                "frames": len(rows),
                "pose_share": sum(6.0 / len(epochs[i]) for i, _ in rows),  # its share of the epochs' pose variables
            }
        # columns: poses, then per camera its free intrinsics and (for n >= 1) extrinsics
        col = 6 * self.E
        self.cols = {}
        for n, c in enumerate(self.cams):
            cls = self.models[c]
            names = lens_parameter_blocks(cls.name)
            free = np.array([i for i, nm in enumerate(names) if nm not in fixed[c]], dtype=int)
            self.cols[c] = {"intr": (col, free)}
            col += free.size
            if n:
                self.cols[c]["extr"] = col
                col += 6
        self.n = self.n_calibration = col
        self.sigma = {c: 1.0 for c in self.cams}
        self.released: ReleasedColumns | None = None

    def release(self, min_frames: int) -> ReleasedColumns | None:
        """Make the target's corners variables (``released_target``), numbered after the
        calibration's columns; None (and nothing changed) when too few corners are seen often."""
        o = [self.obs[c] for c in self.cams]
        frame = np.concatenate([n * self.E + x["epoch"] for n, x in enumerate(o)])  # a distinct key per image
        rel = release_columns(
            np.concatenate([x["corner_id"] for x in o]),
            np.concatenate([x["p_W"] for x in o]),
            frame,
            self.n_calibration,
            min_frames,
        )
        if rel is not None:
            self.released, self.n = rel, self.n_calibration + rel.size
            for x in o:
                x["point"] = rel.rows(x["corner_id"])
        return rel

    def target_share(self, c: str) -> float:
        """Camera ``c``'s share of the released corners' variables (by its corners; 0 when the
        target is nominal), for its noise estimate's degrees of freedom."""
        if self.released is None:
            return 0.0
        total = sum(o["uv"].shape[0] for o in self.obs.values())
        return self.released.size * self.obs[c]["uv"].shape[0] / total

    def unrelease(self) -> None:
        self.released, self.n = None, self.n_calibration

    def points(self, c: str, z: np.ndarray) -> np.ndarray:
        """Camera ``c``'s corners in the target frame: nominal, plus the released offsets."""
        o = self.obs[c]
        if self.released is None:
            return o["p_W"]
        return o["p_W"] + self.released.offsets_m(z)[o["point"]]

    def unpack(self, z):
        d = z[: 6 * self.E].reshape(self.E, 6)
        R_e = self.R_e0 @ so3.exp(d[:, :3])
        t_e = self.t_e0 + d[:, 3:]
        cams = {}
        for c in self.cams:
            col, free = self.cols[c]["intr"]
            p = self.params0[c].copy()
            p[free] += z[col : col + free.size]
            R, t = self.R_n0[c], self.t_n0[c]
            if "extr" in self.cols[c]:
                j = self.cols[c]["extr"]
                R, t = R @ so3.exp(z[j : j + 3]), t + z[j + 3 : j + 6]
            cams[c] = (p, R, t)
        return R_e, t_e, cams

    def _camera(self, c, R_e, t_e, cam, p_W, jac: bool):
        o = self.obs[c]
        p, R, t = cam
        e = o["epoch"]
        p0 = np.einsum("nij,nj->ni", R_e[e], p_W) + t_e[e]
        pn = p0 @ R.T + t
        out = self.models[c].project_params(p, pn, jacobians=jac, validity=False)
        w = o["keep"] / self.sigma[c]
        res = ((out[0] - o["uv"]) * w[:, None]).reshape(-1)
        if not jac:
            return res
        Jp = out[2] * w[:, None, None]  # (N, 2, 3)
        Jpar = out[3] * w[:, None, None]
        JR = Jp @ R
        d_pose = np.concatenate([-np.einsum("nij,njk->nik", JR @ R_e[e], so3.hat(p_W)), JR], axis=2)
        d_extr = np.concatenate([-np.einsum("nij,jk,nkl->nil", Jp, R, so3.hat(p0)), Jp], axis=2)
        return res, d_pose, d_extr, Jpar

    def residuals(self, z):
        R_e, t_e, cams = self.unpack(z)
        return np.concatenate([self._camera(c, R_e, t_e, cams[c], self.points(c, z), False) for c in self.cams])

    def jacobian(self, z):
        R_e, t_e, cams = self.unpack(z)
        rows, cols, vals, r0 = [], [], [], 0
        for c in self.cams:
            _, d_pose, d_extr, Jpar = self._camera(c, R_e, t_e, cams[c], self.points(c, z), True)
            N = d_pose.shape[0]
            rr = r0 + np.arange(2 * N).reshape(N, 2)
            e = self.obs[c]["epoch"]
            blocks = [(6 * e[:, None] + np.arange(6), d_pose)]
            col, free = self.cols[c]["intr"]
            blocks.append((np.broadcast_to(col + np.arange(free.size), (N, free.size)), Jpar[:, :, free]))
            if "extr" in self.cols[c]:
                blocks.append((np.broadcast_to(self.cols[c]["extr"] + np.arange(6), (N, 6)), d_extr))
            if self.released is not None:  # ∂r/∂δ = (∂r/∂t_e) R_e
                blocks.append((self.released.columns[self.obs[c]["point"]], d_pose[:, :, 3:] @ R_e[e]))
            for cc, vv in blocks:
                rr3 = np.repeat(rr[:, :, None], cc.shape[1], axis=2)
                cc3 = np.repeat(cc[:, None, :], 2, axis=1)
                used = cc3 >= 0  # a held coordinate has no column
                rows.append(rr3[used])
                cols.append(cc3[used])
                vals.append(vv[used])
            r0 += 2 * N
        return sparse.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r0, self.n)
        )

    def information(self, J: sparse.csr_matrix) -> BandedBorderFactor:
        """The factor of ``JᵀJ = [[B, C], [Cᵀ, D]]``, ``B`` the block-diagonal (6x6 per epoch) pose
        information - banded with half-bandwidth 5: the camera columns' covariance is its
        border covariance ``S⁻¹``, ``S = D - Cᵀ B⁻¹ C``."""
        return BandedBorderFactor((J.T @ J).tocsr(), 6 * self.E, 5)

    def row_keep(self) -> np.ndarray:
        """1 for every kept corner's two rows, 0 for a dropped one's (residual order)."""
        return np.concatenate([np.repeat(self.obs[c]["keep"], 2) for c in self.cams])

    def row_epochs(self) -> np.ndarray:
        return np.concatenate([np.repeat(self.obs[c]["epoch"], 2) for c in self.cams])


def epoch_inflation(
    prob: CamerasOnlyProblem,
    J: sparse.csr_matrix,
    f: np.ndarray,
    info: BandedBorderFactor,
    window_s: float,
    n_probes: int = 4,
) -> CovarianceInflation:
    """``robust_covariance``'s variance ratios for the camera columns, with the rows clustered by
    their epoch's time in windows of ``window_s``; the white draws' residuals
    ``ε - J H⁻¹ Jᵀ ε`` from the same factor. A ratio depends on its own column only, so the
    released points' columns (hundreds, rows x columns dense) are left out: factor 1."""
    t = prob.t_epoch - prob.t_epoch.min()
    cluster = np.floor(t / window_s).astype(int)[prob.row_epochs()]
    nc = prob.n_calibration - 6 * prob.E  # the calibration's border columns (not the released points')
    JA = np.asarray(J @ np.vstack(info.border_columns())[:, :nc])
    G = window_scores(J, info.solve, JA, f, cluster, prob.row_keep(), n_probes)
    k = inflation_from_scores(G, np.zeros(nc), 2, window_s)
    extra = info.border_covariance().shape[0] - nc  # released points: factor 1, not reported
    return replace(
        k, variance_ratio=np.r_[k.variance_ratio, np.ones(extra)], null_std=np.r_[k.null_std, np.zeros(extra)]
    )
