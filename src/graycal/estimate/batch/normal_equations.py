"""The refinement's normal equations assembled directly in banded-plus-border form.

The refinement's Jacobian ``J`` (rows: whitened residuals, columns ``z = [motion | calibration]``)
comes in *row blocks*: block ``k`` of a group has ``R`` rows (2 per corner, 3 per gyro or
accelerometer sample) that touch 36 motion columns - spline control points ``i_k .. i_k + 5``,
``(δr, δp)`` each, columns ``6 i_k .. 6 i_k + 35`` - and a few calibration columns ``cols``
(the camera's for corners, the IMU's for the triads). With ``Jm_k (R, 36)`` and
``Jc_k (R, |cols|)`` the information and the gradient are

    A = [[B, C], [Cᵀ, D]] = Σ_k J_kᵀ W_k J_k,        g = Σ_k J_kᵀ W_k f_k

with ``B`` banded (half-bandwidth ``u = 35``: a row couples control points at most 5 apart),
``C = Σ Jm_kᵀ W Jc_k`` (motion x calibration) and ``D = Σ Jc_kᵀ W Jc_k``. ``B`` and ``C`` are
accumulated by a compiled loop over the rows (``_accumulate``), ``D`` and the calibration
gradient by one matrix product per group. No sparse matrix is formed: on the 72-s EuRoC
recording ``J`` has 27 M non-zeros, whose sparse ``JᵀJ`` cost more than the solve.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
from scipy import sparse

from graycal._numba import njit

BAND_WIDTH = 36  # motion columns a row touches: 6 control points x (δr, δp)


@njit(cache=True)
def _accumulate(abT, C, g, start, Jm, Jc, cols, f, u):  # pragma: no cover - compiled
    """``B += Σ Jmᵀ Jm`` into the transposed LAPACK upper band ``abT (m, u + 1)``
    (``abT[j, u + i - j] = B[i, j]``: a block's 36 x 36 product lands in 36 neighbouring rows),
    ``C[:, cols] += Σ Jmᵀ Jc`` and ``g_motion += Σ Jmᵀ f``, in place. Each block's products are
    summed over its rows in local arrays first - ``MT[q, p] = Σ_a Jm[a, q] Jm[a, p]`` for
    ``p <= q``, so that the inner loops and the writes run along contiguous rows - and skip the
    motion columns a row does not touch (a gyro sample: the 18 position columns)."""
    K, R, W = Jm.shape
    nk = Jc.shape[2]
    MT = np.zeros((W, W))
    N = np.zeros((W, nk))
    h = np.zeros(W)
    for k in range(K):
        c0 = 6 * start[k]
        MT[:, :] = 0.0
        N[:, :] = 0.0
        h[:] = 0.0
        for a in range(R):
            x = Jm[k, a]
            y = Jc[k, a]
            fa = f[k, a]
            for q in range(W):
                xq = x[q]
                if xq == 0.0:
                    continue
                row = MT[q]
                for p in range(q + 1):
                    row[p] += xq * x[p]
                nrow = N[q]
                for j in range(nk):
                    nrow[j] += xq * y[j]
                h[q] += xq * fa
        for q in range(W):
            brow = abT[c0 + q]
            mrow = MT[q]
            o = u - q
            for p in range(q + 1):
                brow[o + p] += mrow[p]
            crow = C[c0 + q]
            nrow = N[q]
            for j in range(nk):
                crow[cols[j]] += nrow[j]
            g[c0 + q] += h[q]


@njit(cache=True)
def _band_matvec(ab, x, y):  # pragma: no cover - compiled
    u, m = ab.shape[0] - 1, ab.shape[1]
    p = x.shape[1]
    for j in range(m):
        a = ab[u, j]
        for c in range(p):
            y[j, c] += a * x[j, c]
        for d in range(1, min(u, j) + 1):
            a = ab[u - d, j]  # B[j - d, j]
            if a == 0.0:
                continue
            i = j - d
            for c in range(p):
                y[i, c] += a * x[j, c]
                y[j, c] += a * x[i, c]


@njit(cache=True)
def _accumulate_spline_rows(abT, C, g, start, w, V, Jc, cols, f, u, keep):  # pragma: no cover - compiled
    """As ``_accumulate`` for rows whose motion part is one spline evaluation,
    ``Jm[a, 6 j + e] = w[j] V[a, e]``: per block ``M = Σ_a V_a V_aᵀ``, ``N = Σ_a V_a Jc_a``,
    ``h = Σ_a V_a f_a`` and ``B[6j + e, 6j' + e'] += w_j w_j' M[e, e']``. Consecutive blocks at
    the same time (same control points and weights: a global-shutter frame's corners) are
    summed before they are written. Blocks with ``keep[k] == 0`` (dropped corners) are skipped."""
    K, R, E = V.shape
    k1 = w.shape[1]
    nk = Jc.shape[2]
    M = np.zeros((E, E))
    N = np.zeros((E, nk))
    h = np.zeros(E)
    for k in range(K):
        for a in range(R if keep[k] != 0.0 else 0):
            for e in range(E):
                ve = V[k, a, e]
                if ve == 0.0:
                    continue
                for e2 in range(E):
                    M[e, e2] += ve * V[k, a, e2]
                for j in range(nk):
                    N[e, j] += ve * Jc[k, a, j]
                h[e] += ve * f[k, a]
        last = k == K - 1
        if not last and start[k + 1] == start[k]:
            same = True
            for j in range(k1):
                if w[k + 1, j] != w[k, j]:
                    same = False
                    break
            if same:
                continue  # the next block has the same weights: keep summing
        c0 = 6 * start[k]
        for j in range(k1):
            wj = w[k, j]
            if wj == 0.0:
                continue
            for e in range(E):
                col_i = 6 * j + e
                for j2 in range(j, k1):
                    ww = wj * w[k, j2]
                    for e2 in range(E):
                        col_q = 6 * j2 + e2
                        if col_q < col_i:
                            continue
                        abT[c0 + col_q, u + col_i - col_q] += ww * M[e, e2]
                for jj in range(nk):
                    C[c0 + col_i, cols[jj]] += wj * N[e, jj]
                g[c0 + col_i] += wj * h[e]
        M[:, :] = 0.0
        N[:, :] = 0.0
        h[:] = 0.0


def band_matvec(ab: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``B x`` for the symmetric ``B`` in LAPACK upper band storage ``ab (u + 1, m)``
    (``ab[u + i - j, j] = B[i, j]``); ``x (m,)`` or ``(m, p)``."""
    xm = np.ascontiguousarray(x.reshape(x.shape[0], -1), dtype=float)
    y = np.zeros_like(xm)
    _band_matvec(ab, xm, y)
    return y.reshape(x.shape)


@dataclass(frozen=True, eq=False)
class NormalSystem:
    """``A = [[B, C], [Cᵀ, D]]`` with ``B`` in LAPACK upper band storage ``ab (u + 1, m)``.

    ``ab`` may be in either memory order. The Jacobian's systems hold it column-major (the
    transpose of the kernels' ``(m, u + 1)`` sums, LAPACK's own layout), so no 12-MB transpose
    is made per system; every method here keeps the order it is given."""

    ab: np.ndarray
    C: np.ndarray  # (m, nc)
    D: np.ndarray  # (nc, nc)

    @property
    def m(self) -> int:
        return self.ab.shape[1]

    @property
    def shape(self) -> tuple[int, int]:
        n = self.m + self.D.shape[0]
        return (n, n)

    def diagonal(self) -> np.ndarray:
        return np.concatenate([self.ab[-1], np.diag(self.D)])

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        x1, x2 = x[: self.m], x[self.m :]
        return np.concatenate([band_matvec(self.ab, x1) + self.C @ x2, self.C.T @ x1 + self.D @ x2])

    def to_sparse(self) -> sparse.csc_matrix:
        """The full symmetric matrix (tests, small problems)."""
        u, m = self.ab.shape[0] - 1, self.m
        B = sparse.diags([self.ab[u - d, d:] for d in range(u + 1)], list(range(u + 1)), shape=(m, m))
        B = B + sparse.triu(B, 1).T
        return sparse.bmat(
            [[B, sparse.csr_matrix(self.C)], [sparse.csr_matrix(self.C.T), sparse.csr_matrix(self.D)]]
        ).tocsc()


class _Rows:
    """Where a group's blocks sit in the residual vector: block ``k``'s rows are
    ``row0 + stride k + offset + a`` (the gyro and the accelerometer share a sample's 6 rows:
    stride 6, offsets 0 and 3)."""

    def _KR(self) -> tuple[int, int]:
        return self.Jc.shape[:2]

    def rows(self) -> np.ndarray:
        K, R = self._KR()
        return (self.row0 + self.stride * np.arange(K)[:, None] + self.offset + np.arange(R)).ravel()

    def take(self, v: np.ndarray) -> np.ndarray:
        """This group's entries of a residual-length vector ``(n_rows, ...)``, as a view
        ``(K, R, ...)``."""
        K, R = self._KR()
        rows = v[self.row0 : self.row0 + self.stride * K].reshape(K, self.stride, *v.shape[1:])
        return rows[:, self.offset : self.offset + R]


@dataclass(frozen=True, eq=False)
class RowBlocks(_Rows):
    """One group's rows of ``J`` in blocks (module docstring): ``start (K,)`` first control
    point, ``Jm (K, R, 36)``, ``Jc (K, R, |cols|)`` on calibration columns ``cols``."""

    row0: int
    stride: int
    offset: int
    start: np.ndarray
    Jm: np.ndarray
    Jc: np.ndarray
    cols: np.ndarray

    def motion(self) -> np.ndarray:
        return self.Jm


@dataclass(frozen=True, eq=False)
class SplineRowBlocks(_Rows):
    """Row blocks whose motion part is one spline evaluation (a corner at its row time):
    ``Jm[k, a, 6 j + e] = w[k, j] V[k, a, e]`` with ``V = [∂res/∂r, ∂res/∂p] (K, R, 6)`` and the
    spline weights ``w (K, 6)``; ``Jm`` is formed only when asked for (:meth:`motion`).
    ``V_all``, ``Jc_all``: every block's rows; ``mask`` (K,) of 0/1 keeps some of them (dropped
    corners' rows are zero in ``V`` and ``Jc``; None keeps all), so that a new mask needs no new
    evaluation (:meth:`BlockJacobian.reweighted`)."""

    row0: int
    stride: int
    offset: int
    start: np.ndarray
    w: np.ndarray
    V_all: np.ndarray
    Jc_all: np.ndarray
    cols: np.ndarray
    mask: np.ndarray | None = None

    @property
    def V(self) -> np.ndarray:
        return self.V_all if self.mask is None else self.V_all * self.mask[:, None, None]

    @property
    def Jc(self) -> np.ndarray:
        return self.Jc_all if self.mask is None else self.Jc_all * self.mask[:, None, None]

    def _KR(self) -> tuple[int, int]:
        return self.Jc_all.shape[:2]

    def motion(self) -> np.ndarray:
        K, R, E = self.V_all.shape
        return np.einsum("kj,kae->kaje", self.w, self.V).reshape(K, R, self.w.shape[1] * E)


def _reweighted_block(b: RowBlocks | SplineRowBlocks, scale: float, mask: np.ndarray | None):
    """One block of :meth:`BlockJacobian.reweighted`: its rows scaled in place, a spline block's
    mask replaced."""
    spline = isinstance(b, SplineRowBlocks)
    if mask is not None and not spline:
        raise ValueError("masks apply to spline row blocks (corners) only")
    if scale != 1.0:
        for name in ("V_all", "Jc_all") if spline else ("Jm", "Jc"):
            getattr(b, name)[...] *= scale
    return replace(b, mask=b.mask if mask is None else mask) if spline else b


class BlockJacobian:
    """The refinement's Jacobian as named row blocks plus dense prior rows on the calibration
    columns; what Levenberg-Marquardt and the variance components need from ``J``."""

    def __init__(
        self,
        n_motion: int,
        nc: int,
        n_rows: int,
        groups: dict[str, list[RowBlocks]],
        prior: tuple[int, np.ndarray] | None,
    ):
        self.n_motion, self.nc, self.n_rows = n_motion, nc, n_rows
        self.groups, self.prior = groups, prior
        self.shape = (n_rows, n_motion + nc)

    def _zeros(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Empty sums ``(abT, C, D, g)``: the band in the kernels' ``(m, u + 1)`` layout, the border,
        the calibration block and the gradient."""
        m, nc = self.n_motion, self.nc
        return np.zeros((m, BAND_WIDTH)), np.zeros((m, nc)), np.zeros((nc, nc)), np.zeros(m + nc)

    def _add_group(self, blocks: list[RowBlocks], f: np.ndarray, w: np.ndarray | None, sums: tuple) -> None:
        """``Σ J_kᵀ W J_k`` and ``Σ J_kᵀ W f_k`` of one group's blocks added to ``sums``
        (:meth:`_zeros`), in place."""
        abT, C, D, g = sums
        m = self.n_motion
        for b in blocks:
            fb = b.take(f)
            spline = isinstance(b, SplineRowBlocks)
            # a spline block's dropped rows: skipped by the kernel, subtracted from D and zero in
            # f below, so that its rows need not be copied masked
            Jm, Jc = (b.V_all, b.Jc_all) if spline else (b.Jm, b.Jc)
            keep = b.mask if spline and b.mask is not None else None
            if keep is not None:
                fb = fb * keep[:, None]
            if w is not None:  # robust loss: rows scaled by √w, the residual by √w too (g = Jᵀ W f)
                Jm, Jc = (b.V, b.Jc) if spline else (Jm, Jc)
                keep = None
                sw = np.sqrt(b.take(w))
                Jm, Jc, fb = Jm * sw[:, :, None], Jc * sw[:, :, None], fb * sw
            common = (b.cols.astype(np.int64), np.ascontiguousarray(fb), BAND_WIDTH - 1)
            start, Jm, Jc = b.start.astype(np.int64), np.ascontiguousarray(Jm), np.ascontiguousarray(Jc)
            if spline:
                ones = np.ones(start.size) if keep is None else np.ascontiguousarray(keep, dtype=float)
                _accumulate_spline_rows(abT, C, g, start, np.ascontiguousarray(b.w), Jm, Jc, *common, ones)
            else:
                _accumulate(abT, C, g, start, Jm, Jc, *common)
            Jc2 = Jc.reshape(-1, Jc.shape[2])
            Dk = Jc2.T @ Jc2
            if keep is not None and np.any(keep == 0):
                Jd = Jc[keep == 0].reshape(-1, Jc.shape[2])
                Dk -= Jd.T @ Jd
            D[np.ix_(b.cols, b.cols)] += Dk
            g[m + b.cols] += Jc2.T @ fb.reshape(-1)

    def normal_equations(self, f: np.ndarray, w: np.ndarray | None = None) -> tuple[NormalSystem, np.ndarray]:
        """``A = Jᵀ W J`` and ``g = Jᵀ W f`` (``W = diag(w)``, identity for ``w=None``): every
        group accumulated into one set of sums, so that no group's system is held beside ``A``
        (on the fisheye stand-in each is 18 MB)."""
        sums = self._zeros()
        for blocks in self.groups.values():
            self._add_group(blocks, f, w, sums)
        abT, C, D, g = sums
        if self.prior is not None:
            row0, Jp = self.prior
            fp = f[row0 : row0 + Jp.shape[0]]
            if w is not None:
                s = np.sqrt(w[row0 : row0 + Jp.shape[0]])
                Jp, fp = Jp * s[:, None], fp * s
            D += Jp.T @ Jp
            g[self.n_motion :] += Jp.T @ fp
        return NormalSystem(abT.T, C, D), g  # the kernels' (m, u + 1) sums: ab column-major, no copy

    def group_systems(self, f: np.ndarray) -> Iterator[tuple[str, NormalSystem]]:
        """``(name, H_k = J_kᵀ J_k)`` of every group (the variance components' traces), assembled
        one at a time as they are asked for: one group's system in memory at once."""
        for name, blocks in self.groups.items():
            sums = self._zeros()
            self._add_group(blocks, f, None, sums)
            abT, C, D, _ = sums
            yield name, NormalSystem(abT.T, C, D)

    def reweighted(self, scales: dict[str, float], masks: dict[str, np.ndarray]) -> BlockJacobian:
        """The Jacobian at the same point under new weights: group ``name``'s rows times
        ``scales[name]`` (e.g. ``σ_old / σ_new``), and with ``masks[name]`` (K,) of 0/1 a new
        mask of a :class:`SplineRowBlocks` group (corners dropped or re-admitted); groups not
        named and the prior rows unchanged. Residuals
        ``res = e · keep / σ`` have exactly this Jacobian, so it need not be evaluated again.
        The rows are scaled in this Jacobian's own arrays, which the result shares (no second
        copy of ``J``): with any scale other than 1 this one is consumed."""
        groups = {
            name: [_reweighted_block(b, scales.get(name, 1.0), masks.get(name)) for b in blocks]
            if name in scales or name in masks
            else blocks
            for name, blocks in self.groups.items()
        }
        return BlockJacobian(self.n_motion, self.nc, self.n_rows, groups, self.prior)

    def tocsr(self) -> sparse.csr_matrix:
        """The sparse matrix (tests and small problems)."""
        rows, cols, vals = [], [], []
        for blocks in self.groups.values():
            for b in blocks:
                Jm = b.motion()
                K, R, W = Jm.shape
                r = b.rows().reshape(K, R)
                cm = 6 * b.start[:, None] + np.arange(W)
                rows += [
                    np.broadcast_to(r[:, :, None], (K, R, W)).ravel(),
                    np.broadcast_to(r[:, :, None], b.Jc.shape).ravel(),
                ]
                cols += [
                    np.broadcast_to(cm[:, None, :], (K, R, W)).ravel(),
                    np.broadcast_to(self.n_motion + b.cols, b.Jc.shape).ravel(),
                ]
                vals += [Jm.ravel(), b.Jc.ravel()]
        if self.prior is not None:
            row0, Jp = self.prior
            rr, cc = np.nonzero(np.ones_like(Jp))
            rows.append(row0 + rr)
            cols.append(self.n_motion + cc)
            vals.append(Jp[rr, cc])
        J = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=self.shape)
        J.eliminate_zeros()
        return J
