"""Corners for a camera stream: the user's own ``corners.csv``, our cache, or a fresh detection.

The cache is ``corners.csv`` (docs/detection.md's format) written next to the images
(``mav0/camN/corners.csv``) with a small ``corners.graycal.json`` beside it that holds the key
``sha1(images' names, sizes, mtimes | target | detector version)``. The rules:

- ``corners.csv`` without our ``.json``: the user's own corners; used as they are, never
  overwritten, images ignored.
- ``corners.csv`` with a ``.json`` whose key matches: the cache; used.
- otherwise (no corners, or the images / target changed): detect, then write both files
  atomically. A folder we cannot write to only costs the cache (a warning, not an error).

Sources that are not image folders (bags, videos) cache in the folder passed as ``cache_dir``
(the CLI uses ``<output>/corners/<camera>``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from graycal.data.asl_folder import read_corners_csv, write_corners_csv
from graycal.data.recording import CameraStream, Recording
from graycal.errors import DatasetError, InsufficientDataError
from graycal.targets.detect import DETECTOR_VERSION, Progress, detect_stream
from graycal.targets.target import Target, target_to_kalibr_dict

CACHE_CSV = "corners.csv"
CACHE_META = "corners.graycal.json"


def cache_key(stream: CameraStream, target: Target) -> str:
    payload = json.dumps(
        {"images": stream.images.fingerprint(), "target": target_to_kalibr_dict(target), "detector": DETECTOR_VERSION},
        sort_keys=True,
    )
    return hashlib.sha1(payload.encode()).hexdigest()


def ensure_corners(
    rec: Recording,
    camera: str,
    target: Target | None,
    jobs: int = 0,
    progress: Progress | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[Recording, str, list[str]]:
    """``rec`` with corners for ``camera``; also how they were obtained (``given``, ``cached``,
    ``detected``) and warnings for the user."""
    if camera not in rec.cameras:
        raise DatasetError(rec.source, f"no camera {camera!r} (has {', '.join(rec.cameras) or 'none'})")
    stream = rec.cameras[camera]
    folder = Path(cache_dir) if cache_dir is not None else (Path(stream.folder) if stream.folder else None)
    meta = folder / CACHE_META if folder is not None else None
    if stream.corners is not None and (meta is None or not meta.exists()):
        return rec, "given", []
    if stream.images is None:
        raise DatasetError(stream.folder or rec.source, f"{camera} has neither corners nor images")
    if target is None:
        raise DatasetError(rec.source, "images need a target to detect: pass --target FILE (Kalibr target YAML)")
    key = cache_key(stream, target)
    t_ns = rec.to_ns(stream.t_s)
    if meta is not None and meta.exists() and (folder / CACHE_CSV).exists():
        try:
            ok = json.loads(meta.read_text()).get("key") == key
        except (OSError, ValueError):
            ok = False
        if ok:
            return rec.with_camera(replace(stream, corners=read_corners_csv(folder / CACHE_CSV, t_ns))), "cached", []
    if hasattr(stream.images, "exists") and not stream.images.exists().any():
        raise DatasetError(stream.folder, "none of the images named in data.csv exist")
    corners = detect_stream(target, stream.images, jobs, progress)
    if int(corners.counts().sum()) == 0:
        raise InsufficientDataError(
            stream.folder or rec.source,
            f"the {target.kind} target was not found in any of {stream.n_frames} images of {camera}",
        )
    warnings = []
    if folder is not None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            tmp_csv, tmp_meta = folder / f".{CACHE_CSV}.tmp", folder / f".{CACHE_META}.tmp"
            write_corners_csv(tmp_csv, t_ns, corners)
            tmp_meta.write_text(json.dumps({"key": key, "detector": DETECTOR_VERSION, "frames": stream.n_frames}))
            os.replace(tmp_csv, folder / CACHE_CSV)
            os.replace(tmp_meta, meta)
        except OSError as e:
            warnings.append(
                f"could not cache the corners in {folder} ({e.strerror}); they will be detected again next time"
            )
    n_seen = int(np.count_nonzero(corners.counts()))
    if n_seen < 0.5 * stream.n_frames:
        warnings.append(f"the target was found in only {n_seen} of {stream.n_frames} images of {camera}")
    return rec.with_camera(replace(stream, corners=corners)), "detected", warnings
