"""Calibration targets: Kalibr target YAML -> 3-D corner points in the target frame W."""

from graycal.targets.target import (
    AprilGrid,
    Charuco,
    Checkerboard,
    Target,
    read_target_yaml,
    target_to_kalibr_dict,
    write_target_yaml,
)

__all__ = [
    "AprilGrid",
    "Charuco",
    "Checkerboard",
    "Target",
    "read_target_yaml",
    "target_to_kalibr_dict",
    "write_target_yaml",
]
