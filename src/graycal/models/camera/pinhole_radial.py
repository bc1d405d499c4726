"""``pinhole-radial``: one focal length and two radial coefficients (the reference model).

Parameters ``[f, cx, cy] + [k1, k2]``. With ``x = X/Z, y = Y/Z, r² = x² + y²``:

    d = 1 + k1 r² + k2 r⁴,    u = f x d + cx,    v = f y d + cy

This is ``pinhole-radtan`` with ``fx = fy = f`` and ``p1 = p2 = 0``; it shares that model's
distortion stage and valid domain (``Z > 0`` and ``1 + 3 k1 s + 5 k2 s² > 0`` out to s = r²).
"""

from __future__ import annotations

import numpy as np

from graycal.models.camera.base import _col
from graycal.models.camera.pinhole_radtan import BrownDistortionModel


class PinholeRadial(BrownDistortionModel):
    name = "pinhole-radial"
    intrinsic_names = ("f", "cx", "cy")
    distortion_names = ("k1", "k2")
    kalibr_distortion_model = "radtan"

    @classmethod
    def _focal(cls, params):
        f = _col(params, 0)
        return f, f

    @classmethod
    def _pinhole_param_jacobian(cls, m):
        zero, one = np.zeros_like(m[..., 0]), np.ones_like(m[..., 0])
        return np.stack([np.stack([m[..., 0], one, zero], -1), np.stack([m[..., 1], zero, one], -1)], -2)
