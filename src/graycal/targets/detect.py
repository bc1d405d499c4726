"""Target corners in every image of a camera: the detector per target kind, run over frames in
parallel processes, collected into :class:`~graycal.data.recording.CornerObservations`.

Frames in which the target is not found are kept as empty frames, never errors. Work is split
into chunks of frames; image files are read by the workers themselves, other sources (bags,
videos) are decoded here in order and the arrays sent. Each worker runs OpenCV on one thread,
so ``jobs`` processes use ``jobs`` cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

from graycal.data.images import ImageSource
from graycal.data.recording import CornerObservations
from graycal.models.target import AprilGrid, Charuco, Checkerboard, Target
from graycal.targets.aprilgrid import detect_aprilgrid
from graycal.targets.charuco import detect_charuco
from graycal.targets.checkerboard import detect_checkerboard

DETECTOR_VERSION = "graycal-detect/3"
Progress = Callable[[int, int], None]


def detect_corners(target: Target, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner ids and pixels of ``target`` in one 8-bit grey image (possibly none)."""
    if isinstance(target, AprilGrid):
        return detect_aprilgrid(target, gray)
    if isinstance(target, Checkerboard):
        return detect_checkerboard(target, gray)
    if isinstance(target, Charuco):
        return detect_charuco(target, gray)
    raise TypeError(f"no detector for {type(target).__name__}")


def _init_worker() -> None:
    cv2.setNumThreads(1)


def _detect_indices(target: Target, source: ImageSource, idx: list[int]):
    return [detect_corners(target, source.read(k)) for k in idx]


def _detect_arrays(target: Target, images: list[np.ndarray]):
    return [detect_corners(target, im) for im in images]


def default_jobs() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def probe_target(target: Target, source: ImageSource, n_probe: int = 12, min_frames: int = 60) -> dict[int, tuple]:
    """Before a long detection: look for the target in up to ``n_probe`` frames spread over the
    recording, stopping at the first that has it; if none does, the target file most likely
    does not describe the board in the images - an input error now rather than minutes of
    detection first. Returns the probed frames' detections (``frame -> (ids, pixels)``) so the
    full pass does not repeat them."""
    from graycal.errors import InsufficientDataError

    n = len(source)
    probed: dict[int, tuple] = {}
    if n < min_frames:
        return probed
    for k in np.unique(np.linspace(0, n - 1, n_probe).round().astype(int)):
        probed[int(k)] = detect_corners(target, source.read(int(k)))
        if probed[int(k)][0].size:
            return probed
    raise InsufficientDataError(
        source.name(0),
        f"the target ({describe_target(target)}) is in none of {n_probe} frames spread over the "
        "recording: check that --target / target.yaml describes the board in the images",
    )


def describe_target(target: Target) -> str:
    if isinstance(target, AprilGrid):
        return f"aprilgrid {target.tag_rows}x{target.tag_cols} tags"
    if isinstance(target, Checkerboard):
        return f"checkerboard {target.rows}x{target.cols} inner corners"
    return f"charuco {target.squares_x}x{target.squares_y} squares"


def detect_stream(
    target: Target, source: ImageSource, jobs: int = 0, progress: Progress | None = None, chunk: int = 16
) -> CornerObservations:
    """Detect ``target`` in every image of ``source`` (``jobs`` processes, 0 = all cores)."""
    n = len(source)
    jobs = default_jobs() if jobs <= 0 else jobs
    results: list = [None] * n
    for k, r in probe_target(target, source).items():
        results[k] = r
    todo = [k for k in range(n) if results[k] is None]
    chunks = [todo[a : a + chunk] for a in range(0, len(todo), chunk)]
    done = n - len(todo)
    if progress:
        progress(0, n)
    if jobs == 1 or n <= chunk:
        for idx in chunks:
            for k, r in zip(idx, _detect_indices(target, source, idx)):
                results[k] = r
            done += len(idx)
            if progress:
                progress(done, n)
    else:
        # not fork: OpenCV's and numba's threads in the parent can deadlock a forked child
        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        with ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker, mp_context=ctx) as pool:
            pending: deque = deque()

            def collect() -> None:
                nonlocal done
                idx, fut = pending.popleft()
                for k, r in zip(idx, fut.result()):
                    results[k] = r
                done += len(idx)
                if progress:
                    progress(done, n)

            for idx in chunks:
                if source.workers_can_read:
                    pending.append((idx, pool.submit(_detect_indices, target, source, idx)))
                else:  # decoded here, in order; at most two chunks per worker in flight
                    pending.append((idx, pool.submit(_detect_arrays, target, [source.read(k) for k in idx])))
                    if len(pending) > 2 * jobs:
                        collect()
            while pending:
                collect()
    ids_all, pts_all = target.points_W()
    lookup = {int(i): p for i, p in zip(ids_all, pts_all)}
    frame, cid, uv, pw = [], [], [], []
    for k, (ids, pix) in enumerate(results):
        frame.append(np.full(ids.size, k))
        cid.append(ids)
        uv.append(pix)
        pw.append(np.array([lookup[int(i)] for i in ids]).reshape(-1, 3))
    return CornerObservations.from_frame_index(
        n, np.concatenate(frame), np.concatenate(cid), np.concatenate(uv), np.concatenate(pw)
    )
