"""The typer applications and the output-folder guard every writing command uses."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Camera-IMU calibration by graybox system identification (UKF + noise identification).",
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
evaluate_app = typer.Typer(
    help="The reference experiments: Monte Carlo, noise study, loop closing (Markdown + CSV tables, PNG plots in --out).",
    no_args_is_help=True,
)
app.add_typer(evaluate_app, name="evaluate")


class removed_on_failure:
    """Context manager: if the body fails, whatever it created in ``out`` goes (the corner cache
    of a bag or video, a half-made folder); what was there before stays."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.before = set(self.out.iterdir()) if self.out.is_dir() else None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            return False
        import shutil

        if self.before is None:
            shutil.rmtree(self.out, ignore_errors=True)
        elif self.out.is_dir():
            for p in set(self.out.iterdir()) - self.before:
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        return False
