"""Structure a detector's bias leaves in the corner residuals.

A corner detector that is biased in the same way on every tag (its tags look larger or smaller
than they are: edge points that blur and the camera's response curve move) or across the image
(a lens-dependent radial shift) leaves residuals the calibration cannot absorb: a tag's four
corners cannot all move outward by the same amount under any pose or lens, and a bias growing
with the image radius only partly becomes distortion. With ``e = uv_observed - uv_model`` [px]
per corner:

- **per-tag scale**: for each tag seen with all four corners in a frame, ``s = mean_k e_k · o_k``
  with ``o_k`` the unit vector from the tag's centre to its corner ``k`` (``s > 0``: the tag looks
  larger than the model predicts), binned by the tag's mean side in pixels;
- **radial**: ``e · (uv - c) / |uv - c|`` about the principal point ``c`` (``> 0``: outward),
  binned by the image radius.

Directions, sides and radii are those of the model's corners ``uv - e``: taken from the observed
corners, each direction would contain the noise it is multiplied with (``E[e_k · o_k] ≈
σ² / |corner - centre|`` > 0: 1-px noise made 70-px tags look 0.04 px larger).

A bin is **flagged** when it has enough samples, its mean exceeds ``max_bias_px`` and it is more
than ``min_z`` standard errors (the sample standard deviation over the root of the count) from
zero: a bias certainly there and large enough to see. Each bin also carries the **relative**
scale error it implies, ``s / ρ`` per tag (``ρ`` the corners' mean distance from the tag's
centre) and ``radial / r`` per corner.

Whether it **matters** is what it did to the calibration: the estimator takes the displacement
the flagged bins describe (:func:`bias_pattern`, ``δ``) and its first-order response
``Δθ = (JᵀJ)⁻¹ Jᵀ δ`` (whitened rows, the solution's own factor), and records the largest
``|Δθ| / σ_θ`` over the camera's calibration parameters as ``shift_sigma``. The self-check fails
on flagged bins only when that exceeds ``relevance`` (otherwise they are a warning). A relative
tag-scale error of the same order moved the real fisheye's focal length by 6 of its 1-sigma and
EuRoC's by 0.8 when refitted without it (first order, over every parameter: 4.1 and 1.6-2.0):
how much a bias matters depends on the views, not on its size alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

TAG_SIZE_EDGES_PX = (12.0, 20.0, 30.0, 45.0, 70.0, np.inf)
RADIUS_EDGES_PX = (0.0, 50.0, 100.0, 150.0, 200.0, 300.0, 450.0, np.inf)


@dataclass(frozen=True)
class CornerBiasOptions:
    max_bias_px: float = 0.02
    min_z: float = 5.0
    relevance: float = 3.0  # flagged bins fail the self-check when they moved a parameter by more 1-sigma than this
    min_tags: int = 50  # per tag-size bin
    min_corners: int = 200  # per radius bin


@dataclass(frozen=True)
class BiasBin:
    lo_px: float
    hi_px: float
    mean_px: float
    std_error_px: float
    count: int
    flagged: bool
    relative: float = 0.0  # the mean relative scale error (module docstring)

    @classmethod
    def from_json(cls, d: dict) -> BiasBin:
        hi = np.inf if d["hi_px"] is None else float(d["hi_px"])
        values = (float(d["mean_px"]), float(d["std_error_px"]), int(d["count"]), bool(d["flagged"]))
        return cls(float(d["lo_px"]), hi, *values, float(d.get("relative", 0.0)))

    def to_json(self) -> dict:
        return {
            "lo_px": self.lo_px,
            "hi_px": None if np.isinf(self.hi_px) else self.hi_px,
            "mean_px": self.mean_px,
            "std_error_px": self.std_error_px,
            "count": self.count,
            "flagged": self.flagged,
            "relative": self.relative,
        }


@dataclass(frozen=True)
class CornerBias:
    tag_scale: tuple[BiasBin, ...]  # by tag side [px]; empty for targets without tags
    radial: tuple[BiasBin, ...]  # by image radius [px]
    relevance: float = 3.0
    shift_sigma: float | None = None  # the flagged bins' largest parameter shift in 1-sigma (None: not computed)

    @property
    def flagged(self) -> bool:
        return any(b.flagged for b in self.tag_scale + self.radial)

    @property
    def matters(self) -> bool:
        """Flagged, and it moved the calibration beyond ``relevance`` 1-sigma (or nobody measured)."""
        return self.flagged and (self.shift_sigma is None or self.shift_sigma > self.relevance)

    def reasons(self) -> list[str]:
        """One sentence per flagged bin when the bias matters (module docstring), else none."""
        moved = "" if self.shift_sigma is None else f"; it moved the calibration by {self.shift_sigma:.1f} sigma"
        return [s + moved for s in self._sentences()] if self.matters else []

    def notes(self) -> list[str]:
        """One warning for a flagged bias that does not matter (not a failure)."""
        if not self.flagged or self.matters:
            return []
        parts = []
        tags = [b.mean_px for b in self.tag_scale if b.flagged]
        if tags:
            lo, hi = min(map(abs, tags)), max(map(abs, tags))
            way = "larger" if min(tags) > 0 else "smaller" if max(tags) < 0 else "larger or smaller"
            parts.append(f"tags look {lo:.3f}-{hi:.3f} px {way} than predicted")
        radial = [b.mean_px for b in self.radial if b.flagged]
        if radial:
            parts.append(f"corners sit up to {max(map(abs, radial)):.3f} px off radially")
        return [
            f"the corner residuals show a detector bias ({'; '.join(parts)}; report: corner bias) that moved the "
            f"calibration by {self.shift_sigma:.1f} sigma only: reported, not failed"
        ]

    def _sentences(self) -> list[str]:
        out = [
            f"tags of {_span(b)} px look {abs(b.mean_px):.3f} px {'larger' if b.mean_px > 0 else 'smaller'} than the "
            f"calibration predicts ({abs(b.mean_px) / b.std_error_px:.0f} sigma, {b.count} tags): a corner detector bias"
            for b in self.tag_scale
            if b.flagged
        ]
        out += [
            f"corners {_span(b)} px from the principal point sit {abs(b.mean_px):.3f} px "
            f"{'outside' if b.mean_px > 0 else 'inside'} the calibration's prediction "
            f"({abs(b.mean_px) / b.std_error_px:.0f} sigma, {b.count} corners): a corner detector bias"
            for b in self.radial
            if b.flagged
        ]
        return out

    @classmethod
    def from_json(cls, d: dict) -> CornerBias:
        bins = [tuple(map(BiasBin.from_json, d[k])) for k in ("tag_scale", "radial")]
        return cls(*bins, float(d.get("relevance", 3.0)), d.get("shift_sigma"))

    def to_json(self) -> dict:
        return {
            "tag_scale": [b.to_json() for b in self.tag_scale],
            "radial": [b.to_json() for b in self.radial],
            "flagged": self.flagged,
            "relevance": self.relevance,
            "shift_sigma": self.shift_sigma,
        }


@dataclass(frozen=True, eq=False)
class _Geometry:
    """Where the model puts the kept corners: ``uv`` (N, 2), their offset ``rel`` from the
    principal point and ``radius``; the complete tags' corner indices ``idx`` (T, 4), the unit
    directions ``out`` (T, 4, 2) from each tag's centre to its corners, their mean distance
    ``rho`` (T,) and the tag's mean ``side`` (T,)."""

    uv: np.ndarray
    rel: np.ndarray
    radius: np.ndarray
    idx: np.ndarray
    out: np.ndarray
    rho: np.ndarray
    side: np.ndarray


