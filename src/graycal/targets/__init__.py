"""Calibration targets: finding them in images (``detect``), drawing them (``texture``) and the
corner cache. The definitions live in ``models.target``, the target files in
``data.target_yaml``; both are re-exported here."""

from graycal.data.target_yaml import read_target_yaml, write_target_yaml
from graycal.models.target import AprilGrid, Charuco, Checkerboard, Target, target_to_kalibr_dict

__all__ = [
    "AprilGrid",
    "Charuco",
    "Checkerboard",
    "Target",
    "read_target_yaml",
    "target_to_kalibr_dict",
    "write_target_yaml",
]
