"""Levenberg-Marquardt on a sparse whitened least-squares problem, by sparse direct solves.

Minimises ``C(z) = ½ c² Σ_i ρ((f_i(z) / c)²)`` (``ρ`` the robust loss, scipy's definitions,
``c = f_scale``; ``ρ(s) = s`` for the plain sum of squares). Each iteration linearises
``f(z + δ) ≈ f + J δ`` and takes the iteratively reweighted Gauss-Newton step with
Marquardt's damping

    (A + λ diag(A)) δ = -g,     A = Jᵀ W J,   g = Jᵀ W f,   W = diag(ρ'((f_i / c)²))

solved by one direct factorisation: a sparse LU, or, when the caller declares it, a banded
Cholesky with a dense border (the refinement's ``A`` is banded - spline control points couple
only to their neighbours - plus a few dense calibration columns; :class:`BandedBorderFactor`).
An iterative solver such as LSMR needs hundreds of products with ``J`` for the same step on
this ill-conditioned problem. The damping follows
Nielsen's rule: with gain ratio ``ϱ = (C(z) - C(z + δ)) / (-(gᵀδ + ½ δᵀ A δ))``, an accepted
step (``ϱ > 0``) scales ``λ`` by ``max(1/3, 1 - (2ϱ - 1)³)``, a rejected one by ``ν`` (doubling
``ν`` each time). The iterations end when an accepted step lowers ``C`` by less than
``ftol · C``. ``A`` at the solution is returned: with ``W = I`` it is the Gauss-Newton
information of the whitened problem, with a robust loss its IRLS-weighted counterpart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import sparse
from scipy.linalg import cho_factor, cho_solve
from scipy.linalg.lapack import dpbtrf, dtbtrs
from scipy.sparse.linalg import splu

from graycal._numba import njit
from graycal.estimate.batch.normal_equations import BlockJacobian, NormalSystem

LOSSES = ("linear", "huber", "soft_l1", "cauchy")


def robust_rho(s: np.ndarray, loss: str) -> np.ndarray:
    """``ρ(s)`` of scipy's robust losses, ``s`` the squared scaled residual."""
    if loss == "linear":
        return s
    if loss == "huber":
        return np.where(s <= 1.0, s, 2.0 * np.sqrt(np.maximum(s, 1.0)) - 1.0)
    if loss == "soft_l1":
        return 2.0 * (np.sqrt(1.0 + s) - 1.0)
    if loss == "cauchy":
        return np.log1p(s)
    raise ValueError(f"unknown loss {loss!r} ({', '.join(LOSSES)})")


def robust_weights(res: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """IRLS weight ``ρ'(s)`` of each residual, ``s = (res / f_scale)²``."""
    s = (np.asarray(res, dtype=float) / f_scale) ** 2
    if loss == "huber":
        return np.where(s <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(s, 1.0)))
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + s)
    if loss == "cauchy":
        return 1.0 / (1.0 + s)
    if loss == "linear":
        return np.ones_like(s)
    raise ValueError(f"unknown loss {loss!r} ({', '.join(LOSSES)})")


def robust_cost(res: np.ndarray, loss: str, f_scale: float) -> float:
    """``½ c² Σ ρ((res / c)²)``."""
    return 0.5 * f_scale**2 * float(np.sum(robust_rho((np.asarray(res) / f_scale) ** 2, loss)))


@dataclass(frozen=True, eq=False)
class LMResult:
    x: np.ndarray
    fun: np.ndarray  # residuals at x
    cost: float
    iterations: int  # Jacobian evaluations
    evaluations: int  # residual evaluations
    converged: bool
    message: str
    information: sparse.csc_matrix | NormalSystem  # Jᵀ W J at x
    jacobian: sparse.csr_matrix | BlockJacobian | None = None  # J at x (unweighted)


@njit(cache=True)
def _lower_band_T(abT):  # pragma: no cover - compiled
    """The transposed LAPACK lower band ``LT[j, k] = B[j + k, j]`` (m, u + 1) from the transposed
    upper band ``abT = ab.T`` (``ab[u + i - j, j] = B[i, j]``). A NaN or infinity in ``B`` ends
    in LAPACK's refusal (``LinAlgError``; ``cholesky_banded`` raised a ``ValueError`` first)."""
    m, u1 = abT.shape
    u = u1 - 1
    LT = np.zeros((m, u1))
    for j in range(m):
        for k in range(min(u, m - 1 - j) + 1):
            LT[j, k] = abT[j + k, u - k]  # B[j + k, j] = B[j, j + k] = ab[u - k, j + k]
    return LT


class SingularBorder(np.linalg.LinAlgError):
    """The border's Schur complement ``S`` (kept as ``schur``) is not positive definite: the
    leading block is, so the border variables (the calibration) hold the free direction."""

    def __init__(self, schur: np.ndarray):
        super().__init__("the border's Schur complement is not positive definite")
        self.schur = schur


