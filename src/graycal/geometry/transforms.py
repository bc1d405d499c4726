"""Rigid transforms ``T_A_B`` (4x4, ``p_A = T_A_B @ p_B``) and Euler-angle helpers."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_transform(R_A_B: np.ndarray, t_A_B: np.ndarray) -> np.ndarray:
    """Assemble ``T_A_B = [[R_A_B, t_A_B], [0, 1]]``."""
    T = np.eye(4)
    T[:3, :3] = R_A_B
    T[:3, 3] = t_A_B
    return T


def invert_transform(T_A_B: np.ndarray) -> np.ndarray:
    """``T_B_A = [[R.T, -R.T t], [0, 1]]``."""
    R = T_A_B[:3, :3]
    t = T_A_B[:3, 3]
    return make_transform(R.T, -R.T @ t)


def transform_points(T_A_B: np.ndarray, p_B: np.ndarray) -> np.ndarray:
    """``p_A = R_A_B p_B + t_A_B`` for points of shape ``(..., 3)``."""
    return np.asarray(p_B) @ T_A_B[:3, :3].T + T_A_B[:3, 3]


def euler_xyz_deg_to_matrix(angles_deg) -> np.ndarray:
    """Rotation from extrinsic x-y-z Euler angles in degrees (scipy's ``"xyz"``):
    ``R = Rz(γ) @ Ry(β) @ Rx(α)`` for ``angles_deg = [α, β, γ]``."""
    return Rotation.from_euler("xyz", np.asarray(angles_deg, dtype=float), degrees=True).as_matrix()


def matrix_to_euler_xyz_deg(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`euler_xyz_deg_to_matrix`."""
    return Rotation.from_matrix(R).as_euler("xyz", degrees=True)
