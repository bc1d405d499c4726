"""The refinement's whitened least-squares problem over one trajectory, the IMU and any number
of cameras (the math is in ``refine``'s module docstring).

``z = [control points (δr, δp) x n | δx_cal]``; the calibration layout holds the IMU's and
the target's blocks once (plain names: ``gyro_scale``, ``gravity_dir``, ...) and each camera's
own blocks under ``block_key(camera, name)`` (``("cam1", "R_C_I")``, labelled ``cam1/R_C_I``). Residuals
``[corners of camera 0, camera 1, ... | IMU samples | prior]``.
"""

from __future__ import annotations

import numpy as np

from graycal._numba import njit
from graycal.data.recording import Recording
from graycal.errors import EstimationError, InputError
from graycal.estimate.batch.bspline import UniformBSpline
from graycal.estimate.batch.corner_set import CameraCorners, CornerSet
from graycal.estimate.batch.normal_equations import BlockJacobian, RowBlocks, SplineRowBlocks
from graycal.estimate.batch.observability import hold_sigma
from graycal.estimate.filter.calib_filter import FilterResult
from graycal.estimate.state.calibration_blocks import BLOCKS_BY_NAME, CALIBRATION_BLOCKS, CAMERA_BLOCKS, TRIAD_PARTS
from graycal.estimate.state.layout import Block, BlockKey, StateLayout
from graycal.geometry import so3
from graycal.models.imu import discretise_density, imu_measurement, specific_force, triad_matrix
from graycal.models.params import NoiseParams

_SPLINE_MARGIN_S = 0.1  # spline domain beyond the first / last corner time


def block_key(camera: str, name: str) -> BlockKey:
    """The refinement layout's key of calibration block ``name``: ``(camera, name)`` for a
    camera's own blocks, the plain name for the IMU's and the target's (shared by the cameras)."""
    return (camera, name) if BLOCKS_BY_NAME[name].per_camera else name


def corner_group(camera: str, cameras) -> str:
    """Noise group (variance component) of a camera's corners: ``corners``, or ``corners/camN``
    when several cameras are refined together."""
    return "corners" if len(cameras) == 1 else f"corners/{camera}"


def knots_for_rate(imu_rate_hz: float) -> float:
    """Default knot density: half the IMU rate, at most 100 per second. A degree-5 spline with
    knot spacing ``h`` follows motion up to roughly ``1 / (6 h)`` Hz; at 20 knots/s hand-held
    recordings (EuRoC's) leave IMU residuals 50x their noise, at 100 knots/s they match it,
    and a smooth simulated motion gives the same estimates at 20 and 50 (docs/method.md).
    More than half the IMU rate leaves the spline undetermined between samples."""
    return float(min(round(0.5 * imu_rate_hz, 3), 100.0))


def _joint_layout(filters: dict[str, FilterResult]):
    """The calibration layout over every camera's filter run, its start ``x``, the 1-sigma of
    each tangent entry at the start, and per camera the map from its filter layout's
    calibration tangent indices to the joint ones."""
    blocks, fixed, x, sig, maps = [], {}, [], [], {}
    seen = set()
    for cam, filt in filters.items():
        L = filt.layout
        sd = np.sqrt(np.clip(np.diag(filt.P), 0.0, None))
        for b in L.blocks:
            if b.name not in CALIBRATION_BLOCKS:
                continue
            key = block_key(cam, b.name)
            if key not in seen:
                seen.add(key)
                blocks.append(Block(b.name, b.kind, b.size, cam if key != b.name else None))
                x.append(filt.x[L.storage_slice(b.name)])
                sig.append(sd[L.tangent_slice(b.name)])
        for n, v in L.fixed.items():
            if n in CALIBRATION_BLOCKS:
                fixed.setdefault(block_key(cam, n), v)
    layout = StateLayout(tuple(blocks), fixed)
    for cam, filt in filters.items():
        names = [n for n in filt.layout.names() if n in CALIBRATION_BLOCKS]
        maps[cam] = np.concatenate(
            [np.arange(layout.tangent_size)[layout.tangent_slice(block_key(cam, n))] for n in names]
        )
    return layout, np.concatenate(x), np.concatenate(sig), maps