class BandedBorderFactor:
    """Cholesky factorisation of a symmetric positive definite ``A = [[B, C], [Cᵀ, D]]`` whose
    leading ``m x m`` block ``B`` is banded (half-bandwidth ``u``) and whose border ``C, D``
    (a few dense columns) is small: ``B = L Lᵀ`` banded, the Schur complement
    ``S = D - Cᵀ B⁻¹ C = D - Wᵀ W`` dense with ``W = L⁻¹ C`` (one banded triangular solve).
    Then ``A x = g`` is, with ``y = L⁻¹ g_1``, ``x_2 = S⁻¹ (g_2 - Wᵀ y)`` and
    ``x_1 = L⁻ᵀ (y - W x_2)``, and the border block of ``A⁻¹`` is ``S⁻¹`` - the marginal
    covariance of the border variables. Cost ``O(m u²)`` against a general sparse LU's fill-in.
    ``B`` arrives in upper band storage and is factorised in lower storage: LAPACK's ``pbtrf``
    (OpenBLAS) is 5-20x faster that way at ``u = 35``, with the same factor to round-off.
    Raises ``numpy.linalg.LinAlgError`` if ``A`` is not positive definite."""

    def __init__(self, A: sparse.spmatrix, m: int, u: int):
        A = sparse.csr_matrix(A)
        B = A[:m, :m]
        upper = sparse.triu(B).tocoo()
        if upper.nnz and int((upper.col - upper.row).max()) > u:
            raise ValueError(f"the leading {m} x {m} block is not banded with half-bandwidth {u}")
        ab = np.zeros((u + 1, m))
        for k in range(u + 1):
            ab[u - k, k:] = B.diagonal(k)
        self._factor(ab, A[:m, m:].toarray(), A[m:, m:].toarray())

    @classmethod
    def from_system(cls, A: NormalSystem, diagonal: np.ndarray | None = None) -> BandedBorderFactor:
        """The factor of a :class:`normal_equations.NormalSystem` (already in band storage), of
        ``A + diag(diagonal)`` if given (added in the factor's own copy of the band: ``A`` is
        not copied or changed)."""
        self = cls.__new__(cls)
        self._factor(A.ab, A.C, A.D, diagonal)
        return self

    def _factor(self, ab: np.ndarray, C: np.ndarray, D: np.ndarray, diagonal: np.ndarray | None = None) -> None:
        self.m = m = ab.shape[1]
        # LAPACK lower band storage, column-major, from the upper one in one compiled pass
        # (no transposed copies of the 12-MB band), factorised in place
        LT = _lower_band_T(ab.T)
        if diagonal is not None:
            LT[:, 0] += diagonal[:m]
            D = D + np.diag(diagonal[m:])
        L, info = dpbtrf(LT.T, lower=1, overwrite_ab=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"banded information matrix is not positive definite (leading minor {info})")
        self.L = L
        self.W = self._triangular(C, "N")
        S = D - self.W.T @ self.W
        self.schur = S = 0.5 * (S + S.T)  # the border's information (observability.null_directions)
        try:
            self.S = cho_factor(S)
        except np.linalg.LinAlgError:
            raise SingularBorder(S) from None

    def _triangular(self, b: np.ndarray, trans: str) -> np.ndarray:
        """``L⁻¹ b`` (``trans="N"``) or ``L⁻ᵀ b`` (``"T"``), LAPACK ``tbtrs``; b (m,) or (m, p).
        One Fortran-ordered copy of ``b``, solved in place (many right-hand sides: the
        variance components' probes)."""
        b2 = np.array(np.reshape(b, (b.shape[0], -1)), dtype=float, order="F")
        if b2.shape[1] == 0:
            return np.zeros(b.shape)
        x, info = dtbtrs(self.L, b2, uplo="L", trans=trans, overwrite_b=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"banded triangular solve failed (info {info})")
        return x.reshape(b.shape)

    def solve(self, g: np.ndarray) -> np.ndarray:
        g1, g2 = g[: self.m], g[self.m :]
        y = self._triangular(g1, "N")
        x2 = cho_solve(self.S, g2 - self.W.T @ y)
        return np.concatenate([self._triangular(y - self.W @ x2, "T"), x2])

    def border_covariance(self) -> np.ndarray:
        n = self.W.shape[1]
        return cho_solve(self.S, np.eye(n))

    def border_solution(self) -> np.ndarray:
        """``X = B⁻¹ C = L⁻ᵀ W`` (m, nc): the leading block's solve of the border columns."""
        return np.ascontiguousarray(self._triangular(self.W, "T"))

    def border_columns(self) -> tuple[np.ndarray, np.ndarray]:
        """The border's columns of ``A⁻¹``: ``(-X S⁻¹, S⁻¹)`` with ``X`` from
        :meth:`border_solution` (leading rows, border rows)."""
        S_inv = self.border_covariance()
        return np.ascontiguousarray(-(self.border_solution() @ S_inv)), S_inv