def _geometry(e: np.ndarray, uv_px, frame, tag, principal_point_px) -> _Geometry:
    uv = np.asarray(uv_px, float).reshape(-1, 2) - e  # the model's corners (module docstring)
    rel = uv - np.asarray(principal_point_px, float)[:2]
    idx = np.zeros((0, 4), int) if tag is None else _complete_tags(np.asarray(frame), np.asarray(tag))
    q = uv[idx]
    out = q - q.mean(axis=1, keepdims=True)
    rho = np.linalg.norm(out, axis=2, keepdims=True)
    out = out / np.maximum(rho, 1e-12)
    side = np.mean(np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2), axis=1)
    return _Geometry(uv, rel, np.linalg.norm(rel, axis=1), idx, out, rho[..., 0].mean(axis=1), side)


def _complete_tags(frame: np.ndarray, tag: np.ndarray) -> np.ndarray:
    """The corner indices (T, 4) of every tag seen with all four corners in a frame (``tag < 0``:
    no tag)."""
    key = frame.astype(np.int64) * (int(tag.max(initial=0)) + 2) + tag
    usable = tag >= 0
    order = np.argsort(np.where(usable, key, -1), kind="stable")
    order = order[usable[order]]
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if ks.size else np.zeros(0, int)
    four = starts[np.diff(np.r_[starts, ks.size]) == 4]
    return order[four[:, None] + np.arange(4)]


