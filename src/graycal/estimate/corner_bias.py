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
zero: a bias both large enough to move a calibration and certainly there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TAG_SIZE_EDGES_PX = (12.0, 20.0, 30.0, 45.0, 70.0, np.inf)
RADIUS_EDGES_PX = (0.0, 50.0, 100.0, 150.0, 200.0, 300.0, 450.0, np.inf)


@dataclass(frozen=True)
class CornerBiasOptions:
    max_bias_px: float = 0.02
    min_z: float = 5.0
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

    @classmethod
    def from_json(cls, d: dict) -> BiasBin:
        hi = np.inf if d["hi_px"] is None else float(d["hi_px"])
        return cls(
            float(d["lo_px"]), hi, float(d["mean_px"]), float(d["std_error_px"]), int(d["count"]), bool(d["flagged"])
        )

    def to_json(self) -> dict:
        return {
            "lo_px": self.lo_px,
            "hi_px": None if np.isinf(self.hi_px) else self.hi_px,
            "mean_px": self.mean_px,
            "std_error_px": self.std_error_px,
            "count": self.count,
            "flagged": self.flagged,
        }


@dataclass(frozen=True)
class CornerBias:
    tag_scale: tuple[BiasBin, ...]  # by tag side [px]; empty for targets without tags
    radial: tuple[BiasBin, ...]  # by image radius [px]

    @property
    def flagged(self) -> bool:
        return any(b.flagged for b in self.tag_scale + self.radial)

    def reasons(self) -> list[str]:
        """One sentence per flagged bin."""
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
        return cls(tuple(map(BiasBin.from_json, d["tag_scale"])), tuple(map(BiasBin.from_json, d["radial"])))

    def to_json(self) -> dict:
        return {
            "tag_scale": [b.to_json() for b in self.tag_scale],
            "radial": [b.to_json() for b in self.radial],
            "flagged": self.flagged,
        }


def _span(b: BiasBin) -> str:
    return f"{b.lo_px:g}+" if np.isinf(b.hi_px) else f"{b.lo_px:g}-{b.hi_px:g}"


def _bins(values: np.ndarray, keys: np.ndarray, edges, min_count: int, o: CornerBiasOptions) -> tuple[BiasBin, ...]:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        v = values[(keys >= lo) & (keys < hi)]
        if v.size < 2:
            continue
        mean, se = float(v.mean()), float(v.std(ddof=1) / np.sqrt(v.size))
        flagged = v.size >= min_count and abs(mean) > o.max_bias_px and abs(mean) > o.min_z * se
        out.append(BiasBin(float(lo), float(hi), mean, se, int(v.size), bool(flagged)))
    return tuple(out)


def corner_bias(
    observed_minus_model_px: np.ndarray,
    uv_px: np.ndarray,
    frame: np.ndarray,
    tag: np.ndarray | None,
    principal_point_px: np.ndarray,
    options: CornerBiasOptions = CornerBiasOptions(),
) -> CornerBias:
    """The module docstring's bins for the kept corners: residuals ``e`` (N, 2), the observed
    pixels (N, 2), each corner's frame (N,) and tag (N,; None or negative: no tag)."""
    e = np.asarray(observed_minus_model_px, float).reshape(-1, 2)
    uv = np.asarray(uv_px, float).reshape(-1, 2) - e  # the model's corners
    rel = uv - np.asarray(principal_point_px, float)[:2]
    radius = np.linalg.norm(rel, axis=1)
    radial = np.sum(e * rel, axis=1) / np.maximum(radius, 1e-9)
    radial_bins = _bins(radial, radius, RADIUS_EDGES_PX, options.min_corners, options)
    if tag is None or e.shape[0] == 0:
        return CornerBias((), radial_bins)
    tag = np.asarray(tag)
    key = np.asarray(frame, np.int64) * (int(tag.max()) + 2) + tag
    usable = tag >= 0
    order = np.argsort(np.where(usable, key, -1), kind="stable")
    order = order[usable[order]]
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if ks.size else np.zeros(0, int)
    counts = np.diff(np.r_[starts, ks.size])
    four = starts[counts == 4]
    if four.size == 0:
        return CornerBias((), radial_bins)
    idx = order[four[:, None] + np.arange(4)]  # (T, 4) the corners of each complete tag
    q = uv[idx]
    out = q - q.mean(axis=1, keepdims=True)
    out /= np.maximum(np.linalg.norm(out, axis=2, keepdims=True), 1e-12)
    scale = np.mean(np.sum(e[idx] * out, axis=2), axis=1)
    side = np.mean(np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2), axis=1)
    return CornerBias(_bins(scale, side, TAG_SIZE_EDGES_PX, options.min_tags, options), radial_bins)
