"""Per-camera work of a rig side by side: the first camera in this process, the others in
forked worker processes at the same time.

The filter runs of a rig's cameras (first run, the refinement's tight-prior re-run, the check
at the refinement's weights) are independent of each other and each holds one core (the filter
keeps BLAS at one thread). Threads do not help: the filter's time loop is Python and holds the
GIL. Processes do; with ``fork`` the workers start from this process's memory (the compiled
kernels included), and only the arguments and the results cross, pickled (EuRoC: 18 MB in,
6 MB out per camera, some 50 ms). The results are the serial ones: the same code on the same
inputs, BLAS held to one thread either way.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor


def _workers(jobs: int, n_items: int) -> int:
    """Worker processes beside this one: ``jobs`` (0 = all cores) minus this process, at most
    one per camera after the first; 0 without ``fork`` (the recording would be pickled to
    freshly started interpreters, which costs more than it saves)."""
    if "fork" not in mp.get_all_start_methods():
        return 0
    cores = jobs if jobs > 0 else (os.cpu_count() or 1)
    return max(0, min(cores - 1, n_items - 1))


class CameraPool:
    """``map`` over per-camera tasks with the first in this process (a context manager).

    ``jobs = 1`` (or one camera) runs them one after the other here. Tasks are module-level
    functions with picklable arguments; an exception in a worker is raised here, as it would
    be serially (the package's errors pickle with their fields)."""

    def __init__(self, jobs: int, n_cameras: int):
        n = _workers(jobs, n_cameras)
        self._pool = ProcessPoolExecutor(n, mp_context=mp.get_context("fork")) if n else None

    @property
    def parallel(self) -> bool:
        return self._pool is not None

    def __enter__(self) -> CameraPool:
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def map(self, fn: Callable, tasks: Sequence[tuple]) -> list:
        """``[fn(*t) for t in tasks]``: tasks 1.. go to the workers, task 0 runs here; a task
        no worker has started by then runs here too."""
        if self._pool is None or len(tasks) < 2:
            return serial_map(fn, tasks)
        futures: list[Future] = [self._pool.submit(fn, *t) for t in tasks[1:]]
        out = [fn(*tasks[0])]
        for f, t in zip(futures, tasks[1:]):
            out.append(fn(*t) if f.cancel() else f.result())
        return out


def serial_map(fn: Callable, tasks: Sequence[tuple]) -> list:
    """``CameraPool.map`` without workers."""
    return [fn(*t) for t in tasks]
