"""Homographies ``W -> image`` of many point sets at once, for the AprilGrid's grid reasoning.

Each set ``t`` fits ``u ~ H p`` (``h_33 = 1``) to its points ``p`` (board, ``W``) and ``u``
(image) with weights 0 or 1, by the linear least-squares solution of the two equations per
point, ``h_1 x + h_2 y + h_3 - u (h_7 x + h_8 y) = u`` and likewise for ``v``, in
Hartley-normalised coordinates (each side's points centred, mean distance sqrt 2), then three
Gauss-Newton steps on the reprojection error, as ``cv2.findHomography`` (method 0) polishes its
own: batched 8 x 8 solves instead of an OpenCV call per set. A test holds the predictions within
1e-3 px of ``findHomography``'s (docs/detection.md has the measured agreement).
"""

from __future__ import annotations

import numpy as np


def fit_homographies(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``H`` (T, 3, 3) of each set of ``src`` (T, P, 2) -> ``dst`` (T, P, 2) with weights ``w``
    (T, P); NaN for a set with fewer than 4 weighted points."""
    T = src.shape[0]
    use = w.sum(axis=1) >= 4
    n = np.maximum(w.sum(axis=1), 1.0)[:, None]

    def normaliser(x):
        c = (w[..., None] * x).sum(axis=1) / n
        d = (w * np.linalg.norm(x - c[:, None], axis=2)).sum(axis=1, keepdims=True) / n
        return c, np.sqrt(2.0) / np.maximum(d, 1e-12)

    cs, ss = normaliser(src)
    cd, sd = normaliser(dst)
    p = (src - cs[:, None]) * ss[..., None]
    u = (dst - cd[:, None]) * sd[..., None]
    x, y, one, zero = p[..., 0], p[..., 1], np.ones_like(w), np.zeros_like(w)
    ww = np.concatenate([w, w], axis=1)

    def rows(pu, pv, den):
        """``d(u, v) / dh`` at predictions ``(pu, pv)`` with denominator ``den``; at ``(u, v)``
        and ``den = 1`` these are the algebraic equations' rows."""
        ru = np.stack([x, y, one, zero, zero, zero, -pu * x, -pu * y], axis=-1)
        rv = np.stack([zero, zero, zero, x, y, one, -pv * x, -pv * y], axis=-1)
        return np.concatenate([ru, rv], axis=1) / np.concatenate([den, den], axis=1)[..., None] * ww[..., None]

    def solve(Jr, r):
        Jt = Jr.transpose(0, 2, 1)
        N = Jt @ Jr + np.where(use, 1e-12, 1.0)[:, None, None] * np.eye(8)
        return np.linalg.solve(N, Jt @ r[..., None])[..., 0]

    h = solve(rows(u[..., 0], u[..., 1], one), np.concatenate([u[..., 0], u[..., 1]], axis=1) * ww)
    for _ in range(3):  # Gauss-Newton on the reprojection error, as findHomography's polish
        den = h[:, None, 6] * x + h[:, None, 7] * y + 1.0
        pu = (h[:, None, 0] * x + h[:, None, 1] * y + h[:, None, 2]) / den
        pv = (h[:, None, 3] * x + h[:, None, 4] * y + h[:, None, 5]) / den
        h = h + solve(rows(pu, pv, den), np.concatenate([u[..., 0] - pu, u[..., 1] - pv], axis=1) * ww)
    H_n = np.concatenate([h, np.ones((T, 1))], axis=1).reshape(T, 3, 3)
    # back to the sets' own coordinates: H = N_dst^-1 H_n N_src
    N_src = np.zeros((T, 3, 3))
    N_src[:, 0, 0] = N_src[:, 1, 1] = ss[:, 0]
    N_src[:, :2, 2] = -cs * ss
    N_src[:, 2, 2] = 1.0
    N_dst_inv = np.zeros((T, 3, 3))
    N_dst_inv[:, 0, 0] = N_dst_inv[:, 1, 1] = 1.0 / sd[:, 0]
    N_dst_inv[:, :2, 2] = cd
    N_dst_inv[:, 2, 2] = 1.0
    H = N_dst_inv @ H_n @ N_src
    return np.where(use[:, None, None], H / H[:, 2:3, 2:3], np.nan)


def apply_homographies(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points ``xy`` (T, K, 2) mapped by each set's ``H`` (T, 3, 3)."""
    q = xy @ H[:, :, :2].transpose(0, 2, 1) + H[:, None, :, 2]
    return q[..., :2] / q[..., 2:3]
