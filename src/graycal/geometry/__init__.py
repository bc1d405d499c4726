"""Rotations and rigid transforms (right-perturbation convention, see docs/conventions.md)."""

from graycal.geometry.so3 import (
    boxminus,
    boxplus,
    exp,
    hat,
    log,
    right_jacobian,
    vee,
)
from graycal.geometry.transforms import (
    euler_xyz_deg_to_matrix,
    invert_transform,
    make_transform,
    matrix_to_euler_xyz_deg,
    transform_points,
)

__all__ = [
    "boxminus",
    "boxplus",
    "euler_xyz_deg_to_matrix",
    "exp",
    "hat",
    "invert_transform",
    "log",
    "make_transform",
    "matrix_to_euler_xyz_deg",
    "right_jacobian",
    "transform_points",
    "vee",
]
