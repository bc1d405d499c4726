"""ChArUco corners in one image with OpenCV's ``CharucoDetector``.

OpenCV finds the ArUco markers, interpolates the chessboard corners between them with the
board's local homographies and refines them to sub-pixel; its corner ids and object points are
ours (:class:`graycal.models.target.Charuco`), so nothing is reordered. Partial views are
fine: every corner with two neighbouring markers found is reported.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from graycal.models.target import Charuco
from graycal.targets.texture import charuco_board


@lru_cache(maxsize=8)
def _detector(t: Charuco):
    return cv2.aruco.CharucoDetector(charuco_board(t))


def detect_charuco(t: Charuco, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    corners, ids, _, _ = _detector(t).detectBoard(gray)
    if ids is None or corners is None or len(ids) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2))
    ids = ids.reshape(-1).astype(np.int64)
    uv = corners.reshape(-1, 2).astype(float)
    order = np.argsort(ids)
    return ids[order], uv[order]
