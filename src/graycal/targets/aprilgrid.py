"""Kalibr AprilGrid corners in one image with OpenCV's aruco module.

1. **Tags.** ``cv2.aruco.ArucoDetector`` with ``DICT_APRILTAG_36h11`` and
   ``markerBorderBits = 2`` (Kalibr prints a 2-bit black border). aruco returns each marker's
   corners in its own order; Kalibr's corner ``k`` (bottom-left, bottom-right, top-right,
   top-left in ``W``) is aruco's corner ``[1, 0, 3, 2][k]``.
2. **Sub-pixel, from the tag's edges.** aruco's corners come from a polygon fit of the
   thresholded contour and are ~0.5-2 px off. A first sub-pixel corner that needs no corner
   squares (and starts 5) is the intersection of two lines fitted (total least squares) to sub-pixel
   points of the tag's outer edges: along ``n_edge_samples`` normals of each side (10 % .. 90 %
   of its length) the image is sampled every 0.25 px and the edge point is the centroid of the
   absolute intensity derivative within ``clip(0.075 * edge, 1, 1.5)`` px of its maximum, found
   over ``±reach`` (``reach = clip(0.1 * edge, 1.5, 3)``) and again on a profile centred on that
   first point, so that the window is never cut by the profile's end (the derivative's peak
   alone snaps to the pixel grid by up to 0.25 px). A lens bends the sides: the points are
   first straightened by the frame's radial map (``plumb_line``: three parameters fitted to all
   the frame's sides), the lines fitted there and their intersections mapped back; straight
   lines in the image put a fisheye's corners outside the true ones (docs/detection.md has the
   sizes, "Numbers behind the detector's design"). A corner that moved more
   than ``max_refine_shift_px`` (plus 5 % of the edge) is dropped.
3. **Grid consistency.** For every tag with at least two found neighbours (3 x 3 neighbourhood)
   the homography ``H`` from ``W`` to the image fitted to the *neighbours'* refined corners
   predicts the tag's own corners; a corner further than ``consistency_px`` (plus 3 % of the
   edge) from its prediction is dropped. Leaving the tag out of its own fit makes the check
   independent of its errors; over a 3 x 3 neighbourhood lens distortion is nearly a homography.
   The homographies of all tags are one batched solve (``grid_homography``).
4. **Missing tags.** The grid is known, so a tag aruco missed is predicted from the homography
   of up to eight found tags nearest to it (grid distance), *verified* by reading its 10 x 10
   cells through that homography against the marker's known pattern (at most
   ``max_bit_errors`` wrong cells, black/white contrast of at least 20 DN), then refined and
   checked as in 2 and 3. This recovers small and strongly distorted tags near the border.
5. **X-junctions** (``corner_refinement = "x-junction"``, the default). On a grid printed by
   Kalibr every tag corner touches a black corner square: an X-junction. Each corner of 3 is
   moved to the centre of point symmetry of the image around it (``targets/x_junction.py``),
   over a disk of radius ``x_radius_fraction`` of its tag's mean side (inside the 0.2-side
   black border and the 0.3-side square, which are symmetric about the corner), at least
   1.5 px and at most ``x_radius_max_px``. The centre of symmetry does not move under blur, a
   response curve or vignetting, which shift the edges of 2 (a tag looks larger or smaller
   than it is); where the image
   around a corner is not symmetric (a grid printed without corner squares, an occluded
   quadrant) the fit fails: in a frame where at least half of the corners are X-junctions such
   a corner is dropped, in a frame where fewer are (a grid printed without corner squares) every
   corner keeps its edge-line position. ``"edge-lines"`` skips this step.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np

from graycal.models.target import AprilGrid
from graycal.targets.grid_homography import apply_homographies, fit_homographies
from graycal.targets.plumb_line import RadialMap, fit_radial_map, side_lines
from graycal.targets.x_junction import JunctionImage, XJunctionOptions, refine_x_junctions

KALIBR_FROM_ARUCO = (1, 0, 3, 2)
_PROFILE_STEP_PX = 0.25


@dataclass(frozen=True)
class AprilGridDetectOptions:
    n_edge_samples: int = 24
    max_refine_shift_px: float = 2.5
    consistency_px: float = 1.0
    predict_missing: bool = True
    max_bit_errors: int = 3
    min_tag_edge_px: float = 12.0
    tuned_thresholds: bool = False
    corner_refinement: str = "x-junction"  # or "edge-lines" (module docstring, 5)
    x_radius_fraction: float = 0.16
    x_radius_max_px: float = 8.0
    x_junction: XJunctionOptions = XJunctionOptions()

    def __post_init__(self):
        if self.corner_refinement not in CORNER_REFINEMENTS:
            raise ValueError(f"corner_refinement must be one of {', '.join(CORNER_REFINEMENTS)}")


CORNER_REFINEMENTS = ("x-junction", "edge-lines")


@lru_cache(maxsize=4)
def _detector(tuned: bool):
    params = cv2.aruco.DetectorParameters()
    params.markerBorderBits = 2
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    if tuned:
        params.adaptiveThreshWinSizeMin = 3
        params.adaptiveThreshWinSizeMax = 53
        params.adaptiveThreshWinSizeStep = 4
        params.polygonalApproxAccuracyRate = 0.05
        params.minCornerDistanceRate = 0.01
        params.minMarkerDistanceRate = 0.001
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    return cv2.aruco.ArucoDetector(dictionary, params)


@lru_cache(maxsize=1024)
def _cells_W(tag_id: int) -> np.ndarray:
    """Expected cell colours (10 x 10, 1 = white) of a tag in ``W`` orientation (rows along y)."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    return np.fliplr(cv2.aruco.generateImageMarker(dictionary, tag_id, 10, borderBits=2) > 127)


