"""Unobservable calibration directions of a refinement, named, and held at their prior.

The refinement's calibration covariance is the inverse of the Schur complement
``S = D - Cᵀ B⁻¹ C`` of its information (``sparse_lm.BandedBorderFactor``): the information
the data carry on the calibration once the trajectory is marginalised. A direction ``v`` with
``vᵀ S v ≈ 0`` is one the recording does not determine (no rotation about an axis leaves that
gyro axis' scale free; a target seen from one side only can leave a lever-arm component to the
prior). The Cholesky of ``S`` then fails, or succeeds with a non-positive or non-finite
diagonal in ``S⁻¹``.

**Finding them.** ``S`` is first scaled to unit diagonal, ``Ŝ = Δ⁻¹ S Δ⁻¹`` with
``Δ = diag(S)^½`` (columns in pixels, radians, metres and seconds differ by ten orders of
magnitude; unscaled, round-off alone looks like a null direction). A parameter with
``S_ii <= 0`` has no information at all and is a direction of its own. The eigenvectors of
``Ŝ`` whose eigenvalues are below ``rel_tol`` (``Ŝ``'s largest eigenvalue is at most its size,
so this is a relative bound) are the unobservable directions; a direction is named by the
parameters with ``|v_i| >= share`` of it (each at least the largest component times
``share``), so a direction shared by a focal length and a lever-arm component names both.

**Holding them.** Each named parameter gets a prior at its starting value with the
filter's 1-sigma at the end of its run (what the recording's first pass knew of it), or its
own prior 1-sigma if that is smaller. The refinement is then solved again: where the data carry
nothing the answer is the prior, and its reported 1-sigma is the prior's - honest, not a
determined value. Which parameters matter to the user is the self-check's question
(``self_check``: camera blocks held are a failure, IMU intrinsics held are a warning).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.estimate.state.layout import StateLayout

REL_TOL = 1e-10  # eigenvalue of the unit-diagonal information below which a direction is free
SHARE = 0.3  # a parameter names a direction where its component is this share of the largest


@dataclass(frozen=True)
class NullDirection:
    """One unobservable direction: the parameters that span it (tangent names) and its
    scaled eigenvalue (0 for a parameter without any information)."""

    parameters: tuple[str, ...]
    eigenvalue: float
    indices: tuple[int, ...]

    @property
    def cameras(self) -> tuple[str, ...]:
        """The cameras whose own blocks are in the direction (a camera's block is labelled
        ``camN/block``, ``layout.Block.label``); empty for the IMU's and gravity's."""
        return tuple(sorted({p.split("/", 1)[0] for p in self.parameters if "/" in p}))

    def involves(self, camera: str) -> bool:
        """Whether the direction has ``camera``'s own blocks or any shared (IMU, gravity) one."""
        return camera in self.cameras or any("/" not in p for p in self.parameters)

    def to_json(self) -> dict:
        return {"parameters": list(self.parameters), "eigenvalue": self.eigenvalue, "cameras": list(self.cameras)}


def tangent_names(layout: StateLayout) -> list[str]:
    """One name per tangent index of ``layout``: the block's name, with ``[k]`` for blocks of
    more than one component (``cam0/t_C_I[2]``, ``gyro_scale[0]``, ``cam0/timeshift_cam_imu_s``)."""
    out = []
    for b in layout.blocks:
        n = b.tangent
        out += [b.label] if n == 1 else [f"{b.label}[{k}]" for k in range(n)]
    return out


def null_directions(
    S: np.ndarray, names: list[str], rel_tol: float = REL_TOL, share: float = SHARE
) -> list[NullDirection]:
    """The unobservable directions of the calibration information ``S`` (module docstring);
    empty when ``S`` is positive definite to within ``rel_tol``."""
    S = 0.5 * (np.asarray(S, dtype=float) + np.asarray(S, dtype=float).T)
    d = np.diag(S).copy()
    ok = np.isfinite(d) & (d > 0)
    out = [NullDirection((names[i],), 0.0, (int(i),)) for i in np.flatnonzero(~ok)]
    keep = np.flatnonzero(ok)
    if keep.size == 0:
        return out
    scale = 1.0 / np.sqrt(d[keep])
    S_hat = S[np.ix_(keep, keep)] * scale[:, None] * scale[None, :]
    if not np.all(np.isfinite(S_hat)):
        return out + [NullDirection(tuple(names[i] for i in keep), float("nan"), tuple(int(i) for i in keep))]
    lam, V = np.linalg.eigh(S_hat)
    for k in np.flatnonzero(lam < rel_tol):
        v = np.abs(V[:, k])
        members = keep[v >= share * v.max()]
        out.append(NullDirection(tuple(names[i] for i in members), float(lam[k]), tuple(int(i) for i in members)))
    return out


def hold_sigma(prior_sigma: np.ndarray | None, start_sigma: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """The 1-sigma each held parameter is held with (module docstring): the smaller of its
    prior's and the filter's ``start_sigma`` among those that are finite and positive (a prior
    that is there already but too wide to matter numerically is tightened to what the filter
    knew); a parameter with neither is held fixed (1e-9)."""
    cands = [np.asarray(start_sigma, dtype=float)[indices]]
    if prior_sigma is not None:
        cands.append(np.asarray(prior_sigma, dtype=float)[indices])
    c = np.stack(cands)
    c = np.where(np.isfinite(c) & (c > 0), c, np.inf).min(axis=0)
    return np.where(np.isfinite(c), c, 1e-9)
