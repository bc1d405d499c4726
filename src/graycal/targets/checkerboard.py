"""Checkerboard corners in one image: OpenCV's sector-based detector plus the board's orientation.

``cv2.findChessboardCornersSB`` returns the ``rows x cols`` inner corners row by row, already
sub-pixel accurate, but leaves two choices open that our corner ids fix:

1. **Handedness.** Seen on its face (from ``-z_W``, :mod:`graycal.models.target`), the board's
   x step (id + 1) and y step (id + cols) make a positive image cross product
   ``du_x dv_y - dv_x du_y > 0`` (u right, v down) in any in-plane rotation. A negative one is a
   mirrored labelling and is undone by reversing the order of the rows.
2. **The half turn.** Relabelling ``id -> N - 1 - id`` is the same grid turned by 180 deg. The
   square between corners 0, 1, cols and cols + 1 is black (:mod:`graycal.targets.texture`),
   its neighbour along the row (corners 1, 2, cols + 1, cols + 2) white; under the half turn
   the first square becomes the one between the last four corners, whose colour is that of
   ``rows + cols``: white when it is odd. So the darker colour class of all interior squares
   tells the orientation (one pair of squares flipped 8 of 157 rendered 4x5 frames under
   perspective and motion blur); a frame whose two classes differ by less than 8 grey levels is
   dropped. When ``rows + cols`` is even the half turn cannot be told (a board property, Kalibr
   has the same ambiguity) and the detector's order is kept.
3. **Speed.** SB runs first without ``CALIB_CB_ACCURACY`` (0.18 s against 0.7 s per
   1280x960 frame; the refinement below makes its upsampling redundant), and with it only when
   the fast pass finds nothing (on OpenCV's 13 real boards the fast pass alone finds 12).
4. **Accuracy.** The SB corners are refined by ``cv2.cornerSubPix`` (these are X-junctions, on
   which it is unbiased) in a window of a quarter square: median error 0.04 px on rendered
   boards against 0.1 px for the SB corners alone.
"""

from __future__ import annotations

import cv2
import numpy as np

from graycal.models.target import Checkerboard

SB_FLAGS = (
    cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
)  # ACCURACY (4x slower) is redundant before cornerSubPix
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 0.001)


def _mean_at(gray: np.ndarray, uv: np.ndarray, half: int) -> float:
    patch = cv2.getRectSubPix(gray, (2 * half + 1, 2 * half + 1), (float(uv[0]), float(uv[1])))
    return float(patch.mean())


def orient_checkerboard(
    t: Checkerboard, gray: np.ndarray, uv: np.ndarray, min_contrast: float = 8.0
) -> np.ndarray | None:
    """Corner pixels ``(rows * cols, 2)`` reordered into our ids (see module docstring), or None
    when the half turn cannot be told in this image (the two square colours differ by less
    than ``min_contrast`` grey levels): the frame is then dropped rather than mislabelled.

    The half turn is decided on every interior square at once: the square between corners
    ``(i, j)`` and ``(i + 1, j + 1)`` is black when ``i + j`` is even (the first square's class);
    with ``rows + cols`` odd the half turn swaps the classes, so the darker class decides."""
    grid = uv.reshape(t.rows, t.cols, 2)
    dx = grid[0, 1] - grid[0, 0]
    dy = grid[1, 0] - grid[0, 0]
    if dx[0] * dy[1] - dx[1] * dy[0] < 0:
        grid = grid[::-1]
    if (t.rows + t.cols) % 2 == 1:
        centres = 0.25 * (grid[:-1, :-1] + grid[:-1, 1:] + grid[1:, :-1] + grid[1:, 1:])  # (rows - 1, cols - 1, 2)
        half = max(1, int(0.15 * np.linalg.norm(grid[1, 1] - grid[0, 0])))
        means = np.array([[_mean_at(gray, c, half) for c in row] for row in centres])
        parity = np.add.outer(np.arange(means.shape[0]), np.arange(means.shape[1])) % 2
        even, odd = float(means[parity == 0].mean()), float(means[parity == 1].mean())
        if abs(even - odd) < min_contrast:
            return None
        if even > odd:
            grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2)


def detect_checkerboard(t: Checkerboard, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner ids and pixels (all of them, or none: the SB detector needs the whole board)."""
    found, corners = cv2.findChessboardCornersSB(gray, (t.cols, t.rows), flags=SB_FLAGS)
    if not found:  # the upsampling ACCURACY pass finds some small or blurred boards the fast one misses
        found, corners = cv2.findChessboardCornersSB(gray, (t.cols, t.rows), flags=SB_FLAGS | cv2.CALIB_CB_ACCURACY)
    if not found or corners is None:
        return np.zeros(0, np.int64), np.zeros((0, 2))
    uv = orient_checkerboard(t, gray, corners.reshape(-1, 2).astype(float))
    if uv is None:
        return np.zeros(0, np.int64), np.zeros((0, 2))
    grid = uv.reshape(t.rows, t.cols, 2)
    square_px = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2)))
    half = int(np.clip(0.25 * square_px, 2, 11))
    uv = (
        cv2.cornerSubPix(gray, uv.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), _SUBPIX_CRITERIA)
        .reshape(-1, 2)
        .astype(float)
    )
    return np.arange(t.rows * t.cols, dtype=np.int64), uv
