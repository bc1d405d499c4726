"""In-memory recordings and the file formats that produce or consume them."""

from graycal.data.recording import CameraStream, CornerObservations, ImuSamples, Recording

__all__ = ["CameraStream", "CornerObservations", "ImuSamples", "Recording"]
