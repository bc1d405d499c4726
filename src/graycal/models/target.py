"""Kalibr calibration targets and their corner points in the target frame ``W`` (z = 0 plane).

- checkerboard: ``targetRows x targetCols`` inner corners, ``rowSpacingMeters`` between rows
  and ``colSpacingMeters`` between columns; corner id ``r * targetCols + c`` at
  ``(c * colSpacing, r * rowSpacing, 0)``.
- aprilgrid: ``tagRows x tagCols`` tags of edge ``tagSize``, pitch ``tagSize * (1 +
  tagSpacing)``; tag ids row-major from the grid origin, four corners per tag in Kalibr's
  order bottom-left, bottom-right, top-right, top-left; corner id ``4 * tag_id + k`` at
  ``(c pitch + [0, s, s, 0][k], r pitch + [0, 0, s, s][k], 0)``.
- charuco (our YAML, OpenCV's board): ``squaresX x squaresY`` squares of ``squareSize`` with
  ArUco markers of ``markerSize`` from ``dictionary`` in the white squares; the corners are the
  ``(squaresX - 1) x (squaresY - 1)`` inner chessboard corners, id ``r * (squaresX - 1) + c`` at
  ``((c + 1) squareSize, (r + 1) squareSize, 0)`` (OpenCV's charuco ids and object points).

``face_z_sign`` says from which side of the plane the printed face is seen: a Kalibr AprilGrid
is drawn with its y axis up the page, so its face looks along ``+z`` (a camera in front has
``z_C`` roughly along ``-z_W``); OpenCV's boards are drawn with y down the page, so their face
looks along ``-z``. The simulator places its camera on the face side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graycal.errors import InputError


@dataclass(frozen=True)
class Checkerboard:
    rows: int
    cols: int
    row_spacing_m: float
    col_spacing_m: float

    kind = "checkerboard"
    face_z_sign = -1

    def points_W(self) -> tuple[np.ndarray, np.ndarray]:
        """Corner ids ``(N,)`` and positions ``(N, 3)``."""
        r, c = np.divmod(np.arange(self.rows * self.cols), self.cols)
        pts = np.stack([c * self.col_spacing_m, r * self.row_spacing_m, np.zeros(r.size)], axis=-1)
        return np.arange(r.size), pts

    def size_m(self) -> tuple[float, float]:
        return (self.cols - 1) * self.col_spacing_m, (self.rows - 1) * self.row_spacing_m


@dataclass(frozen=True)
class AprilGrid:
    tag_rows: int
    tag_cols: int
    tag_size_m: float
    tag_spacing: float

    kind = "aprilgrid"
    face_z_sign = 1
    corners_per_tag = 4  # corner id 4 tag + k is corner k of its tag (the targets without tags: 0)

    @property
    def pitch_m(self) -> float:
        return self.tag_size_m * (1.0 + self.tag_spacing)

    def points_W(self) -> tuple[np.ndarray, np.ndarray]:
        tag = np.repeat(np.arange(self.tag_rows * self.tag_cols), 4)
        k = np.tile(np.arange(4), self.tag_rows * self.tag_cols)
        r, c = np.divmod(tag, self.tag_cols)
        s = self.tag_size_m
        dx = np.array([0.0, s, s, 0.0])[k]
        dy = np.array([0.0, 0.0, s, s])[k]
        pts = np.stack([c * self.pitch_m + dx, r * self.pitch_m + dy, np.zeros(tag.size)], axis=-1)
        return 4 * tag + k, pts

    def size_m(self) -> tuple[float, float]:
        return (self.tag_cols - 1) * self.pitch_m + self.tag_size_m, (
            self.tag_rows - 1
        ) * self.pitch_m + self.tag_size_m


CHARUCO_DICTIONARIES = (
    "DICT_4X4_50",
    "DICT_4X4_100",
    "DICT_4X4_250",
    "DICT_4X4_1000",
    "DICT_5X5_50",
    "DICT_5X5_100",
    "DICT_5X5_250",
    "DICT_5X5_1000",
    "DICT_6X6_50",
    "DICT_6X6_100",
    "DICT_6X6_250",
    "DICT_6X6_1000",
    "DICT_ARUCO_ORIGINAL",
    "DICT_APRILTAG_36h11",
)


@dataclass(frozen=True)
class Charuco:
    squares_x: int
    squares_y: int
    square_size_m: float
    marker_size_m: float
    dictionary: str = "DICT_5X5_100"

    kind = "charuco"
    face_z_sign = -1

    @property
    def corner_cols(self) -> int:
        return self.squares_x - 1

    @property
    def corner_rows(self) -> int:
        return self.squares_y - 1

    def points_W(self) -> tuple[np.ndarray, np.ndarray]:
        r, c = np.divmod(np.arange(self.corner_rows * self.corner_cols), self.corner_cols)
        s = self.square_size_m
        pts = np.stack([(c + 1) * s, (r + 1) * s, np.zeros(r.size)], axis=-1)
        return np.arange(r.size), pts

    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_size_m, self.squares_y * self.square_size_m


Target = Checkerboard | AprilGrid | Charuco

_KEYS = {
    "checkerboard": ("targetRows", "targetCols", "rowSpacingMeters", "colSpacingMeters"),
    "aprilgrid": ("tagRows", "tagCols", "tagSize", "tagSpacing"),
    "charuco": ("squaresX", "squaresY", "squareSize", "markerSize"),
}
_OPTIONAL = {"charuco": ("dictionary",)}


MAX_BOARD_CELLS = 200  # squares, corners or tags along one side of a board


def target_from_dict(d: dict, source: str | Path = "target") -> Target:
    """Build a target from Kalibr's keys; any missing, unknown or ill-typed key is an error."""
    if not isinstance(d, dict):
        raise InputError(source, "target file must be a YAML mapping")
    kind = d.get("target_type")
    if kind not in _KEYS:
        raise InputError(source, f"target_type must be one of {sorted(_KEYS)}, got {kind!r}")
    need = _KEYS[kind]
    missing = [k for k in need if k not in d]
    if missing:
        raise InputError(source, f"{kind} target is missing key(s) {', '.join(missing)}")
    unknown = sorted(set(d) - set(need) - set(_OPTIONAL.get(kind, ())) - {"target_type"})
    if unknown:
        raise InputError(source, f"unknown key(s) for a {kind} target: {', '.join(unknown)}")
    try:
        ints = [int(d[k]) for k in need[:2]]
        floats = [float(d[k]) for k in need[2:]]
    except (TypeError, ValueError):
        raise InputError(source, f"{kind} target values must be numbers: {', '.join(need)}") from None
    if min(ints) < 2 or ints != [d[k] for k in need[:2]]:
        raise InputError(source, f"{need[0]} and {need[1]} must be integers >= 2")
    if max(ints) > MAX_BOARD_CELLS:
        raise InputError(
            source,
            f"{need[0]} x {need[1]} = {ints[0]} x {ints[1]}: more than {MAX_BOARD_CELLS} along a side is not a printable board",
        )
    if not all(math.isfinite(v) for v in floats) or max(floats) > 10.0:
        raise InputError(
            source, f"sizes {', '.join(need[2:])} must be finite and in metres (at most 10 m), got {floats}"
        )
    if kind == "checkerboard":
        if min(floats) <= 0:
            raise InputError(source, "rowSpacingMeters and colSpacingMeters must be positive")
        return Checkerboard(ints[0], ints[1], floats[0], floats[1])
    if kind == "charuco":
        dictionary = d.get("dictionary", "DICT_5X5_100")
        if dictionary not in CHARUCO_DICTIONARIES:
            raise InputError(source, f"dictionary must be one of {', '.join(CHARUCO_DICTIONARIES)}, got {dictionary!r}")
        if not (0 < floats[1] < floats[0]):
            raise InputError(source, "squareSize must be positive and markerSize between 0 and squareSize")
        return Charuco(ints[0], ints[1], floats[0], floats[1], dictionary)
    if floats[0] <= 0 or floats[1] < 0:
        raise InputError(source, "tagSize must be positive and tagSpacing non-negative")
    return AprilGrid(ints[0], ints[1], floats[0], floats[1])


def target_to_kalibr_dict(target: Target) -> dict:
    if isinstance(target, Checkerboard):
        return {
            "target_type": "checkerboard",
            "targetRows": target.rows,
            "targetCols": target.cols,
            "rowSpacingMeters": float(target.row_spacing_m),
            "colSpacingMeters": float(target.col_spacing_m),
        }
    if isinstance(target, Charuco):
        return {
            "target_type": "charuco",
            "squaresX": target.squares_x,
            "squaresY": target.squares_y,
            "squareSize": float(target.square_size_m),
            "markerSize": float(target.marker_size_m),
            "dictionary": target.dictionary,
        }
    return {
        "target_type": "aprilgrid",
        "tagRows": target.tag_rows,
        "tagCols": target.tag_cols,
        "tagSize": float(target.tag_size_m),
        "tagSpacing": float(target.tag_spacing),
    }
