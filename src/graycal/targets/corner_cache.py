"""Corners for a camera stream: the user's own ``corners.csv``, our cache, or a fresh detection.

The cache never lives in the user's data. It is ``<key>.csv`` (docs/detection.md's format)
with ``<key>.json`` beside it in graycal's cache folder (``$GRAYCAL_CACHE_DIR``, else
``$XDG_CACHE_HOME/graycal/corners``, else ``~/.cache/graycal/corners``), or in ``cache_dir``
when the caller gives one (the CLI: ``<output>/corners/<camera>`` for bags and videos); the key
is ``sha1(images' names, sizes, mtimes | target | detector version)``. The rules:

- ``corners.csv`` in the camera's folder without our ``.json``: the user's own corners; used as
  they are, images ignored.
- a cache entry whose key matches (in the cache folder, or a ``corners.csv`` with a matching
  ``corners.graycal.json`` beside the images, as versions before 0.2 wrote them): used.
- otherwise (no corners, or the images / target changed): detect, then write the entry
  atomically. A cache folder we cannot write to only costs the cache (a warning, not an error).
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
from graycal.models.target import Target, target_to_kalibr_dict
from graycal.targets.detect import DETECTOR_VERSION, Progress, detect_stream

CACHE_CSV = "corners.csv"
CACHE_META = "corners.graycal.json"


def cache_key(stream: CameraStream, target: Target) -> str:
    payload = json.dumps(
        {"images": stream.images.fingerprint(), "target": target_to_kalibr_dict(target), "detector": DETECTOR_VERSION},
        sort_keys=True,
    )
    return hashlib.sha1(payload.encode()).hexdigest()


def corner_cache_folder() -> Path:
    """graycal's own folder for cached corners (module docstring)."""
    if os.environ.get("GRAYCAL_CACHE_DIR"):
        return Path(os.environ["GRAYCAL_CACHE_DIR"])
    base = Path(os.environ["XDG_CACHE_HOME"]) if os.environ.get("XDG_CACHE_HOME") else Path.home() / ".cache"
    return base / "graycal" / "corners"


def _matches(csv: Path, meta: Path, key: str) -> bool:
    if not (meta.exists() and csv.exists()):
        return False
    try:
        return json.loads(meta.read_text()).get("key") == key
    except (OSError, ValueError):
        return False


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
    beside = Path(stream.folder) if stream.folder else None  # read only: the user's folder
    legacy_meta = beside / CACHE_META if beside is not None else None
    if stream.corners is not None and (legacy_meta is None or not legacy_meta.exists()):
        return rec, "given", []
    if stream.images is None:
        raise DatasetError(stream.folder or rec.source, f"{camera} has neither corners nor images")
    if target is None:
        raise DatasetError(rec.source, "images need a target to detect: pass --target FILE (Kalibr target YAML)")
    key = cache_key(stream, target)
    t_ns = rec.to_ns(stream.t_s)
    folder = Path(cache_dir) if cache_dir is not None else corner_cache_folder()
    csv, meta = folder / f"{key}.csv", folder / f"{key}.json"
    entries = [(csv, meta)] + ([(beside / CACHE_CSV, legacy_meta)] if legacy_meta is not None else [])
    for entry_csv, entry_meta in entries:
        if _matches(entry_csv, entry_meta, key):
            return rec.with_camera(replace(stream, corners=read_corners_csv(entry_csv, t_ns))), "cached", []
    if hasattr(stream.images, "exists") and not stream.images.exists().any():
        raise DatasetError(stream.folder, "none of the images named in data.csv exist")
    corners = detect_stream(target, stream.images, jobs, progress)
    if int(corners.counts().sum()) == 0:
        raise InsufficientDataError(
            stream.folder or rec.source,
            f"the {target.kind} target was not found in any of {stream.n_frames} images of {camera}",
        )
    warnings = []
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp_csv, tmp_meta = folder / f".{key}.csv.tmp", folder / f".{key}.json.tmp"
        write_corners_csv(tmp_csv, t_ns, corners)
        tmp_meta.write_text(
            json.dumps(
                {"key": key, "detector": DETECTOR_VERSION, "frames": stream.n_frames, "source": str(stream.folder)}
            )
        )
        os.replace(tmp_csv, csv)
        os.replace(tmp_meta, meta)
    except OSError as e:
        warnings.append(
            f"could not cache the corners in {folder} ({e.strerror}); they will be detected again next time"
        )
    n_seen = int(np.count_nonzero(corners.counts()))
    if n_seen < 0.5 * stream.n_frames:
        warnings.append(f"the target was found in only {n_seen} of {stream.n_frames} images of {camera}")
    return rec.with_camera(replace(stream, corners=corners)), "detected", warnings
