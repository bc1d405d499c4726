"""Uniform B-splines of any degree, evaluated as sparse weights on their control points.

A spline of degree ``k`` with knot spacing ``h`` starting at ``t0`` has control points
``c_0 .. c_{n-1}``; time ``t`` lies in segment ``i = ⌊(t - t0) / h⌋`` at ``u = (t - t0) / h - i``
and

    s(t) = Σ_{j=0..k} b_j(u) c_{i+j},      b_j(u) = N_{k+1}(u + k - j),

with ``N_{k+1}`` the cardinal B-spline of order ``k + 1`` (support ``[0, k + 1]``). Each
``b_j`` is a polynomial of degree k in u on one segment, kept as the rows of a (k+1, k+1)
coefficient matrix; the d-th time derivative uses ``b_j^{(d)}(u) / h^d``. The spline is
``C^{k-1}``: degree 5 gives a continuous, twice differentiable acceleration. Times before
the first or after the last segment use the end segment's polynomials (extrapolation).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import sparse
from scipy.interpolate import BSpline
from scipy.sparse.linalg import splu

from graycal._numba import njit


@lru_cache(maxsize=8)
def segment_polynomials(degree: int) -> np.ndarray:
    """(k+1, k+1) coefficients, ``P[j, m]`` multiplying ``u^m`` in ``b_j(u)``."""
    k = degree
    N = BSpline.basis_element(np.arange(k + 2, dtype=float), extrapolate=False)
    u = np.linspace(0.05, 0.95, 2 * k + 2)
    P = np.array([np.polynomial.polynomial.polyfit(u, N(u + k - j), k) for j in range(k + 1)])
    P.setflags(write=False)
    return P


@njit(cache=True)
def _evaluate(c, i, w, out):  # pragma: no cover - compiled
    N, k1 = w.shape
    D = c.shape[1]
    for n in range(N):
        for d in range(D):
            s = 0.0
            for j in range(k1):
                s += w[n, j] * c[i[n] + j, d]
            out[n, d] = s


@dataclass(frozen=True)
class UniformBSpline:
    """Knot layout of a uniform spline: start ``t0_s``, spacing ``h_s``, ``n_segments``."""

    t0_s: float
    h_s: float
    n_segments: int
    degree: int = 5

    @classmethod
    def covering(cls, t_start_s: float, t_end_s: float, knots_per_second: float, degree: int = 5) -> UniformBSpline:
        h = 1.0 / float(knots_per_second)
        n = max(1, int(np.ceil((t_end_s - t_start_s) / h - 1e-9)))
        return cls(float(t_start_s), h, n, degree)

    @property
    def n_control(self) -> int:
        return self.n_segments + self.degree

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.n_segments * self.h_s

    def weights(self, t: np.ndarray, derivative: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Segment ``i (N,)`` and weights ``w (N, k+1)`` of ``d^derivative s / dt^derivative``
        at times ``t (N,)``: the value is ``Σ_j w[:, j] c[i + j]``."""
        t = np.asarray(t, dtype=float)
        x = (t - self.t0_s) / self.h_s
        i = np.clip(np.floor(x).astype(np.int64), 0, self.n_segments - 1)
        u = x - i
        P = segment_polynomials(self.degree)
        k = self.degree
        powers = np.arange(k + 1)
        if derivative:
            # d^d/du^d u^m = m!/(m-d)! u^(m-d)
            fac = np.array([np.prod(np.arange(m - derivative + 1, m + 1)) if m >= derivative else 0.0 for m in powers])
            U = fac * np.power(u[:, None], np.maximum(powers - derivative, 0))
            U = U / self.h_s**derivative
        else:
            U = np.power(u[:, None], powers)
        return i, U @ P.T

    def evaluate(self, c: np.ndarray, i: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``Σ_j w[:, j] c[i + j]`` for control points ``c (n, D)`` -> (N, D) (compiled loop)."""
        out = np.empty((i.shape[0], c.shape[1]))
        _evaluate(np.ascontiguousarray(c, dtype=float), np.asarray(i, dtype=np.int64), np.ascontiguousarray(w), out)
        return out

    def fit(
        self,
        t: np.ndarray,
        values: np.ndarray,
        smoothing: float = 1e-6,
        rate_t: np.ndarray | None = None,
        rates: np.ndarray | None = None,
    ) -> np.ndarray:
        """Control points whose spline passes near ``values (N, D)`` at ``t`` (and, if given,
        whose derivative passes near ``rates`` at ``rate_t``), least squares with a small
        penalty ``smoothing`` on third differences of the control points so that gaps in
        ``t`` stay well-posed."""
        n = self.n_control
        A_blocks, rhs = [], []
        for tt, vv, d in ((t, values, 0), (rate_t, rates, 1)):
            if tt is None:
                continue
            i, w = self.weights(tt, d)
            scale = self.h_s if d else 1.0
            cols = i[:, None] + np.arange(self.degree + 1)
            rows = np.repeat(np.arange(tt.size), self.degree + 1)
            A_blocks.append(sparse.csr_matrix(((w * scale).ravel(), (rows, cols.ravel())), shape=(tt.size, n)))
            rhs.append(np.asarray(vv, dtype=float) * scale)
        D = sparse.csr_matrix(np.diff(np.eye(min(n, 8)), 3, axis=0))  # one stencil, placed along the points
        stencil = D.toarray()[0, :4]
        rows = np.repeat(np.arange(n - 3), 4)
        cols = (np.arange(n - 3)[:, None] + np.arange(4)).ravel()
        D = sparse.csr_matrix((np.tile(stencil, n - 3), (rows, cols)), shape=(n - 3, n)) * np.sqrt(
            smoothing * max(t.size, 1)
        )
        A = sparse.vstack(A_blocks + [D]).tocsc()
        b = np.vstack(rhs + [np.zeros((n - 3, np.asarray(values).shape[1]))])
        return np.asarray(splu((A.T @ A).tocsc()).solve(np.asarray(A.T @ b)))
