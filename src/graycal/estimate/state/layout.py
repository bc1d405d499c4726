"""The estimator's state layout, declared once, by name.

A state is a flat storage vector; sigma points are rows of a ``(n_sigma, storage)`` array.
Each named block has a kind with its own storage, tangent size and boxplus/boxminus:

- ``vec``  (size k):      storage k, tangent k,  ``x ⊞ δ = x + δ``;
- ``rot``  (SO(3)):       storage 9 (row-major R), tangent 3, ``R ⊞ δ = R Exp(δ)``;
- ``dir``  (unit vector): storage 9 (a rotation R_g whose z column is the direction),
  tangent 2, ``R_g ⊞ δ = R_g Exp([δx, δy, 0])``; the direction ``u = R_g e_z`` moves by
  ``δ`` on the sphere, and the spin about u is a gauge the filter never sees.

Filter, refinement, reports and tests ask for blocks by key (``layout.get(X, "R_C_I")``): a
block's name, or ``(camera, name)`` for a camera's own block where several cameras share one
layout (the refinement of a rig); ``Block.label`` spells the latter ``cam1/R_C_I`` for files
and messages.
A block held fixed is not in the layout: its value sits in ``layout.fixed`` and ``get``
returns it broadcast to the sigma-point count, so model code reads every parameter the same
way whether it is estimated or not.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graycal.geometry import so3

_STORAGE = {"rot": 9, "dir": 9}
_TANGENT = {"rot": 3, "dir": 2}

BlockKey = str | tuple[str, str]  # a block's name, or (camera, name) of a camera's own block


@dataclass(frozen=True)
class Block:
    name: str
    kind: str  # "vec" | "rot" | "dir"
    size: int = 3  # for "vec"
    camera: str | None = None  # whose own block it is, in a layout several cameras share

    @property
    def key(self) -> BlockKey:
        """How the layout is asked for it: the name, or ``(camera, name)``."""
        return self.name if self.camera is None else (self.camera, self.name)

    @property
    def label(self) -> str:
        """The block in files and messages: the name, or ``camera/name``."""
        return self.name if self.camera is None else f"{self.camera}/{self.name}"

    @property
    def storage(self) -> int:
        return _STORAGE.get(self.kind, self.size)

    @property
    def tangent(self) -> int:
        return _TANGENT.get(self.kind, self.size)


def dir_boxminus(R1: np.ndarray, R0: np.ndarray) -> np.ndarray:
    """Tangent δ (..., 2) with ``(R0 Exp([δ, 0]) e_z) == R1 e_z``.

    With ``u = R0ᵀ R1 e_z``, the rotation taking e_z to u about the axis ``e_z x u`` has the
    rotation vector ``atan2(|u_xy|, u_z) (-u_y, u_x, 0) / |u_xy|``, whose z component is 0.
    """
    u = np.einsum("...ji,...j->...i", R0, R1[..., :, 2])
    s = np.hypot(u[..., 0], u[..., 1])
    ang = np.arctan2(s, u[..., 2])
    small = s < 1e-12
    k = np.where(small, 1.0, ang / np.where(small, 1.0, s))
    return np.stack([-u[..., 1] * k, u[..., 0] * k], axis=-1)


def dir_boxplus(R: np.ndarray, delta: np.ndarray) -> np.ndarray:
    d3 = np.concatenate([delta, np.zeros(delta.shape[:-1] + (1,))], axis=-1)
    return R @ so3.exp(d3)


def dir_from_vector(u: np.ndarray) -> np.ndarray:
    """A rotation whose z column is ``u / |u|`` (minimal rotation from e_z, safe near -e_z)."""
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    if u[2] < -0.999999:
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross([0.0, 0.0, 1.0], u)
    s = np.linalg.norm(axis)
    if s < 1e-15:
        return np.eye(3)
    return so3.exp(axis / s * np.arctan2(s, u[2]))


@dataclass(frozen=True, eq=False)
class StateLayout:
    """Ordered blocks with storage and tangent offsets, plus the values of fixed blocks."""

    blocks: tuple[Block, ...]
    fixed: dict = field(default_factory=dict)

    def __post_init__(self):
        so = to = 0
        s_off, t_off = {}, {}
        for b in self.blocks:
            s_off[b.key] = (so, so + b.storage)
            t_off[b.key] = (to, to + b.tangent)
            so += b.storage
            to += b.tangent
        object.__setattr__(self, "_s", s_off)
        object.__setattr__(self, "_t", t_off)
        object.__setattr__(self, "storage_size", so)
        object.__setattr__(self, "tangent_size", to)
        object.__setattr__(self, "_by_name", {b.key: b for b in self.blocks})

    # --------------------------------------------------------------------- bookkeeping
    def names(self) -> tuple[BlockKey, ...]:
        """The blocks' keys, in state order."""
        return tuple(b.key for b in self.blocks)

    def __contains__(self, name: BlockKey) -> bool:
        return name in self._by_name

    def block(self, name: BlockKey) -> Block:
        return self._by_name[name]

    def tangent_indices(self, names) -> np.ndarray:
        """Sorted tangent indices of the named blocks that are estimated (fixed ones skipped)."""
        idx = [np.arange(*self._t[n]) for n in names if n in self._by_name]
        return np.sort(np.concatenate(idx)) if idx else np.zeros(0, dtype=int)

    def tangent_slice(self, name: BlockKey) -> slice:
        a, b = self._t[name]
        return slice(a, b)

    def storage_slice(self, name: BlockKey) -> slice:
        a, b = self._s[name]
        return slice(a, b)

    # ----------------------------------------------------------------------- accessors
    def get(self, X: np.ndarray, name: BlockKey) -> np.ndarray:
        """Block value(s): ``(..., 3, 3)`` for rot/dir blocks, ``(..., k)`` for vectors.

        For a fixed block, its value broadcast to the leading shape of ``X``.
        """
        if name in self._by_name:
            b = self._by_name[name]
            v = X[..., self.storage_slice(name)]
            return v.reshape(v.shape[:-1] + (3, 3)) if b.kind in _STORAGE else v
        if name in self.fixed:
            v = np.asarray(self.fixed[name], dtype=float)
            return np.broadcast_to(v, X.shape[:-1] + v.shape)
        raise KeyError(
            f"state has no block {name!r} (blocks: {', '.join(b.label for b in self.blocks)}; fixed: {', '.join(map(str, self.fixed))})"
        )

    def pack(self, values: dict) -> np.ndarray:
        """Storage vector from a dict of block values (rot/dir as 3x3 matrices)."""
        x = np.zeros(self.storage_size)
        for b in self.blocks:
            x[self.storage_slice(b.key)] = np.asarray(values[b.key], dtype=float).reshape(-1)
        return x

    def unpack(self, x: np.ndarray) -> dict:
        out = {name: np.asarray(v).copy() for name, v in self.fixed.items()}
        for b in self.blocks:
            out[b.key] = np.array(self.get(x, b.key))
        return out

    # ------------------------------------------------------------------ manifold ops
    def boxplus(self, X: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """``X ⊞ δ`` for storage ``(..., S)`` and tangent ``(..., T)`` (broadcast)."""
        shape = np.broadcast_shapes(X.shape[:-1], delta.shape[:-1])
        out = np.array(np.broadcast_to(X, shape + (self.storage_size,)))
        for b in self.blocks:
            ss, ts = self.storage_slice(b.key), self.tangent_slice(b.key)
            d = delta[..., ts]
            if b.kind == "vec":
                out[..., ss] = out[..., ss] + d
                continue
            R = out[..., ss].reshape(shape + (3, 3))
            R = so3.boxplus(R, d) if b.kind == "rot" else dir_boxplus(R, d)
            out[..., ss] = R.reshape(shape + (9,))
        return out

    def boxminus(self, X1: np.ndarray, X0: np.ndarray) -> np.ndarray:
        """``X1 ⊟ X0`` (tangent at X0), broadcast over leading axes."""
        shape = np.broadcast_shapes(X1.shape[:-1], X0.shape[:-1])
        out = np.zeros(shape + (self.tangent_size,))
        for b in self.blocks:
            ss, ts = self.storage_slice(b.key), self.tangent_slice(b.key)
            if b.kind == "vec":
                out[..., ts] = X1[..., ss] - X0[..., ss]
                continue
            R1 = X1[..., ss].reshape(X1.shape[:-1] + (3, 3))
            R0 = X0[..., ss].reshape(X0.shape[:-1] + (3, 3))
            out[..., ts] = so3.boxminus(R1, R0) if b.kind == "rot" else dir_boxminus(R1, R0)
        return out

    def weighted_mean(self, X: np.ndarray, w: np.ndarray, start: np.ndarray, iterations: int = 3) -> np.ndarray:
        """Weighted mean of the rows of X: linear for vectors, iterated on the manifold blocks

            x̄ <- x̄ ⊞ Σ_i w_i (X_i ⊟ x̄),   starting from ``start`` (the propagated centre).

        Vector blocks converge in one step; ``iterations`` serves the rotation blocks.
        """
        mean = np.array(start, dtype=float)
        vec_only = all(b.kind == "vec" for b in self.blocks)
        for _ in range(1 if vec_only else iterations):
            step = w @ self.boxminus(X, mean[None, :])
            mean = self.boxplus(mean, step)
        return mean

    def reorthonormalise(self, X: np.ndarray) -> np.ndarray:
        """Project rot/dir blocks back onto SO(3) (SVD), against round-off drift."""
        out = np.array(X)
        for b in self.blocks:
            if b.kind == "vec":
                continue
            ss = self.storage_slice(b.key)
            R = out[..., ss].reshape(out.shape[:-1] + (3, 3))
            U, _, Vt = np.linalg.svd(R)
            out[..., ss] = (U @ Vt).reshape(out.shape[:-1] + (9,))
        return out


class SigmaPoints:
    """Sigma points ``x ⊞ D_i`` whose blocks are formed only when a model asks for them.

    A measurement model that reads a few blocks (the IMU model reads no lens parameters)
    costs only those blocks' boxplus; ``get`` memoises per block and returns fixed blocks
    broadcast like estimated ones.
    """

    def __init__(self, layout: StateLayout, x: np.ndarray, D: np.ndarray):
        self.layout, self.x, self.D = layout, x, D
        self.n = D.shape[0]
        self._cache: dict = {}

    def get(self, name: str) -> np.ndarray:
        if name in self._cache:
            return self._cache[name]
        L = self.layout
        if name not in L:
            v = L.get(self.x, name)
            out = np.broadcast_to(v, (self.n,) + v.shape)
        else:
            b = L.block(name)
            base = L.get(self.x, name)
            d = self.D[:, L.tangent_slice(name)]
            if b.kind == "vec":
                out = base[None, :] + d
            elif b.kind == "rot":
                out = so3.boxplus(base[None], d)
            else:
                out = dir_boxplus(base[None], d)
        self._cache[name] = out
        return out

    def storage(self) -> np.ndarray:
        """All sigma points as full storage rows (for generic models)."""
        return self.layout.boxplus(self.x[None, :], self.D)
