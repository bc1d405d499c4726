"""Kalibr AprilGrid corners in one image with OpenCV's aruco module.

1. **Tags.** ``cv2.aruco.ArucoDetector`` with ``DICT_APRILTAG_36h11`` and
   ``markerBorderBits = 2`` (Kalibr prints a 2-bit black border). aruco returns each marker's
   corners in its own order; Kalibr's corner ``k`` (bottom-left, bottom-right, top-right,
   top-left in ``W``) is aruco's corner ``[1, 0, 3, 2][k]``.
2. **Sub-pixel, from the tag's edges.** aruco's corners come from a polygon fit of the
   thresholded contour and are ~0.5-2 px off. A tag corner is an L-junction, on which
   ``cv2.cornerSubPix`` (made for X-junctions) is biased by ~0.2 px on rendered tags, so each
   corner is instead the intersection of two straight lines fitted (total least squares) to
   sub-pixel points of the tag's outer edges: along ``n_edge_samples`` normals of each side
   (10 % .. 90 % of its length, ``±reach`` px, ``reach = clip(0.1 * edge, 1.5, 3)``) the image is
   sampled every 0.25 px and the edge point is the centroid of the absolute intensity
   derivative within 1.5 px of its maximum (the derivative's peak alone snaps to the pixel
   grid by up to 0.25 px). Measured on rendered tags: median 0.03 px, 95th percentile 0.08 px,
   against 0.19 / 0.28 px for ``cornerSubPix``. A corner that moved more than
   ``max_refine_shift_px`` (plus 5 % of the edge) is dropped.
3. **Grid consistency.** For every tag with at least two found neighbours (3 x 3 neighbourhood)
   the homography ``H`` from ``W`` to the image fitted to the *neighbours'* refined corners
   predicts the tag's own corners; a corner further than ``consistency_px`` (plus 3 % of the
   edge) from its prediction is dropped. Leaving the tag out of its own fit makes the check
   independent of its errors; over a 3 x 3 neighbourhood lens distortion is nearly a homography.
4. **Missing tags.** The grid is known, so a tag aruco missed is predicted from the homography
   of up to eight found tags nearest to it (grid distance), *verified* by reading its 10 x 10
   cells through that homography against the marker's known pattern (at most
   ``max_bit_errors`` wrong cells, black/white contrast of at least 20 DN), then refined and
   checked as in 2 and 3. This recovers small and strongly distorted tags near the border.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from graycal.targets.target import AprilGrid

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
def _tag_points_W(t: AprilGrid, tag: int) -> np.ndarray:
    """A tag's four corners on the board (x, y in W; read-only, cached)."""
    r, c = divmod(tag, t.tag_cols)
    s, p = t.tag_size_m, t.pitch_m
    out = np.array([[c * p, r * p], [c * p + s, r * p], [c * p + s, r * p + s], [c * p, r * p + s]])
    out.flags.writeable = False
    return out


def _homography(t: AprilGrid, tags: list[int], found: dict[int, np.ndarray]) -> np.ndarray | None:
    if len(tags) < 2:
        return None
    src = np.concatenate([_tag_points_W(t, k) for k in tags])
    dst = np.concatenate([found[k] for k in tags])
    H, _ = cv2.findHomography(src, dst, 0)
    return H


