"""What the detector found, drawn on the images: annotated frames (``--show-detections``) and
a contact sheet of them for the report, so that a user sees which corners were used.

Each detected corner is a small circle at its sub-pixel position (drawn at 4x the pixel grid
for sub-pixel placement), green; the frame's name and corner count are written in the corner
of the image. Frames are taken evenly spread over those with any corner. ``stream``: a
recording's camera stream (``data.recording.CameraStream``: ``images``, ``corners``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from graycal.errors import DatasetError

_SHIFT = 2  # cv2's fixed-point bits: positions drawn at 1/4 px


def frames_to_show(stream, n: int) -> np.ndarray:
    """Up to ``n`` frame indices evenly spread over the frames with corners (and images)."""
    if stream.images is None or stream.corners is None:
        return np.zeros(0, dtype=int)
    with_corners = np.flatnonzero(np.asarray(stream.corners.counts()) > 0)
    if with_corners.size <= n:
        return with_corners
    return with_corners[np.round(np.linspace(0, with_corners.size - 1, n)).astype(int)]


def annotated(stream, k: int) -> np.ndarray:
    """Frame ``k`` of ``stream`` as BGR with its detected corners drawn."""
    img = stream.images.read(k)
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    _, uv, _ = stream.corners.frame(k)
    radius = max(2, round(min(bgr.shape[:2]) / 160))
    for u, v in uv:
        centre = (int(round(u * (1 << _SHIFT))), int(round(v * (1 << _SHIFT))))
        cv2.circle(bgr, centre, radius << _SHIFT, (0, 200, 0), 1, cv2.LINE_AA, _SHIFT)
    label = f"{Path(stream.images.name(k)).name}: {len(uv)} corners"
    scale = max(0.4, min(bgr.shape[:2]) / 900)
    cv2.putText(bgr, label, (6, int(22 * scale / 0.6)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(
        bgr, label, (6, int(22 * scale / 0.6)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA
    )
    return bgr


def _annotated_or_none(stream, k: int) -> np.ndarray | None:
    """:func:`annotated`, or None where the frame's image cannot be read (a dataset that lists
    images it does not carry, its corners given)."""
    try:
        return annotated(stream, k)
    except DatasetError:
        return None


def write_annotated(folder: Path, stream, n: int) -> list[Path]:
    """Up to ``n`` annotated frames of ``stream`` as PNGs in ``folder`` (made); their paths
    (frames whose image is missing are left out)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for k in frames_to_show(stream, n):
        img = _annotated_or_none(stream, int(k))
        if img is None:
            continue
        path = folder / f"{Path(stream.images.name(k)).stem}.png"
        if not cv2.imwrite(str(path), img):
            raise OSError(f"could not write {path}")
        out.append(path)
    return out


def contact_sheet(stream, n: int = 12, columns: int = 4, width_px: int = 1200) -> bytes | None:
    """A PNG grid of ``n`` annotated frames, ``width_px`` wide; None without readable images."""
    picks = frames_to_show(stream, n)
    if picks.size == 0:
        return None
    tiles = [t for t in (_annotated_or_none(stream, int(k)) for k in picks) if t is not None]
    if not tiles:
        return None
    h, w = tiles[0].shape[:2]
    tw = width_px // columns
    th = max(1, round(h * tw / w))
    tiles = [cv2.resize(t, (tw, th), interpolation=cv2.INTER_AREA) for t in tiles]
    rows = -(-len(tiles) // columns)
    sheet = np.full((rows * th, columns * tw, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, columns)
        sheet[r * th : (r + 1) * th, c * tw : (c + 1) * tw] = t
    ok, png = cv2.imencode(".png", sheet)
    return png.tobytes() if ok else None
