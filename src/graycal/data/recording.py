"""The in-memory recording every reader produces and every estimator consumes.

Times are float64 seconds since ``t0_ns`` (the first IMU sample, int64 ns at I/O). IMU stamps
are on the IMU clock; frame stamps on the camera clock (``t_imu = t_cam + timeshift``). Corner
observations are stored flat over frames, sorted by frame, with ``offsets`` so that frame k's
corners are ``offsets[k]:offsets[k + 1]`` (frames without detections are empty ranges).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from graycal.data.images import ImageSource
from graycal.errors import DatasetError, InputError


def seconds_since(t_ns, t0_ns: int) -> np.ndarray:
    """int64 ns stamps -> float64 seconds since ``t0_ns`` (the one conversion every reader and
    the simulator use, so that a written and re-read recording is bit-identical)."""
    return (np.asarray(t_ns, dtype=np.int64) - np.int64(t0_ns)).astype(float) * 1e-9


def _ro(a, dtype=float) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ImuSamples:
    """IMU samples: ``t_s (N,)``, ``gyro_rad_s (N, 3)``, ``accel_m_s2 (N, 3)`` in frame I."""

    t_s: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "t_s", _ro(self.t_s))
        object.__setattr__(self, "gyro_rad_s", _ro(self.gyro_rad_s).reshape(-1, 3))
        object.__setattr__(self, "accel_m_s2", _ro(self.accel_m_s2).reshape(-1, 3))
        if not (self.t_s.shape[0] == self.gyro_rad_s.shape[0] == self.accel_m_s2.shape[0]):
            raise DatasetError(None, "IMU times, gyro and accel sample counts differ")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def rate_hz(self) -> float:
        """Nominal rate: 1 / median sample interval."""
        return float(1.0 / np.median(np.diff(self.t_s))) if len(self) > 1 else float("nan")


@dataclass(frozen=True, eq=False)
class CornerObservations:
    """Target corners seen by one camera, flat over frames (see module docstring)."""

    offsets: np.ndarray  # (F + 1,) int
    corner_id: np.ndarray  # (M,) int
    uv_px: np.ndarray  # (M, 2) measured, distorted pixels
    p_W_m: np.ndarray  # (M, 3) the corner on the target, frame W

    def __post_init__(self):
        object.__setattr__(self, "offsets", _ro(self.offsets, np.int64))
        object.__setattr__(self, "corner_id", _ro(self.corner_id, np.int64))
        object.__setattr__(self, "uv_px", _ro(self.uv_px).reshape(-1, 2))
        object.__setattr__(self, "p_W_m", _ro(self.p_W_m).reshape(-1, 3))

    @classmethod
    def from_frame_index(cls, n_frames: int, frame_index, corner_id, uv_px, p_W_m) -> CornerObservations:
        """Build from per-corner frame indices (any order; sorted here, stable within a frame)."""
        frame_index = np.asarray(frame_index, dtype=np.int64)
        order = np.argsort(frame_index, kind="stable")
        counts = np.bincount(frame_index, minlength=n_frames) if frame_index.size else np.zeros(n_frames, int)
        offsets = np.concatenate([[0], np.cumsum(counts)])
        return cls(
            offsets,
            np.asarray(corner_id)[order],
            np.asarray(uv_px, dtype=float).reshape(-1, 2)[order],
            np.asarray(p_W_m, dtype=float).reshape(-1, 3)[order],
        )

    @property
    def n_frames(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)

    def frame(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(corner_id, uv_px, p_W_m)`` of frame k."""
        a, b = self.offsets[k], self.offsets[k + 1]
        return self.corner_id[a:b], self.uv_px[a:b], self.p_W_m[a:b]

    def frame_index(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_frames), self.counts())

    def frames(self, keep: np.ndarray) -> CornerObservations:
        """The frames ``keep`` (indices, in the order given) with their corners."""
        keep = np.asarray(keep, dtype=np.int64)
        o = self.offsets
        rows = np.concatenate([np.arange(o[k], o[k + 1]) for k in keep]) if keep.size else np.zeros(0, int)
        fi = np.repeat(np.arange(keep.size), self.counts()[keep])
        return CornerObservations.from_frame_index(
            keep.size, fi, self.corner_id[rows], self.uv_px[rows], self.p_W_m[rows]
        )

    def select(self, keep: np.ndarray) -> CornerObservations:
        """The same frames with only the corners where ``keep`` (M,) is true."""
        keep = np.asarray(keep, dtype=bool)
        return CornerObservations.from_frame_index(
            self.n_frames, self.frame_index()[keep], self.corner_id[keep], self.uv_px[keep], self.p_W_m[keep]
        )