def _apply(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(xy.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)


def _edge_px(quad: np.ndarray):
    """Mean side length of a tag ``(4, 2)``, or of each of ``(..., 4, 2)`` tags."""
    return np.mean(np.linalg.norm(quad - np.roll(quad, 1, axis=-2), axis=-1), axis=-1)


class _FrameDetector:
    def __init__(self, t: AprilGrid, gray: np.ndarray, o: AprilGridDetectOptions):
        self.t, self.gray, self.o = t, gray, o
        self.gray_f = gray.astype(np.float32)
        self.h, self.w = gray.shape[:2]
        self.n_tags = t.tag_rows * t.tag_cols

    def refine(self, quad: np.ndarray) -> np.ndarray:
        """One tag's corners from its edge lines (:meth:`refine_many`)."""
        return self.refine_many(quad[None])[0]

    def refine_many(self, quads: np.ndarray) -> np.ndarray:
        """Corners ``(T, 4, 2)`` from each tag's edge lines; NaN where moved too far or where a
        side gave fewer than 4 edge points (module docstring, 2). All tags' sides at once: per
        side ``n`` normals sampled every 0.25 px over ``±reach`` (one ``remap``), the edge point
        on each normal the centroid of the absolute derivative within 1.5 px of its peak, a
        total-least-squares line through a side's points (the principal axis of their
        scatter) and each corner the intersection of its two sides' lines."""
        T, n = quads.shape[0], self.o.n_edge_samples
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
        n_off = np.floor((2.0 * reach + 1e-9) / _PROFILE_STEP_PX).astype(int) + 1  # samples per normal
        J = int(n_off.max())
        off = -reach[:, None] + _PROFILE_STEP_PX * np.arange(J)  # (T, J)
        pts = base[:, :, :, None, :] + off[:, None, None, :, None] * normal[:, :, None, None, :]
        flat = pts.reshape(-1, J, 2).astype(np.float32)
        vals = cv2.remap(self.gray_f, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR).reshape(T, 4, n, J)
        der = np.abs(np.diff(vals, axis=3))  # (T, 4, n, J - 1)
        last = (n_off - 2)[:, None, None, None]  # the last valid derivative index per tag
        j = np.arange(J - 1)
        der = np.where(j <= last, der, -1.0)  # beyond a tag's own reach: never the peak
        w = int(round(1.5 / _PROFILE_STEP_PX))
        idx = np.clip(np.argmax(der, axis=3)[..., None] + np.arange(-w, w + 1), 0, last)
        wt = np.take_along_axis(der, idx, axis=3)
        total = wt.sum(axis=3)
        ok = total > 1e-6  # (T, 4, n)
        pos = off[:, 0, None, None] + _PROFILE_STEP_PX * (wt * (idx + 0.5)).sum(axis=3) / np.where(ok, total, 1.0)
        e = base + pos[..., None] * normal[:, :, None, :]  # (T, 4, n, 2)
        m = ok.astype(float)
        count = m.sum(axis=2)  # (T, 4)
        c = (m[..., None] * e).sum(axis=2) / np.maximum(count, 1.0)[..., None]
        q = (e - c[:, :, None, :]) * m[..., None]
        scatter = np.einsum("tank,tanl->takl", q, q)
        direction = np.linalg.eigh(scatter)[1][..., :, 1]  # the principal axis (largest eigenvalue)
        c1, d1 = np.roll(c, 1, axis=1), np.roll(direction, 1, axis=1)  # corner k: sides k - 1 and k
        A = np.stack([d1, -direction], axis=-1)  # (T, 4, 2, 2)
        det = np.linalg.det(A)
        good = (np.abs(det) >= 1e-3) & (count >= 4).all(axis=1, keepdims=True) & inside[:, None]
        A = np.where(good[..., None, None], A, np.eye(2))
        t = np.linalg.solve(A, (c - c1)[..., None])[..., 0, 0]
        ref = c1 + t[..., None] * d1
        ref = np.where(good.all(axis=1)[:, None, None], ref, np.nan)
        moved = np.linalg.norm(ref - quads, axis=2) > self.o.max_refine_shift_px + 0.05 * edge[:, None]
        return np.where(moved[..., None], np.nan, ref)

    def neighbours(self, tag: int, found: dict, radius: int) -> list[int]:
        """The tags of ``found`` (in its order) within ``radius`` grid steps of ``tag``, itself left out."""
        keys = np.fromiter(found, dtype=np.int64, count=len(found))
        r, c = divmod(tag, self.t.tag_cols)
        near = np.maximum(np.abs(keys // self.t.tag_cols - r), np.abs(keys % self.t.tag_cols - c)) <= radius
        return [int(k) for k in keys[near & (keys != tag)]]

    def verify_cells(self, tag: int, H: np.ndarray) -> bool:
        s, p = self.t.tag_size_m, self.t.pitch_m
        r, c = divmod(tag, self.t.tag_cols)
        g = (np.arange(10) + 0.5) * (s / 10.0)
        xx, yy = np.meshgrid(c * p + g, r * p + g)
        uv = _apply(H, np.stack([xx.ravel(), yy.ravel()], -1)).astype(np.float32)
        vals = cv2.remap(self.gray, uv[:, 0].reshape(10, 10), uv[:, 1].reshape(10, 10), cv2.INTER_LINEAR).astype(float)
        expect = _cells_W(tag)
        mu_w, mu_b = vals[expect].mean(), vals[~expect].mean()
        if mu_w - mu_b < 20.0:
            return False
        wrong = (vals > 0.5 * (mu_w + mu_b)) != expect
        return int(wrong.sum()) <= self.o.max_bit_errors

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
        return self.check(found)

    def predict(self, found: dict) -> None:
        cols = self.t.tag_cols
        for tag in range(self.n_tags):
            if tag in found:
                continue
            r, c = divmod(tag, cols)
            good = [k for k in found if np.isfinite(found[k]).all()]
            good.sort(key=lambda k: max(abs(k // cols - r), abs(k % cols - c)))
            H = _homography(self.t, good[:8], found)
            if H is None:
                continue
            quad = _apply(H, _tag_points_W(self.t, tag))
            if _edge_px(quad) < self.o.min_tag_edge_px or not self.verify_cells(tag, H):
                continue
            ref = self.refine(quad)
            if np.isfinite(ref).any():
                found[tag] = ref

    def check(self, found: dict) -> dict[int, np.ndarray]:
        """Drop corners that disagree with their neighbours' homography (module docstring, 3)."""
        good = {k: q for k, q in found.items() if np.isfinite(q).all()}
        out = {}
        for tag, quad in found.items():
            nb = self.neighbours(tag, good, 1)
            H = _homography(self.t, nb, good)
            if H is not None:
                pred = _apply(H, _tag_points_W(self.t, tag))
                limit = self.o.consistency_px + 0.03 * _edge_px(pred)
                quad = np.where((np.linalg.norm(quad - pred, axis=1) <= limit)[:, None], quad, np.nan)
            out[tag] = quad
        return out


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
