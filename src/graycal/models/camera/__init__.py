"""Camera models behind one interface (:class:`CameraModel`) and a name registry.

Registry names follow Kalibr where it has one (docs/conventions.md):
``pinhole-radial``, ``pinhole-radtan``, ``pinhole-equi``.
"""

from __future__ import annotations

from graycal.errors import InputError
from graycal.models.camera.base import CameraModel
from graycal.models.camera.pinhole_equi import PinholeEqui
from graycal.models.camera.pinhole_radial import PinholeRadial
from graycal.models.camera.pinhole_radtan import PinholeRadtan

CAMERA_MODELS: dict[str, type[CameraModel]] = {cls.name: cls for cls in (PinholeRadial, PinholeRadtan, PinholeEqui)}


def camera_model_class(name: str) -> type[CameraModel]:
    """The model class registered under ``name`` (InputError naming the known ones otherwise)."""
    try:
        return CAMERA_MODELS[name]
    except KeyError:
        raise InputError("camera_model", f"unknown camera model {name!r}; known: {', '.join(CAMERA_MODELS)}") from None


def make_camera(name: str, intrinsics, distortion) -> CameraModel:
    """Instantiate a registered model."""
    return camera_model_class(name)(intrinsics, distortion)


__all__ = [
    "CAMERA_MODELS",
    "CameraModel",
    "PinholeEqui",
    "PinholeRadial",
    "PinholeRadtan",
    "camera_model_class",
    "make_camera",
]