@dataclass(frozen=True, eq=False)
class CameraStream:
    """One camera: frame stamps (camera clock), optional images and corner detections."""

    name: str
    t_s: np.ndarray
    images: ImageSource | None = None
    corners: CornerObservations | None = None
    resolution: tuple[int, int] | None = None
    camera_model: str | None = None
    folder: str | None = None  # where the stream was read from (the corner cache goes there)

    def __post_init__(self):
        object.__setattr__(self, "t_s", _ro(self.t_s))
        if self.images is not None and len(self.images) != self.t_s.shape[0]:
            raise DatasetError(None, f"{self.name}: images ({len(self.images)}) != frames ({self.t_s.shape[0]})")
        if self.corners is not None and self.corners.n_frames != self.t_s.shape[0]:
            raise DatasetError(
                None, f"{self.name}: corner frames ({self.corners.n_frames}) != frames ({self.t_s.shape[0]})"
            )

    @property
    def n_frames(self) -> int:
        return int(self.t_s.shape[0])

    def frames(self, keep: np.ndarray) -> CameraStream:
        """The frames ``keep`` (indices, in the order given): stamps, images and corners."""
        keep = np.asarray(keep, dtype=np.int64)
        corners = self.corners.frames(keep) if self.corners is not None else None
        images = self.images.subset(keep) if self.images is not None else None
        return replace(self, t_s=self.t_s[keep], images=images, corners=corners)


@dataclass(frozen=True, eq=False)
class Recording:
    """IMU samples, cameras by name, the target (when known) and where it came from."""

    t0_ns: int
    imu: ImuSamples
    cameras: dict[str, CameraStream] = field(default_factory=dict)
    target: object | None = None
    source: str = ""

    def window(self, t_start_s: float, t_end_s: float) -> Recording:
        """The part of the recording between two times (IMU clock for the IMU, camera clock
        for the frames; corners kept with their frames)."""
        m = (self.imu.t_s >= t_start_s) & (self.imu.t_s <= t_end_s)
        imu = ImuSamples(self.imu.t_s[m], self.imu.gyro_rad_s[m], self.imu.accel_m_s2[m])
        cams = {}
        for name, c in self.cameras.items():
            cams[name] = replace(c.frames(np.flatnonzero((c.t_s >= t_start_s) & (c.t_s <= t_end_s))), name=name)
        return Recording(self.t0_ns, imu, cams, self.target, self.source)

    def cut(self, from_s: float | None, to_s: float | None) -> Recording:
        """The part between ``from_s`` and ``to_s`` seconds after the recording's first IMU
        sample (Kalibr's ``--bag-from-to``; None: its start or end), checked: ``--from`` /
        ``--to`` outside the recording or in the wrong order is an input error."""
        if from_s is None and to_s is None:
            return self
        end = float(self.imu.t_s[-1])
        a = 0.0 if from_s is None else float(from_s)
        b = end if to_s is None else float(to_s)
        for name, v in (("--from", a), ("--to", b)):
            if not (np.isfinite(v) and 0.0 <= v <= end):
                raise InputError(name, f"must be between 0 and the recording's {end:.1f} s, got {v:g}")
        if b - a < 1.0:
            raise InputError("--to", f"must be at least 1 s after --from ({a:g} s), got {b:g}")
        return self.window(a, b)

    def camera(self, name: str) -> CameraStream:
        """The stream ``name`` (:class:`InputError` naming the ``camera`` parameter if absent)."""
        if name not in self.cameras:
            where = f" in {self.source}" if self.source else " in the recording"
            raise InputError("camera", f"no camera {name!r}{where} (has {', '.join(self.cameras) or 'none'})")
        return self.cameras[name]

    def to_ns(self, t_s) -> np.ndarray:
        """Seconds since t0 -> int64 nanoseconds (rounded to the nearest ns)."""
        return self.t0_ns + np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)

    def from_ns(self, t_ns) -> np.ndarray:
        return seconds_since(t_ns, self.t0_ns)

    def with_camera(self, stream: CameraStream) -> Recording:
        """A copy with one camera stream replaced (e.g. by one with detected corners)."""
        return Recording(self.t0_ns, self.imu, {**self.cameras, stream.name: stream}, self.target, self.source)
