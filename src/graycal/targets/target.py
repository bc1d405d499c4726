"""Kalibr calibration targets and their corner points in the target frame ``W`` (z = 0 plane).

- checkerboard: ``targetRows x targetCols`` inner corners, ``rowSpacingMeters`` between rows
  and ``colSpacingMeters`` between columns; corner id ``r * targetCols + c`` at
  ``(c * colSpacing, r * rowSpacing, 0)``.
- aprilgrid: ``tagRows x tagCols`` tags of edge ``tagSize``, pitch ``tagSize * (1 +
  tagSpacing)``; tag ids row-major from the grid origin, four corners per tag in Kalibr's
  order bottom-left, bottom-right, top-right, top-left; corner id ``4 * tag_id + k`` at
  ``(c pitch + [0, s, s, 0][k], r pitch + [0, 0, s, s][k], 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from graycal.errors import InputError


@dataclass(frozen=True)
class Checkerboard:
    rows: int
    cols: int
    row_spacing_m: float
    col_spacing_m: float

    kind = "checkerboard"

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
        return (self.tag_cols - 1) * self.pitch_m + self.tag_size_m, (self.tag_rows - 1) * self.pitch_m + self.tag_size_m


Target = Checkerboard | AprilGrid

_KEYS = {
    "checkerboard": ("targetRows", "targetCols", "rowSpacingMeters", "colSpacingMeters"),
    "aprilgrid": ("tagRows", "tagCols", "tagSize", "tagSpacing"),
}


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
    unknown = sorted(set(d) - set(need) - {"target_type"})
    if unknown:
        raise InputError(source, f"unknown key(s) for a {kind} target: {', '.join(unknown)}")
    try:
        ints = [int(d[k]) for k in need[:2]]
        floats = [float(d[k]) for k in need[2:]]
    except (TypeError, ValueError):
        raise InputError(source, f"{kind} target values must be numbers: {', '.join(need)}") from None
    if min(ints) < 2 or ints != [d[k] for k in need[:2]]:
        raise InputError(source, f"{need[0]} and {need[1]} must be integers >= 2")
    if kind == "checkerboard":
        if min(floats) <= 0:
            raise InputError(source, "rowSpacingMeters and colSpacingMeters must be positive")
        return Checkerboard(ints[0], ints[1], floats[0], floats[1])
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
    return {
        "target_type": "aprilgrid",
        "tagRows": target.tag_rows,
        "tagCols": target.tag_cols,
        "tagSize": float(target.tag_size_m),
        "tagSpacing": float(target.tag_spacing),
    }


def read_target_yaml(path: str | Path) -> Target:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, "target file not found") from None
    except OSError as e:
        raise InputError(path, f"cannot read target file ({e.strerror})") from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise InputError(path, f"not valid YAML ({str(e).splitlines()[0]})") from None
    return target_from_dict(d, path)


def write_target_yaml(path: str | Path, target: Target) -> None:
    Path(path).write_text(yaml.safe_dump(target_to_kalibr_dict(target), sort_keys=False))
