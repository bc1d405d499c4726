"""Where a camera's images come from: files, a ROS bag, a video, or memory.

Every source reads frame ``k`` as an 8-bit grey image (colour converted, 16-bit scaled down),
names it for error messages, and has a ``fingerprint`` that changes when the images change (the
corner cache's key). Sources that can be read from worker processes by index (files) say so
with ``workers_can_read``; the others are decoded in order by the caller and the arrays sent.
"""

from __future__ import annotations

import hashlib
import os
from abc import ABC, abstractmethod
from pathlib import Path

import cv2
import numpy as np

from graycal.errors import DatasetError


def to_gray8(img: np.ndarray, source: str) -> np.ndarray:
    """Any decoded image -> 2-D uint8 (BGR/BGRA to grey; 16-bit scaled by 1/256)."""
    if img is None:
        raise DatasetError(source, "cannot decode the image")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise DatasetError(source, f"unsupported pixel type {img.dtype}")
    return np.ascontiguousarray(img)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"  # the IEND chunk's type and CRC, the last 8 bytes of every PNG


def truncated(data: np.ndarray) -> str | None:
    """Why the bytes of a PNG or JPEG file are cut short (no end chunk / end-of-image marker in
    its last 4 kB), or None. Checked before decoding: libpng and libjpeg print their own
    complaint to the process's stderr, a second line before ours."""
    head, tail = data[:8].tobytes(), data[-4096:].tobytes()
    if head == _PNG_SIGNATURE and not tail.endswith(_PNG_END):
        return "the PNG file is truncated (no IEND chunk at its end)"
    if head[:2] == b"\xff\xd8" and b"\xff\xd9" not in tail:
        return "the JPEG file is truncated (no end-of-image marker)"
    return None


class ImageSource(ABC):
    workers_can_read = False

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def read(self, k: int) -> np.ndarray: ...

    @abstractmethod
    def name(self, k: int) -> str: ...

    @abstractmethod
    def fingerprint(self) -> str: ...

    def subset(self, keep: np.ndarray) -> ImageSource:
        return _Subset(self, np.asarray(keep, dtype=np.int64))

    def first_resolution(self, tries: int = 10) -> tuple[int, int] | None:
        """``(width, height)`` of the first image that decodes among the first ``tries`` (None if
        none does): the resolution when no sensor.yaml or message field gives it."""
        from graycal.errors import DatasetError

        for k in range(min(tries, len(self))):
            try:
                img = self.read(k)
            except (DatasetError, OSError, ValueError):
                continue
            if img is not None and img.ndim >= 2 and img.shape[0] > 0 and img.shape[1] > 0:
                return int(img.shape[1]), int(img.shape[0])
        return None


class _Subset(ImageSource):
    def __init__(self, base: ImageSource, keep: np.ndarray):
        self.base, self.keep = base, keep
        self.workers_can_read = base.workers_can_read

    def __len__(self) -> int:
        return int(self.keep.size)

    def read(self, k: int) -> np.ndarray:
        return self.base.read(int(self.keep[k]))

    def name(self, k: int) -> str:
        return self.base.name(int(self.keep[k]))

    def fingerprint(self) -> str:
        return hashlib.sha1((self.base.fingerprint() + self.keep.tobytes().hex()).encode()).hexdigest()


class ImageFiles(ImageSource):
    """Image files on disk (any format OpenCV reads); readable from worker processes."""

    workers_can_read = True

    def __init__(self, paths: list[str] | tuple[str, ...]):
        self.paths = tuple(str(p) for p in paths)

    def __len__(self) -> int:
        return len(self.paths)

    def read(self, k: int) -> np.ndarray:
        p = self.paths[k]
        if not os.path.exists(p):
            raise DatasetError(p, "image file not found")
        data = np.fromfile(p, dtype=np.uint8)
        problem = truncated(data)
        if problem:
            raise DatasetError(p, problem)
        return to_gray8(cv2.imdecode(data, cv2.IMREAD_UNCHANGED), p)

    def name(self, k: int) -> str:
        return self.paths[k]

    def exists(self) -> np.ndarray:
        return np.array([os.path.exists(p) for p in self.paths], bool)

    def fingerprint(self) -> str:
        """Names, sizes and modification times of the files (missing files count too)."""
        h = hashlib.sha1()
        for p in self.paths:
            try:
                st = os.stat(p)
                h.update(f"{Path(p).name}:{st.st_size}:{st.st_mtime_ns};".encode())
            except FileNotFoundError:
                h.update(f"{Path(p).name}:missing;".encode())
        return h.hexdigest()


class ArrayImages(ImageSource):
    """Images held in memory (the simulator's renders, decoded bag or video frames)."""

    def __init__(self, images: list[np.ndarray], names: list[str] | None = None):
        self.images = list(images)
        self.names = list(names) if names is not None else [f"frame {k}" for k in range(len(self.images))]

    def __len__(self) -> int:
        return len(self.images)

    def read(self, k: int) -> np.ndarray:
        return self.images[k]

    def name(self, k: int) -> str:
        return self.names[k]

    def fingerprint(self) -> str:
        h = hashlib.sha1()
        for img in self.images:
            h.update(hashlib.sha1(np.ascontiguousarray(img).tobytes()).digest())
        return h.hexdigest()
