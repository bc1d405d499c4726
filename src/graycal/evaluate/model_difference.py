"""How far apart two camera models are, in pixels: the metric of the TUM VI references.

Every ``step``-th pixel centre ``(u, v)`` of the image is unprojected with model ``A`` to a ray;
the rays less than ``max_angle_deg`` off the optical axis (``z``) are projected with model
``B``; the result is the rms of ``|π_B(π_A⁻¹(u, v)) - (u, v)|`` over the rays both models
accept. It compares what matters downstream (where a ray lands) and is blind to parameter
trade-offs that move no ray, such as a focal length against the first distortion term.
"""

from __future__ import annotations

import numpy as np

from graycal.models.camera import make_camera


def model_difference_px(
    model_a: tuple[str, object, object],
    model_b: tuple[str, object, object],
    resolution: tuple[int, int],
    max_angle_deg: float = 60.0,
    step: int = 4,
) -> float:
    """``model_a``, ``model_b``: ``(camera model name, intrinsics, distortion)``."""
    a, b = make_camera(*model_a), make_camera(*model_b)
    U, V = np.meshgrid(np.arange(0, resolution[0], step, dtype=float), np.arange(0, resolution[1], step, dtype=float))
    uv = np.stack([U.ravel(), V.ravel()], -1)
    rays, ok = a.unproject(uv)
    cos = rays[:, 2] / np.maximum(np.linalg.norm(rays, axis=1), 1e-300)
    keep = ok & (cos > np.cos(np.radians(max_angle_deg)))
    projected, valid = b.project(rays[keep])[:2]
    d = np.linalg.norm(projected - uv[keep], axis=1)[valid]
    return float(np.sqrt(np.mean(d**2))) if d.size else float("nan")