class _SparseLU:
    def __init__(self, M: sparse.spmatrix):
        self.lu = splu(
            sparse.csc_matrix(M), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)
        )

    def solve(self, g: np.ndarray) -> np.ndarray:
        return self.lu.solve(g)


def factorise(
    M: sparse.spmatrix | NormalSystem, banded: tuple[int, int] | None = None, diagonal: np.ndarray | None = None
):
    """A factor of the symmetric ``M + diag(diagonal)`` (``diagonal`` None: of ``M``) with
    ``.solve``: banded-plus-border Cholesky if ``M`` is a :class:`NormalSystem` or
    ``banded = (m, u)`` is given, else a sparse LU with a symmetric fill-reducing ordering."""
    if isinstance(M, NormalSystem):
        return BandedBorderFactor.from_system(M, diagonal)
    if diagonal is not None:
        M = M + sparse.diags(diagonal)
    return BandedBorderFactor(M, *banded) if banded is not None else _SparseLU(M)


def _normal_equations(J, f: np.ndarray, loss: str, f_scale: float):
    """``A = Jᵀ W J`` and ``g = Jᵀ W f``; ``J`` sparse, or a :class:`BlockJacobian` that
    assembles them in band form."""
    if isinstance(J, BlockJacobian):
        return J.normal_equations(f, None if loss == "linear" else robust_weights(f, loss, f_scale))
    w = robust_weights(f, loss, f_scale)
    Jw = sparse.diags(np.sqrt(w)) @ J if loss != "linear" else J
    A = (Jw.T @ Jw).tocsc()
    g = J.T @ (w * f)
    return A, g


def _as_jacobian(J):
    return J if isinstance(J, BlockJacobian) else sparse.csr_matrix(J)


def levenberg_marquardt(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], sparse.spmatrix],
    z0: np.ndarray,
    max_iterations: int = 20,
    ftol: float = 1e-6,
    loss: str = "linear",
    f_scale: float = 1.0,
    lam0: float = 1e-10,
    banded: tuple[int, int] | None = None,
    progress: Callable[[int, float], None] | None = None,
    jacobian0=None,
) -> LMResult:
    """Minimise ``C(z)`` from ``z0`` (module docstring); ``banded = (m, u)``: the first ``m``
    variables' information is banded with half-bandwidth ``u`` (:class:`BandedBorderFactor`);
    ``progress(iteration, cost)`` after each accepted step; ``jacobian0``: the Jacobian at
    ``z0`` when the caller has it (counted as the first Jacobian), as a one-element list that
    is emptied - the solve then holds the only reference and frees it with its next Jacobian."""
    robust_rho(np.zeros(1), loss)  # unknown loss -> ValueError before any work
    z = np.asarray(z0, dtype=float).copy()
    f = np.asarray(fun(z), dtype=float)
    cost = robust_cost(f, loss, f_scale)
    if not np.isfinite(cost):
        raise ValueError("the residuals at the starting point are not finite")
    lam, nu = lam0, 2.0
    n_jac, n_fun, converged, message = 0, 1, False, "iteration limit reached"
    J = _as_jacobian(jacobian0.pop() if jacobian0 else jac(z))
    A, g = _normal_equations(J, f, loss, f_scale)
    n_jac += 1
    while n_jac <= max_iterations:
        d = np.maximum(A.diagonal(), 1e-12 * max(float(A.diagonal().max()), 1e-300))
        accepted = False
        for _ in range(12):
            try:
                step = -factorise(A, banded, lam * d).solve(g)
            except (RuntimeError, np.linalg.LinAlgError):
                lam, nu = lam * nu, 2.0 * nu
                continue
            with np.errstate(over="ignore", invalid="ignore"):  # a wild trial step is just rejected
                f_new = np.asarray(fun(z + step), dtype=float)
                cost_new = robust_cost(f_new, loss, f_scale)
            n_fun += 1
            predicted = -(g @ step + 0.5 * step @ (A @ step))
            gain = (cost - cost_new) / predicted if predicted > 0 else -1.0
            if np.isfinite(cost_new) and cost_new < cost and gain > 0:
                accepted = True
                break
            lam, nu = lam * nu, 2.0 * nu
        if not accepted:
            message = "no step lowers the cost (converged to the numerical precision)"
            converged = True
            break
        decrease = cost - cost_new
        z, f, cost = z + step, f_new, cost_new
        lam, nu = lam * max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3), 2.0
        if progress is not None:
            progress(n_jac, cost)
        J = A = None  # the next Jacobian replaces this one: not both in memory at once
        J = _as_jacobian(jac(z))
        A, g = _normal_equations(J, f, loss, f_scale)
        n_jac += 1
        if decrease < ftol * cost:
            converged, message = True, f"relative cost decrease below ftol={ftol:g}"
            break
    return LMResult(z, f, cost, n_jac, n_fun, converged, message, A, J)