@njit(cache=True)
def _add_motion_columns(Jm, d, w, off):  # pragma: no cover - compiled
    """``Jm[n, a, 6 j + off + e] += d[n, a, e] w[n, j]`` (a local derivative spread over the
    spline's control points), in place."""
    N, R, E = d.shape
    k1 = w.shape[1]
    for n in range(N):
        for a in range(R):
            for j in range(k1):
                wj = w[n, j]
                for e in range(E):
                    Jm[n, a, 6 * j + off + e] += d[n, a, e] * wj


class RefineProblem:
    """The whitened residual vector ``[corners, IMU samples, prior]`` over ``z = [c_r, c_p, δx_cal]``.

    ``filters``: camera -> its filter run (per-frame motion, calibration start and 1-sigma);
    the first camera's run gives the shared IMU blocks' start. ``prior``: camera -> (block
    values with the table's names, tangent 1-sigma in that run's layout order), or None."""

    def __init__(
        self,
        rec: Recording,
        filters: dict[str, FilterResult],
        noise: NoiseParams,
        prior: dict | None,
        knots_per_second: float | None,
    ):
        for filt in filters.values():
            h = filt.history
            if h.frame_index is None or h.frame_index.size < 10:
                raise EstimationError("refinement needs the filter's per-frame motion (at least 10 frames)")
        self.cameras = tuple(filters)
        first = filters[self.cameras[0]]
        self.cal_layout, self.x_cal0, sd, self.tangent_maps = _joint_layout(filters)
        self.nc = self.cal_layout.tangent_size
        self.start_sigma = sd  # the filter runs' 1-sigma of each calibration tangent entry
        self.fd_step = np.maximum(1e-4 * sd, 1e-12)  # calibration columns' differences: 1e-4 of the filter's 1-sigma
        cam_keys = [block_key(c, n) for c in self.cameras for n in CAMERA_BLOCKS]
        self.imu_idx = np.setdiff1d(np.arange(self.nc), self.cal_layout.tangent_indices(cam_keys))
        self.prior = None if prior is None else self._joint_prior(prior)
        self.gravity_m_s2 = float(np.linalg.norm(first.calibration.imu.gravity_in_target))
        c0 = self.cal_layout.unpack(self.x_cal0)
        corners = [CameraCorners.of(rec, cam, filters[cam]) for cam in self.cameras]
        t_rows = np.concatenate([k.row_times(self.camera_view(c0, k.camera)) for k in corners])
        imu = rec.imu
        t_a = max(float(t_rows.min()) - _SPLINE_MARGIN_S, float(imu.t_s[0]))
        t_b = min(float(t_rows.max()) + _SPLINE_MARGIN_S, float(imu.t_s[-1]))
        keep = (imu.t_s >= t_a) & (imu.t_s <= t_b)
        self.t_imu, self.y_g, self.y_a = imu.t_s[keep], imu.gyro_rad_s[keep], imu.accel_m_s2[keep]
        rate = float(1.0 / np.median(np.diff(imu.t_s)))
        self.rate = rate
        self.sigma_g = discretise_density(noise.gyro_noise_density, rate)
        self.sigma_a = discretise_density(noise.accel_noise_density, rate)
        if knots_per_second is None:
            knots_per_second = knots_for_rate(rate)
        if knots_per_second > 0.5 * rate * (1 + 1e-6):
            raise InputError(
                "knots_per_second",
                f"{knots_per_second:g} is more than half the IMU rate ({rate:.0f} Hz): "
                f"the trajectory spline would not be determined between samples; use at most {0.5 * rate:g}",
            )
        self.knots_per_second = float(knots_per_second)
        self.spline = UniformBSpline.covering(t_a, t_b, knots_per_second)
        self.n = self.spline.n_control
        self.imu_w = [self.spline.weights(self.t_imu, d) for d in (0, 1, 2)]
        self.c_r0, self.c_p0 = self._initial_spline([f.history for f in filters.values()])
        self.sets, row0 = [], 0
        for k in corners:
            cols = self.cal_layout.tangent_indices([block_key(k.camera, n) for n in CAMERA_BLOCKS])
            s = CornerSet(k, noise.pixel_noise_std_px, row0, cols, self._compact(cols, k.camera), self.spline, self.R_0)
            self.sets.append(s)
            row0 += s.n_rows
        self.n_cam = row0
        self.n_imu = 6 * self.t_imu.size
        self.n_prior = self.nc if self.prior is not None else 0
        self.n_motion = 6 * self.n

    # ------------------------------------------------------------------ set-up
    def _joint_prior(self, prior: dict) -> tuple[np.ndarray, np.ndarray]:
        """Start values and tangent 1-sigma of the prior in the joint layout (shared blocks
        from the first camera's)."""
        values, sigma = {}, np.full(self.nc, np.nan)
        for cam in reversed(self.cameras):  # the first camera's shared values written last
            v, s = prior[cam]
            values |= {block_key(cam, n): a for n, a in v.items()}
            sigma[self.tangent_maps[cam]] = np.asarray(s, dtype=float)
        return self.cal_layout.pack(values), sigma

    def hold(self, indices: np.ndarray) -> None:
        """Hold the calibration tangent entries ``indices`` at their prior's value (the start's
        where there is no prior) with ``observability.hold_sigma``'s 1-sigma: a prior row is
        added, or the existing one tightened, for each."""
        if self.prior is None:
            self.prior = (self.x_cal0.copy(), np.full(self.nc, np.inf))
            self.n_prior = self.nc
        x_prior, s = self.prior
        s = s.copy()
        s[indices] = hold_sigma(s, self.start_sigma, indices)
        self.prior = (x_prior, s)

    def _initial_spline(self, histories) -> tuple[np.ndarray, np.ndarray]:
        """Control points fitted to the filter runs' per-frame attitude, position and velocity
        (every camera's run, in time order)."""
        h0 = histories[0]
        self.R_0 = h0.R_W_I[h0.t_s.size // 2]
        t = np.concatenate([h.t_s for h in histories])
        order = np.argsort(t, kind="stable")
        R_W_I = np.concatenate([h.R_W_I for h in histories])[order]
        p = np.concatenate([h.p_W_I for h in histories])[order]
        v = np.concatenate([h.v_W_I for h in histories])[order]
        t = t[order]
        r = so3.log(np.swapaxes(self.R_0, -1, -2) @ R_W_I)
        for k in range(1, r.shape[0]):  # unwrap: the equivalent rotation vector nearest the previous one
            th = np.linalg.norm(r[k])
            if th > 1e-9:
                cands = r[k] + np.outer(2.0 * np.pi * np.array([-1.0, 0.0, 1.0]), r[k] / th)
                r[k] = cands[np.argmin(np.linalg.norm(cands - r[k - 1], axis=1))]
        return self.spline.fit(t, r), self.spline.fit(t, p, rate_t=t, rates=v)

    def _compact(self, idx: np.ndarray, camera: str | None = None) -> dict[str, slice]:
        """``name -> slice`` of each calibration block's columns within the sorted column subset
        ``idx`` (a camera's or the IMU's; a block's columns are contiguous in it), keyed by the
        table's names (``camera``'s own blocks) or by the layout's (``camera`` None)."""
        out = {}
        for b in self.cal_layout.blocks:
            sl = self.cal_layout.tangent_slice(b.key)
            pos = int(np.searchsorted(idx, sl.start))
            if pos < idx.size and idx[pos] == sl.start and (camera is None or b.camera in (None, camera)):
                out[b.name if camera is not None else b.label] = slice(pos, pos + sl.stop - sl.start)
        return out

    # ------------------------------------------------------------------ parameterisation
    def split(self, z: np.ndarray):
        n = self.n
        dm = z[: 6 * n].reshape(n, 6)  # control point i: columns 6 i .. 6 i + 5 = (δr, δp), a banded motion block
        vals = self.cal_layout.unpack(self.cal_layout.boxplus(self.x_cal0, z[6 * n :]))
        return self.c_r0 + dm[:, :3], self.c_p0 + dm[:, 3:], vals

    def camera_view(self, vals: dict, camera: str) -> dict:
        """``camera``'s calibration blocks under the table's plain names (what a corner set reads)."""
        return {n: vals[block_key(camera, n)] for n in CAMERA_BLOCKS}

    def _gravity(self, c: dict) -> np.ndarray:
        return self.gravity_m_s2 * c["gravity_dir"][:, 2]

    # ------------------------------------------------------------------ residual blocks
    def imu_residuals(self, c_r, c_p, c: dict, local: bool = False):
        """``(r_g, r_a)`` per sample -> (6 N,); with ``local`` also their derivatives w.r.t.
        ``r, ṙ, p̈`` at each sample (three (N, 6, 3) arrays) and the sample quantities the
        calibration columns reuse (``R``, ``ω``, ``f``)."""
        (i0, w0), (i1, w1), (i2, w2) = self.imu_w
        sp = self.spline
        r, rd, pdd = sp.evaluate(c_r, i0, w0), sp.evaluate(c_r, i1, w1), sp.evaluate(c_p, i2, w2)
        Jr = so3.right_jacobian(r)
        omega = np.einsum("nij,nj->ni", Jr, rd)
        R = self.R_0 @ so3.exp(r)
        f = specific_force(R, pdd, self._gravity(c))
        gyro, accel = (tuple(c[f"{s}_{k}"] for k in TRIAD_PARTS) for s in ("gyro", "accel"))
        y = imu_measurement(omega, f, gyro, accel)
        res = np.concatenate([(self.y_g - y[:, :3]) / self.sigma_g, (self.y_a - y[:, 3:]) / self.sigma_a], axis=1)
        if not local:
            return res.reshape(-1)
        Tg = triad_matrix(c["gyro_scale"], c["gyro_misalignment"]) / self.sigma_g
        Ta = triad_matrix(c["accel_scale"], c["accel_misalignment"]) / self.sigma_a
        N = r.shape[0]
        d_r, d_rd, d_pdd = (np.zeros((N, 6, 3)) for _ in range(3))
        eps = 1e-6
        for a in range(3):  # ∂ω/∂r by central differences
            e = np.zeros(3)
            e[a] = eps
            dw = (
                np.einsum("nij,nj->ni", so3.right_jacobian(r + e), rd)
                - np.einsum("nij,nj->ni", so3.right_jacobian(r - e), rd)
            ) / (2 * eps)
            d_r[:, :3, a] = -dw @ Tg.T
        d_rd[:, :3, :] = -np.einsum("ij,njk->nik", Tg, Jr)
        d_r[:, 3:, :] = -np.einsum("ij,njk,nkl->nil", Ta, so3.hat(f), Jr)
        d_pdd[:, 3:, :] = -np.einsum("ij,nkj->nik", Ta, R)
        return res.reshape(-1), d_r, d_rd, d_pdd, {"R": R, "omega": omega, "f": f}

    def camera_residuals(self, c_r, c_p, vals: dict) -> np.ndarray:
        """Every camera's whitened corner residuals, in set order (n_cam,)."""
        return np.concatenate([s.residuals(c_r, c_p, self.camera_view(vals, s.camera)) for s in self.sets])

    def corner_chi2(self, z: np.ndarray) -> list[np.ndarray]:
        """Per camera ``|uv_model - uv|² / σ_px²`` of every corner, dropped ones included."""
        c_r, c_p, vals = self.split(z)
        return [s.chi2(c_r, c_p, self.camera_view(vals, s.camera)) for s in self.sets]

    def motion_densities(self, z: np.ndarray) -> tuple[float, float]:
        """The motion prior's densities that this trajectory implies: under the filter's model the
        jerk is a Wiener process, ``j(t + Δ) - j(t) ~ N(0, q² Δ)`` per axis, so
        ``q² = mean |Δj|² / (3 Δ)`` over the spline's third derivative sampled at its knots
        (position in W; the rotation vector's for the angular chain, which is the body's for the
        small rotations about ``R_0`` that matter here)."""
        c_r, c_p, _ = self.split(z)
        t = self.spline.t0_s + self.spline.h_s * np.arange(self.spline.n_segments + 1)
        t = t[(t >= self.t_imu[0]) & (t <= self.t_imu[-1])]
        i, w = self.spline.weights(t, 3)
        dt = self.spline.h_s

        def q(c):
            j = self.spline.evaluate(c, i, w)
            return float(np.sqrt(np.mean(np.sum(np.diff(j, axis=0) ** 2, axis=1)) / (3.0 * dt)))

        return q(c_p), q(c_r)

    def group_rows(self) -> dict[str, np.ndarray]:
        """Row indices of the residual vector per noise group: each camera's kept corners' rows,
        the gyro's and the accelerometer's."""
        out = {}
        for s in self.sets:
            kept = np.flatnonzero(s.corner_keep > 0)
            out[corner_group(s.camera, self.cameras)] = s.row0 + (2 * kept[:, None] + np.arange(2)).ravel()
        imu = self.n_cam + 6 * np.arange(self.t_imu.size)[:, None]
        return out | {"gyro": (imu + np.arange(3)).ravel(), "accel": (imu + 3 + np.arange(3)).ravel()}

    def prior_residuals(self, x_cal: np.ndarray) -> np.ndarray:
        if self.prior is None:
            return np.zeros(0)
        x_prior, sigma = self.prior
        return self.cal_layout.boxminus(x_cal, x_prior) / sigma

    def residuals(self, z: np.ndarray) -> np.ndarray:
        c_r, c_p, c = self.split(z)
        x_cal = self.cal_layout.boxplus(self.x_cal0, z[6 * self.n :])
        return np.concatenate(
            [self.camera_residuals(c_r, c_p, c), self.imu_residuals(c_r, c_p, c), self.prior_residuals(x_cal)]
        )

    # ------------------------------------------------------------------ Jacobian
    def _tangent_map(self, dz: np.ndarray) -> dict[str, np.ndarray]:
        """``∂(x_cal0 ⊞ dz)/∂dz`` per manifold block as the right-perturbation Jacobian: the
        tangent step ``J_r(dz_b)`` (``rot``: 3x3, ``dir``: 3x2) that a change of ``dz_b`` makes
        at the current value; identity for vector blocks (not listed)."""
        out = {}
        for b in self.cal_layout.blocks:
            if b.kind == "vec":
                continue
            d = np.zeros(3)
            d[: b.tangent] = dz[self.cal_layout.tangent_slice(b.key)]
            out[b.key] = so3.right_jacobian(d)[:, : b.tangent]
        return out

    def imu_calibration_columns(self, c: dict, dz: np.ndarray, at: dict) -> np.ndarray:
        """``∂res_imu/∂dz_cal`` on the IMU's columns ``imu_idx`` (M, 6, |imu_idx|), analytic, for ``y = S (M x) + b`` per triad
        (``x = ω`` for the gyro, ``f = Rᵀ (p̈ - g)`` for the accelerometer): ``∂y_i/∂s_i =
        (M x)_i``, ``∂y_0/∂m_0 = s_0 x_1``, ``∂y_0/∂m_1 = s_0 x_2``, ``∂y_1/∂m_2 = s_1 x_2``,
        ``∂y/∂b = I``, and gravity ``g = |g| R_g e_z`` moves ``f`` by ``-Rᵀ |g| [-R_g e_y, R_g e_x]``
        per unit of its 2-D tangent. Residuals are ``(y_meas - y) / σ``, hence the signs."""
        L, R = self.cal_layout, at["R"]
        xs = {"gyro": at["omega"], "accel": at["f"]}
        out = np.zeros((R.shape[0], 6, self.imu_idx.size))
        S = self._compact(self.imu_idx)
        for rows, s, sigma in ((slice(0, 3), "gyro", self.sigma_g), (slice(3, 6), "accel", self.sigma_a)):
            x, scale, m = xs[s], c[f"{s}_scale"], c[f"{s}_misalignment"]
            o = out[:, rows, :]
            if f"{s}_scale" in L:
                Mx = np.stack([x[:, 0] + m[0] * x[:, 1] + m[1] * x[:, 2], x[:, 1] + m[2] * x[:, 2], x[:, 2]], axis=1)
                j = S[f"{s}_scale"].start
                for a in range(3):
                    o[:, a, j + a] = -Mx[:, a] / sigma
            if f"{s}_misalignment" in L:
                j = S[f"{s}_misalignment"].start
                o[:, 0, j] = -scale[0] * x[:, 1] / sigma
                o[:, 0, j + 1] = -scale[0] * x[:, 2] / sigma
                o[:, 1, j + 2] = -scale[1] * x[:, 2] / sigma
            if f"{s}_bias" in L:
                j = S[f"{s}_bias"].start
                for a in range(3):
                    o[:, a, j + a] = -1.0 / sigma
        if "gravity_dir" in L:
            Rg = c["gravity_dir"]
            dg = (
                self.gravity_m_s2
                * np.column_stack([-Rg[:, 1], Rg[:, 0]])
                @ self._tangent_map(dz)["gravity_dir"][:2, :2]
            )
            df = -np.einsum("nji,jk->nik", R, dg)  # (M, 3, 2)
            Ta = triad_matrix(c["accel_scale"], c["accel_misalignment"]) / self.sigma_a
            out[:, 3:, S["gravity_dir"]] = -np.einsum("ij,njk->nik", Ta, df)
        return out

    def _motion_block(self, rot, pos) -> tuple[np.ndarray, np.ndarray]:
        """Row blocks' motion part: ``Σ_q ∂res/∂q(t) w_q,j`` on control points ``i + j`` as
        ``(start i (N,), Jm (N, R, 36))`` with columns ``6 j + (0..2: δr, 3..5: δp)``.
        ``rot``, ``pos``: ``(derivatives, weights)`` of the rotation and position splines, lists
        of (N, R, 3) local derivatives and of their spline weights ``(i, w)``."""
        (d_r, iw_r), (d_p, iw_p) = rot, pos
        i = (iw_r or iw_p)[0][0]
        N, R = (d_r or d_p)[0].shape[:2]
        k1 = self.spline.degree + 1
        Jm = np.zeros((N, R, 6 * k1))
        for derivs, weights, off in ((d_r, iw_r, 0), (d_p, iw_p, 3)):
            for d, (_, w) in zip(derivs, weights):
                _add_motion_columns(Jm, np.ascontiguousarray(d), np.ascontiguousarray(w), off)
        return i, Jm

    def _corner_group(self, s, c_r, c_p, vals: dict, tmap: dict) -> list:
        """The corner set ``s``'s rows as one spline row block (``Jm = w ⊗ V``, one spline
        evaluation per corner): every corner's rows, the dropped ones masked out."""
        view = self.camera_view(vals, s.camera)
        cam_tmap = {n: tmap[block_key(s.camera, n)] for n in ("R_C_I",) if block_key(s.camera, n) in tmap}
        V, iw, d_cam = s.local_jacobian(c_r, c_p, view, cam_tmap)
        keep = s.corner_keep
        mask = None if np.all(keep == 1.0) else keep.copy()
        return [SplineRowBlocks(s.row0, 2, 0, iw[0], iw[1], V, d_cam, s.cols, mask)]

    def _imu_groups(self, c_r, c_p, c: dict, dz: np.ndarray) -> dict:
        """The gyro's and the accelerometer's rows as row blocks."""
        _, di_r, di_rd, di_pdd, at_imu = self.imu_residuals(c_r, c_p, c, local=True)
        d_imu = self.imu_calibration_columns(c, dz, at_imu)
        out = {}
        for name, rows in (("gyro", slice(0, 3)), ("accel", slice(3, 6))):
            i_m, Jm = self._motion_block(
                ([di_r[:, rows], di_rd[:, rows]], self.imu_w[:2]), ([di_pdd[:, rows]], self.imu_w[2:])
            )
            out[name] = [
                RowBlocks(self.n_cam, 6, rows.start, i_m, Jm, np.ascontiguousarray(d_imu[:, rows]), self.imu_idx)
            ]
        return out

    def jacobian(self, z: np.ndarray) -> BlockJacobian:
        """``∂f/∂z`` as row blocks (``normal_equations``): each camera's corner rows, the gyro
        and accelerometer rows, the calibration columns analytic (``CornerSet.calibration_columns``,
        :meth:`imu_calibration_columns`), the prior's by forward differences (a handful of rows)."""
        c_r, c_p, c = self.split(z)
        dz = z[6 * self.n :]
        tmap = self._tangent_map(dz)
        groups = {corner_group(s.camera, self.cameras): self._corner_group(s, c_r, c_p, c, tmap) for s in self.sets}
        groups |= self._imu_groups(c_r, c_p, c, dz)
        prior = None
        if self.prior is not None:
            base = self.prior_residuals(self.cal_layout.boxplus(self.x_cal0, dz))
            Jp = np.zeros((self.n_prior, self.nc))
            for col in range(self.nc):
                e = dz.copy()
                e[col] += self.fd_step[col]
                Jp[:, col] = (self.prior_residuals(self.cal_layout.boxplus(self.x_cal0, e)) - base) / self.fd_step[col]
            prior = (self.n_cam + self.n_imu, Jp)
        return BlockJacobian(6 * self.n, self.nc, self.n_cam + self.n_imu + self.n_prior, groups, prior)
