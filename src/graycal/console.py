"""The terminal side shared by the CLI, the demo and the evaluation commands: one rich console
on stderr and progress reporting (a rich bar per stage on a TTY, plain lines otherwise)."""

from __future__ import annotations

import time

from rich.console import Console

console = Console(stderr=True)


class progress_factory:
    """Context manager giving ``label -> progress callback``: one rich bar per stage on a TTY;
    otherwise (logs, nohup, CI) plain lines on stdout, at most one per minute per stage plus
    the last, so a long unattended run shows how far it is."""

    def __enter__(self):
        if not console.is_terminal:
            return log_progress
        from rich.progress import BarColumn, Progress, TimeRemainingColumn

        self.bar = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            "{task.completed}/{task.total}",
            TimeRemainingColumn(),
            console=console,
        )
        self.bar.start()

        def factory(label: str):
            task = self.bar.add_task(label, total=None)
            return lambda done, total: self.bar.update(task, completed=done, total=total)

        return factory

    def __exit__(self, *exc):
        if hasattr(self, "bar"):
            self.bar.stop()
        return False


def log_progress(label: str, every_s: float = 60.0):
    """Progress callback writing ``label: done/total, elapsed, eta`` lines to stdout (stderr
    stays for the one-line error); nothing at 0, then at most one line per ``every_s``, and
    the last."""
    t0 = time.monotonic()
    last = [t0]

    def report(done: int, total: int | None) -> None:
        now = time.monotonic()
        final = total is not None and done >= total
        if done <= 0 or (not final and now - last[0] < every_s):
            return
        last[0] = now
        el = now - t0
        eta = f", about {el / done * (total - done):.0f} s left" if total and 0 < done < total else ""
        print(f"{label}: {done}/{total if total is not None else '?'} after {el:.0f} s{eta}", flush=True)

    return report


def with_progress(work, label: str):
    """Run ``work(progress)`` with one rich progress bar on a TTY (log lines otherwise)."""
    with progress_factory() as progress:
        return work(progress(label))