@lru_cache(maxsize=4096)
def _cell_centres_W(t: AprilGrid, tag: int) -> np.ndarray:
    """The centres of a tag's 10 x 10 cells on the board (100, 2; rows along y; read-only)."""
    s, p = t.tag_size_m, t.pitch_m
    r, c = divmod(tag, t.tag_cols)
    g = (np.arange(10) + 0.5) * (s / 10.0)
    xx, yy = np.meshgrid(c * p + g, r * p + g)
    out = np.stack([xx.ravel(), yy.ravel()], -1)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=4096)
def _tag_points_W(t: AprilGrid, tag: int) -> np.ndarray:
    """A tag's four corners on the board (x, y in W; read-only, cached)."""
    r, c = divmod(tag, t.tag_cols)
    s, p = t.tag_size_m, t.pitch_m
    out = np.array([[c * p, r * p], [c * p + s, r * p], [c * p + s, r * p + s], [c * p, r * p + s]])
    out.flags.writeable = False
    return out


def _edge_px(quad: np.ndarray):
    """Mean side length of a tag ``(4, 2)``, or of each of ``(..., 4, 2)`` tags."""
    return np.mean(np.linalg.norm(quad - np.roll(quad, 1, axis=-2), axis=-1), axis=-1)


def _centroid(der: np.ndarray, peak: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid (in sample units, ``j + 0.5``) of ``der`` (..., J) over ``peak ± half`` (both
    (..., 1); the window must lie inside the profile where ``half >= 0``), and whether it had
    weight."""
    step = np.arange(-int(np.max(half)), int(np.max(half)) + 1)
    idx = np.clip(peak + step, 0, der.shape[-1] - 1)
    wt = np.where(np.abs(step) <= half, np.take_along_axis(der, idx, axis=-1), 0.0)
    total = wt.sum(axis=-1)
    ok = total > 1e-6
    return (wt * (idx + 0.5)).sum(axis=-1) / np.where(ok, total, 1.0), ok


def _corners_of_sides(lens: RadialMap, e: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner ``k`` (T, 4, 2) [px] where the lines of sides ``k - 1`` and ``k`` meet, the lines
    fitted to the edge points ``e`` (T, 4, n, 2) straightened by ``lens``, and whether the two
    lines are far from parallel."""
    c, direction, _ = side_lines(lens.straighten(e), m)
    c1, d1 = np.roll(c, 1, axis=1), np.roll(direction, 1, axis=1)  # corner k: sides k - 1 and k
    A = np.stack([d1, -direction], axis=-1)  # (T, 4, 2, 2)
    good = np.abs(np.linalg.det(A)) >= 1e-3
    A = np.where(good[..., None, None], A, np.eye(2))
    t = np.linalg.solve(A, (c - c1)[..., None])[..., 0, 0]
    return lens.to_pixels(c1 + t[..., None] * d1), good


class _FrameDetector:
    def __init__(self, t: AprilGrid, gray: np.ndarray, o: AprilGridDetectOptions):
        self.t, self.gray, self.o = t, gray, o
        self.gray_f = gray.astype(np.float32)
        self.h, self.w = gray.shape[:2]
        self.n_tags = t.tag_rows * t.tag_cols
        self.lens: RadialMap | None = None  # the frame's curvature (plumb_line), from the first refinement

    def _derivative(self, base, normal, start, J: int) -> np.ndarray:
        """``|d I / d o|`` (T, 4, n, J - 1) along each normal ``base + o normal``, sampled every
        0.25 px from ``o = start`` (T, 4, n); index ``j`` sits at ``start + 0.25 (j + 0.5)``."""
        T, n = base.shape[0], base.shape[2]
        off = start[..., None] + _PROFILE_STEP_PX * np.arange(J)  # (T, 4, n, J)
        x = (base[..., 0, None] + off * normal[:, :, None, 0, None]).astype(np.float32)
        y = (base[..., 1, None] + off * normal[:, :, None, 1, None]).astype(np.float32)
        vals = cv2.remap(self.gray_f, x.reshape(-1, J), y.reshape(-1, J), cv2.INTER_LINEAR).reshape(T, 4, n, J)
        return np.abs(np.diff(vals, axis=3))

    def _edge_offsets(self, base, normal, reach, w):
        """The edge point on each normal ``base + o normal`` (T, 4, n): its offset ``o`` [px] and
        whether it was found. The edge point is the centroid of the derivative over a window of
        ``w`` samples (T,) on either side of its peak, taken twice: over ``±reach`` (T,), the
        window cut to what the profile's ends allow on both sides alike, then on a second
        profile centred on that first point, whose peak (within 0.5 px of it) has the whole
        window. Cut by the profile's end on one side, the centroid leaned toward the other on
        small tags, and a window on the first profile's grid snaps toward it (docs/detection.md,
        "Numbers behind the detector's design")."""
        T, n = base.shape[0], base.shape[2]
        n_off = np.floor((2.0 * reach + 1e-9) / _PROFILE_STEP_PX).astype(int) + 1  # samples per normal
        start = np.broadcast_to(-reach[:, None, None], (T, 4, n))
        der = self._derivative(base, normal, start, int(n_off.max()))
        last = (n_off - 2)[:, None, None, None]
        valid = np.arange(der.shape[3]) <= last
        peak = np.argmax(np.where(valid, der, -1.0), axis=3)[..., None]
        first, ok = _centroid(
            np.where(valid, der, 0.0), peak, np.minimum(w[:, None, None, None], np.minimum(peak, last - peak))
        )
        first = start + _PROFILE_STEP_PX * first
        half = int(w.max()) + 2
        start = first - _PROFILE_STEP_PX * (half + 0.5)
        der = self._derivative(base, normal, start, 2 * half + 2)  # index `half` at `first`
        peak = half - 2 + np.argmax(der[..., half - 2 : half + 3], axis=3)[..., None]
        pos, ok2 = _centroid(der, peak, w[:, None, None, None])
        return start + _PROFILE_STEP_PX * pos, ok & ok2

    def refine_many(self, quads: np.ndarray) -> np.ndarray:
        """Corners ``(T, 4, 2)`` from each tag's edge lines; NaN where moved too far or where a
        side gave fewer than 4 edge points (module docstring, 2). All tags' sides at once: per
        side ``n`` normals, the edge point on each (:meth:`_edge_offsets`), the frame's lens
        curvature from all of them on the first call (``plumb_line``), a total-least-squares
        line through each side's straightened points and each corner the intersection of its
        two sides' lines, mapped back to the image."""
        n = self.o.n_edge_samples
        edge = _edge_px(quads)  # (T,)
        reach = np.clip(0.1 * edge, 1.5, 3.0)
        margin = (reach + 2.0)[:, None]
        inside = np.all(
            (quads[..., 0] > margin)
            & (quads[..., 0] < self.w - 1 - margin)
            & (quads[..., 1] > margin)
            & (quads[..., 1] < self.h - 1 - margin),
            axis=1,
        )
        p0, p1 = quads, np.roll(quads, -1, axis=1)  # side a runs from corner a to corner a + 1
        d = (p1 - p0) / np.linalg.norm(p1 - p0, axis=2, keepdims=True)
        normal = np.stack([-d[..., 1], d[..., 0]], axis=-1)  # (T, 4, 2)
        base = p0[:, :, None, :] + np.linspace(0.1, 0.9, n)[None, None, :, None] * (p1 - p0)[:, :, None, :]
        # the centroid's window: 1.5 px, narrower on tags under 20 px, whose 2-cell black border
        # (0.2 of the edge) brings the inner edge within reach and pulls the centroid inward
        w = np.round(np.clip(0.075 * edge, 1.0, 1.5) / _PROFILE_STEP_PX).astype(int)
        pos, ok = self._edge_offsets(base, normal, reach, w)
        e = base + pos[..., None] * normal[:, :, None, :]  # (T, 4, n, 2)
        m = ok.astype(float)
        count = m.sum(axis=2)  # (T, 4)
        if self.lens is None:  # the first call: every tag aruco found
            self.lens = fit_radial_map(e, m, self.w, self.h)
        covered = self.lens.covers(e)  # (T,): a tag beyond the radius the map was fitted on
        ref, good = _corners_of_sides(self.lens, e, m)
        if not covered.all():
            ref_s, good_s = _corners_of_sides(self.lens.identity(), e, m)
            ref, good = np.where(covered[:, None, None], ref, ref_s), np.where(covered[:, None], good, good_s)
        good &= (count >= 4).all(axis=1, keepdims=True) & inside[:, None]
        ref = np.where(good.all(axis=1)[:, None, None], ref, np.nan)
        moved = np.linalg.norm(ref - quads, axis=2) > self.o.max_refine_shift_px + 0.05 * edge[:, None]
        return np.where(moved[..., None], np.nan, ref)

    def neighbours(self, tags: list[int], found: dict, radius: int) -> list[list[int]]:
        """For each of ``tags``, the tags of ``found`` (in its order) within ``radius`` grid steps
        of it, itself left out."""
        keys = np.fromiter(found, dtype=np.int64, count=len(found))
        cols = self.t.tag_cols
        r, c = np.divmod(np.asarray(tags, dtype=np.int64), cols)
        steps = np.maximum(np.abs(keys // cols - r[:, None]), np.abs(keys % cols - c[:, None]))
        near = (steps <= radius) & (keys != np.asarray(tags, dtype=np.int64)[:, None])
        return [keys[row].tolist() for row in near]

    def verify_cells(self, tags: list[int], H: np.ndarray) -> np.ndarray:
        """Whether each tag's 10 x 10 cells, read at their centres through its homography ``H``
        (T, 3, 3), show its pattern: black/white contrast of at least 20 DN and at most
        ``max_bit_errors`` wrong cells (T,). One remap for all tags."""
        if not len(tags):
            return np.zeros(0, bool)
        uv = apply_homographies(H, np.stack([_cell_centres_W(self.t, k) for k in tags])).astype(np.float32)
        vals = cv2.remap(self.gray, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR).astype(float)  # (T, 100)
        expect = np.stack([_cells_W(k).ravel() for k in tags])
        n_w = expect.sum(axis=1)
        mu_w = np.where(expect, vals, 0.0).sum(axis=1) / np.maximum(n_w, 1)
        mu_b = np.where(expect, 0.0, vals).sum(axis=1) / np.maximum(100 - n_w, 1)
        wrong = ((vals > 0.5 * (mu_w + mu_b)[:, None]) != expect).sum(axis=1)
        return (mu_w - mu_b >= 20.0) & (wrong <= self.o.max_bit_errors) & np.isfinite(uv).all(axis=(1, 2))

    def run(self) -> dict[int, np.ndarray]:
        corners, ids, _ = _detector(self.o.tuned_thresholds).detectMarkers(self.gray)
        raw: dict[int, np.ndarray] = {}
        if ids is not None:
            for quad, i in zip(corners, ids.reshape(-1)):
                quad = quad.reshape(4, 2)[list(KALIBR_FROM_ARUCO)].astype(float)
                # a tag can be found twice (outer and inner edge of its border): keep the outer
                if 0 <= i < self.n_tags and (int(i) not in raw or _edge_px(quad) > _edge_px(raw[int(i)])):
                    raw[int(i)] = quad
        tags = list(raw)
        refined = self.refine_many(np.array([raw[k] for k in tags])) if tags else []
        found = dict(zip(tags, refined))
        if self.o.predict_missing and len(found) >= 2:
            self.predict(found)
        found = self.check(found)
        if self.o.corner_refinement == "x-junction" and found:
            found = self.x_junctions(found)
        return found

    def x_junctions(self, found: dict) -> dict[int, np.ndarray]:
        """Every finite corner moved to its centre of symmetry (module docstring, 5). A dozen
        corners are tried first: where fewer than half of them (or of all) are X-junctions the
        grid has no corner squares and the edge-line corners are returned as they are; where
        more are, a corner that is no X-junction is dropped."""
        tags = list(found)
        quads = np.stack([found[k] for k in tags])  # (T, 4, 2)
        sides = np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=2)  # NaN where a corner is
        known = np.isfinite(sides)
        edge = np.where(known, sides, 0.0).sum(axis=1) / np.maximum(known.sum(axis=1), 1)
        finite = np.isfinite(quads).all(axis=2)
        radius = np.clip(self.o.x_radius_fraction * np.repeat(edge, 4), 1.5, self.o.x_radius_max_px)
        idx = np.flatnonzero(finite.ravel())
        if idx.size == 0:  # every corner already dropped (moved too far, failed the grid check)
            return found
        uv0 = quads.reshape(-1, 2)[idx]
        probe = idx[:: max(1, idx.size // 12)][:12]  # a dozen corners tell a grid with corner squares
        crop = JunctionImage(self.gray, uv0, radius[idx], self.o.x_junction)  # shared by the probe and the fit
        quick = replace(self.o.x_junction, iterations=3, spline_steps=0)
        test = refine_x_junctions(self.gray, quads.reshape(-1, 2)[probe], radius[probe], quick, crop)
        if 2 * int(test.ok.sum()) < test.ok.size or not test.ok.any():  # no corner squares: L-junctions
            return found
        fit = refine_x_junctions(self.gray, uv0, radius[idx], self.o.x_junction, crop)
        if 2 * int(fit.ok.sum()) < fit.ok.size:
            return found
        flat = np.full((quads.shape[0] * 4, 2), np.nan)
        flat[idx[fit.ok]] = fit.uv_px[fit.ok]
        out = flat.reshape(quads.shape)
        return {k: out[i] for i, k in enumerate(tags)}

    def predict(self, found: dict) -> None:
        """Add the tags aruco missed (module docstring, 4), in passes while a pass adds any (a
        tag found in one pass helps predict its neighbours in the next): every missing tag is
        predicted by the homography of its nearest found tags and refined from there, all in
        one batch, and kept if its cells read right through that homography or, where that is
        too far off under a strong lens, through the homography of its own refined corners."""
        cols = self.t.tag_cols
        tried: dict[int, tuple] = {}  # tag -> the found tags its last prediction used
        while True:
            good = np.array([k for k in found if np.isfinite(found[k]).all()], dtype=np.int64)
            if good.size < 2:
                return
            missing = np.array([k for k in range(self.n_tags) if k not in found], dtype=np.int64)
            if not missing.size:
                return
            steps = np.maximum(
                np.abs(good // cols - missing[:, None] // cols), np.abs(good % cols - missing[:, None] % cols)
            )
            nearest = good[np.argsort(steps, axis=1, kind="stable")[:, :8]]  # ties in the found order
            cand, groups = [], []
            for tag, near in zip(missing.tolist(), nearest.tolist()):
                if tried.get(tag) != tuple(near):  # else the same prediction as in the last pass
                    tried[tag] = tuple(near)
                    cand.append(tag)
                    groups.append(near)
            if not cand:
                return
            H = _board_homographies(self.t, groups, found)
            quads = apply_homographies(H, np.stack([_tag_points_W(self.t, k) for k in cand]))
            big = np.isfinite(quads).all(axis=(1, 2))
            big[big] = _edge_px(quads[big]) >= self.o.min_tag_edge_px
            if not big.any():
                return
            cand, H = [k for k, b in zip(cand, big) if b], H[big]
            refs = self.refine_many(quads[big])
            some = np.isfinite(refs).any(axis=(1, 2))
            ok = some & self.verify_cells(cand, H)
            again = np.flatnonzero(~ok & np.isfinite(refs).all(axis=(1, 2)))
            if again.size:  # through the homography of the tag's own refined corners
                own = np.stack(
                    [
                        cv2.getPerspectiveTransform(
                            _tag_points_W(self.t, cand[i]).astype(np.float32), refs[i].astype(np.float32)
                        )
                        for i in again
                    ]
                )
                ok[again] = self.verify_cells([cand[i] for i in again], own)
            for i in np.flatnonzero(ok):
                found[cand[i]] = refs[i]
            if not ok.any():
                return

    def check(self, found: dict) -> dict[int, np.ndarray]:
        """Drop corners that disagree with their neighbours' homography (module docstring, 3)."""
        good = {k: q for k, q in found.items() if np.isfinite(q).all()}
        tags = list(found)
        if not tags:
            return {}
        pred = _neighbour_predictions(self.t, tags, self.neighbours(tags, good, 1), good)
        quads = np.stack([found[k] for k in tags])
        limit = self.o.consistency_px + 0.03 * _edge_px(pred)  # NaN where no prediction
        far = np.linalg.norm(quads - pred, axis=2) > limit[:, None]
        checked = np.where(far[..., None], np.nan, quads)
        return {k: checked[i] for i, k in enumerate(tags)}


def _board_homographies(t: AprilGrid, groups: list[list[int]], good: dict) -> np.ndarray:
    """``W -> image`` homography (T, 3, 3) fitted to the corners of each group of found tags
    (``grid_homography``; NaN for a group of fewer than two tags)."""
    T = len(groups)
    K = max((len(g) for g in groups), default=0)
    src, dst, w = np.zeros((T, 4 * K, 2)), np.zeros((T, 4 * K, 2)), np.zeros((T, 4 * K))
    for i, group in enumerate(groups):
        if len(group) >= 2:
            src[i, : 4 * len(group)] = np.concatenate([_tag_points_W(t, k) for k in group])
            dst[i, : 4 * len(group)] = np.concatenate([good[k] for k in group])
            w[i, : 4 * len(group)] = 1.0
    return fit_homographies(src, dst, w) if T else np.zeros((0, 3, 3))


def _neighbour_predictions(t: AprilGrid, tags: list[int], nbs: list[list[int]], good: dict) -> np.ndarray:
    """Each tag's corners ``(T, 4, 2)`` as the homography of its neighbours' corners (``nbs``,
    at least two tags; NaN otherwise) predicts them, for all tags at once."""
    if not tags:
        return np.zeros((0, 4, 2))
    return apply_homographies(_board_homographies(t, nbs, good), np.stack([_tag_points_W(t, k) for k in tags]))


def detect_aprilgrid(
    t: AprilGrid, gray: np.ndarray, options: AprilGridDetectOptions = AprilGridDetectOptions()
) -> tuple[np.ndarray, np.ndarray]:
    """Corner ids (``4 tag + k``, Kalibr order) and refined pixels, sorted by id."""
    found = _FrameDetector(t, gray, options).run()
    ids, uv = [], []
    for tag in sorted(found):
        for k, p in enumerate(found[tag]):
            if np.isfinite(p).all():
                ids.append(4 * tag + k)
                uv.append(p)
    if not ids:
        return np.zeros(0, np.int64), np.zeros((0, 2))
    return np.array(ids, np.int64), np.array(uv, float)
