"""What a printed target looks like: its page as an image over the target plane ``W`` (z = 0).

A :class:`Texture` stores intensities in ``[0, 1]`` on a regular grid of the plane: pixel
``(i, j)`` (row, column) covers the square centred at ``x = x0 + (j + 0.5) m``,
``y = y0 + (i + 0.5) m`` with ``m = m_per_px``, so the array, displayed with row 0 on top, shows
the plane as seen from ``-z`` (x right, y down). A face that looks along ``+z`` (Kalibr's
AprilGrid, see :mod:`graycal.models.target`) is therefore stored mirrored left-right, so that a
camera in front of it sees it the right way round.

- checkerboard: ``(rows + 1) x (cols + 1)`` squares; the square diagonally outside corner 0
  (centre ``(-s/2, -s/2)``) is black, which fixes the board's orientation for detection when
  ``rows + cols`` is odd.
- aprilgrid: each tag is OpenCV's ``DICT_APRILTAG_36h11`` marker with a 2-cell black border
  (10 x 10 cells over ``tagSize``), turned so that aruco's corner order ``(0, 1, 2, 3)`` lands
  on Kalibr's ``(1, 0, 3, 2)``: seen from ``-z`` it is the marker mirrored left-right. As
  Kalibr's target generator prints it (``symmCorners``, on by default), a black square of side
  ``g = tagSpacing * tagSize`` sits diagonally outside each of a tag's four corners: the squares
  fill every crossing of the white lanes between the tags, the outer lanes included (lane ``k``
  spans ``[k p - g, k p)`` in x and in y, ``k = 0 .. tagCols`` / ``tagRows``, ``p`` the pitch),
  so that every tag corner is an X-junction where the tag's border touches a square at one point.
  ``corner_squares=False`` draws the grid without them (L-junctions, a target nobody prints;
  kept to measure what the squares change).
- charuco: OpenCV's own ``CharucoBoard.generateImage``.

A white margin of one square (or one tag pitch) surrounds every board, as printed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from graycal.models.target import AprilGrid, Charuco, Checkerboard, Target


@dataclass(frozen=True, eq=False)
class Texture:
    image: np.ndarray  # (H, W) float32 in [0, 1]
    x0_m: float
    y0_m: float
    m_per_px: float

    def plane_to_pixel(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous texture coordinates (column, row; pixel centres at integers) of plane points."""
        return (x_m - self.x0_m) / self.m_per_px - 0.5, (y_m - self.y0_m) / self.m_per_px - 0.5


def _area_sampled(white, x0: float, y0: float, x1: float, y1: float, m: float, sub: int = 4) -> Texture:
    """Texture whose pixel is the white fraction of its area (``sub x sub`` point samples of
    ``white(x, y) -> bool``): an anti-aliased page, so bilinear reads put every edge where it
    is on the board to a small fraction of a texture pixel, whatever the grid's alignment."""
    w = int(np.ceil((x1 - x0) / m))
    h = int(np.ceil((y1 - y0) / m))
    img = np.empty((h, w), np.float32)
    off = (np.arange(sub) + 0.5) / sub
    xs = x0 + (np.arange(w)[:, None] + off[None, :]).ravel() * m
    rows = max(1, 4_000_000 // (w * sub * sub))
    for i0 in range(0, h, rows):
        i1 = min(h, i0 + rows)
        ys = y0 + (np.arange(i0, i1)[:, None] + off[None, :]).ravel() * m
        vals = white(xs[None, :], ys[:, None]).astype(np.float32)
        img[i0:i1] = vals.reshape(i1 - i0, sub, w, sub).mean(axis=(1, 3))
    return Texture(img, x0, y0, m)


def checkerboard_texture(t: Checkerboard, m_per_px: float) -> Texture:
    sx, sy = t.col_spacing_m, t.row_spacing_m

    def white(x, y):
        ci = np.floor(x / sx).astype(int) + 1  # square column, 0 .. cols
        ri = np.floor(y / sy).astype(int) + 1
        inside = (ri >= 0) & (ri <= t.rows) & (ci >= 0) & (ci <= t.cols)
        return ~(inside & ((ri + ci) % 2 == 0))

    return _area_sampled(white, -2.0 * sx, -2.0 * sy, (t.cols + 1) * sx, (t.rows + 1) * sy, m_per_px)


def aprilgrid_texture(t: AprilGrid, m_per_px: float, corner_squares: bool = True) -> Texture:
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    p, s = t.pitch_m, t.tag_size_m
    n = t.tag_rows * t.tag_cols
    cells = np.stack(
        [np.fliplr(cv2.aruco.generateImageMarker(dictionary, k, 10, borderBits=2) > 127) for k in range(n)]
    )

    def white(x, y):
        c, r = np.floor(x / p).astype(int), np.floor(y / p).astype(int)
        j, i = np.floor((x - c * p) / (s / 10)).astype(int), np.floor((y - r * p) / (s / 10)).astype(int)
        on_tag = (c >= 0) & (c < t.tag_cols) & (r >= 0) & (r < t.tag_rows) & (j < 10) & (i < 10)
        tag = np.clip(r, 0, t.tag_rows - 1) * t.tag_cols + np.clip(c, 0, t.tag_cols - 1)
        white = np.where(on_tag, cells[tag, np.clip(i, 0, 9), np.clip(j, 0, 9)], True)
        if corner_squares:
            white &= ~(_in_lane(x, p, g, t.tag_cols) & _in_lane(y, p, g, t.tag_rows))
        return white

    g = p - s  # = tagSpacing * tagSize
    return _area_sampled(white, -p, -p, t.tag_cols * p + s, t.tag_rows * p + s, m_per_px)


def _in_lane(x: np.ndarray, p: float, g: float, n: int) -> np.ndarray:
    """Whether ``x`` lies in one of the ``n + 1`` lanes ``[k p - g, k p)`` between and around
    ``n`` tags of pitch ``p`` (lane width ``g``)."""
    k = np.floor((x + g) / p)
    return (k >= 0) & (k <= n) & (x - k * p < 0.0)


def charuco_board(t: Charuco):
    """OpenCV's board object for a :class:`Charuco` target."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, t.dictionary))
    return cv2.aruco.CharucoBoard((t.squares_x, t.squares_y), t.square_size_m, t.marker_size_m, dictionary)


def charuco_texture(t: Charuco, m_per_px: float) -> Texture:
    n = max(1, int(round(t.square_size_m / m_per_px)))  # whole pixels per square: exact scale
    page = charuco_board(t).generateImage(
        (t.squares_x * n + 2 * n, t.squares_y * n + 2 * n), marginSize=n, borderBits=1
    )
    m = t.square_size_m / n
    return Texture(page.astype(np.float32) / 255.0, -n * m, -n * m, m)


def target_texture(target: Target, m_per_px: float, corner_squares: bool = True) -> Texture:
    """The printed page of ``target`` sampled every ``m_per_px`` metres (``corner_squares``:
    an AprilGrid's, module docstring)."""
    if isinstance(target, Checkerboard):
        return checkerboard_texture(target, m_per_px)
    if isinstance(target, AprilGrid):
        return aprilgrid_texture(target, m_per_px, corner_squares)
    return charuco_texture(target, m_per_px)