def _pattern(bias: CornerBias, g: _Geometry) -> np.ndarray:
    """The displacement (N, 2) [px] the flagged bins of ``bias`` describe: ``mean_px`` outward
    from the tag's centre for the corners of a complete tag in a flagged tag-size bin, plus
    ``mean_px`` along the radius for a corner in a flagged radius bin."""
    out = np.zeros_like(g.uv)
    for b in bias.radial:
        if b.flagged:
            m = (g.radius >= b.lo_px) & (g.radius < b.hi_px)
            out[m] += b.mean_px * g.rel[m] / np.maximum(g.radius[m, None], 1e-9)
    for b in bias.tag_scale:
        if b.flagged:
            m = (g.side >= b.lo_px) & (g.side < b.hi_px)
            out[g.idx[m]] += b.mean_px * g.out[m]
    return out


def corner_bias(
    observed_minus_model_px: np.ndarray,
    uv_px: np.ndarray,
    frame: np.ndarray,
    tag: np.ndarray | None,
    principal_point_px: np.ndarray,
    shift_of: Callable[[np.ndarray], np.ndarray] | None = None,
    options: CornerBiasOptions = CornerBiasOptions(),
) -> CornerBias:
    """The module docstring's bins for the kept corners: residuals ``e`` (N, 2), the observed
    pixels (N, 2), each corner's frame (N,) and tag (N,; None or negative: no tag). Where a bin is
    flagged and ``shift_of`` is given, ``shift_sigma`` is ``max |shift_of(δ)|``: ``shift_of``
    maps the displacement ``δ`` (N, 2) [px] of these corners to the first-order shift of every
    calibration parameter in its 1-sigma (the estimator's own ``(JᵀJ)⁻¹ Jᵀ`` on whitened rows)."""
    e = np.asarray(observed_minus_model_px, float).reshape(-1, 2)
    g = _geometry(e, uv_px, frame, tag, principal_point_px)
    radial = np.sum(e * g.rel, axis=1) / np.maximum(g.radius, 1e-9)
    radial_bins = _bins(
        radial, radial / np.maximum(g.radius, 1.0), g.radius, RADIUS_EDGES_PX, options.min_corners, options
    )
    tag_bins = ()
    if g.idx.shape[0]:
        scale = np.mean(np.sum(e[g.idx] * g.out, axis=2), axis=1)
        tag_bins = _bins(scale, scale / np.maximum(g.rho, 1e-9), g.side, TAG_SIZE_EDGES_PX, options.min_tags, options)
    bias = CornerBias(tag_bins, radial_bins, options.relevance)
    if bias.flagged and shift_of is not None:
        bias = replace(bias, shift_sigma=float(np.max(np.abs(shift_of(_pattern(bias, g))))))
    return bias


def _span(b: BiasBin) -> str:
    return f"{b.lo_px:g}+" if np.isinf(b.hi_px) else f"{b.lo_px:g}-{b.hi_px:g}"


def _bins(values, relative, keys, edges, min_count: int, o: CornerBiasOptions) -> tuple[BiasBin, ...]:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (keys >= lo) & (keys < hi)
        v = values[m]
        if v.size < 2:
            continue
        mean, se = float(v.mean()), float(v.std(ddof=1) / np.sqrt(v.size))
        flagged = v.size >= min_count and abs(mean) > o.max_bias_px and abs(mean) > o.min_z * se
        out.append(BiasBin(float(lo), float(hi), mean, se, int(v.size), bool(flagged), float(relative[m].mean())))
    return tuple(out)
