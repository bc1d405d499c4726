"""Run independent evaluation tasks on a local process pool or an existing Dask cluster.

Tasks are plain picklable tuples handed to a module-level function; each result comes back as
``TaskOutcome`` in task order, failures included (a run that raises or diverges is recorded
with its message, never dropped). The same seeds give the same results either way: every
task seeds its own random generator from its arguments.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from graycal.errors import InputError
from graycal.targets.detect import default_jobs


@dataclass(frozen=True)
class TaskOutcome:
    task: tuple
    ok: bool
    value: object = None
    error: str = ""


def _guarded(fn: Callable, task: tuple) -> TaskOutcome:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        return TaskOutcome(task, True, fn(*task))
    except Exception as e:  # noqa: BLE001 - every failure is reported with the run
        last = traceback.extract_tb(e.__traceback__)[-1] if e.__traceback__ else None
        where = f" ({os.path.basename(last.filename)}:{last.lineno})" if last else ""
        return TaskOutcome(task, False, None, f"{type(e).__name__}: {e}{where}")


def run_tasks(
    fn: Callable,
    tasks: Sequence[tuple],
    jobs: int = 0,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[TaskOutcome]:
    """``[fn(*t) for t in tasks]`` in parallel, as outcomes in task order."""
    n = len(tasks)
    out: list = [None] * n
    if progress:
        progress(0, n)
    if scheduler:
        try:
            from distributed import Client
            from distributed import as_completed as dask_completed
        except ImportError:
            raise InputError("scheduler", "needs the [cluster] extra: pip install 'graycal[cluster]'") from None
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as e:
            raise InputError("scheduler", f"cannot reach the Dask scheduler {scheduler} ({e})") from None
        try:
            futures = [client.submit(_guarded, fn, t, pure=False) for t in tasks]
            index = {f.key: i for i, f in enumerate(futures)}
            for done, f in enumerate(dask_completed(futures), 1):
                out[index[f.key]] = f.result()
                if progress:
                    progress(done, n)
        finally:
            client.close()
        return out
    jobs = jobs if jobs > 0 else default_jobs()
    if jobs == 1:
        for i, t in enumerate(tasks):
            out[i] = _guarded(fn, t)
            if progress:
                progress(i + 1, n)
        return out
    ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, max(n, 1)), mp_context=ctx) as pool:
        futures = {pool.submit(_guarded, fn, t): i for i, t in enumerate(tasks)}
        for done, f in enumerate(as_completed(futures), 1):
            out[futures[f]] = f.result()
            if progress:
                progress(done, n)
    return out
