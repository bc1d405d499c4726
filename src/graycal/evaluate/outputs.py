"""Tables (Markdown + CSV) and plots (PNG) of an evaluation, written atomically into ``--out``."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from graycal.data.csv_table import atomic_output_dir


def _cell(v) -> str:
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else f"{v:.6g}"
    return str(v)


def markdown_table(rows: list[dict]) -> str:
    if not rows:
        return "(no rows)\n"
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_cell(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows({k: _cell(v) for k, v in r.items()} for r in rows)
    return buf.getvalue()


def failures_table(outcomes) -> list[dict]:
    return [{"task": repr(o.task[1:]), "error": o.error} for o in outcomes if not o.ok]


def write_evaluation(
    out: Path,
    title: str,
    header: str,
    tables: dict[str, list[dict]],
    outcomes,
    plots: dict[str, bytes] | None = None,
    overwrite: bool = True,
) -> Path:
    """``out/summary.md`` with every table, one CSV per table, the PNGs, and failed runs listed."""
    failed = failures_table(outcomes)
    with atomic_output_dir(out, overwrite) as tmp:
        md = [
            f"# {title}\n",
            header + "\n",
            f"Runs: {len(outcomes)} ({len(outcomes) - len(failed)} succeeded, {len(failed)} failed).\n",
        ]
        for name, rows in tables.items():
            md += [f"## {name}\n", markdown_table(rows)]
            (tmp / f"{name.replace(' ', '_')}.csv").write_text(csv_text(rows))
        if failed:
            md += ["## failed runs\n", markdown_table(failed)]
        (tmp / "failed_runs.csv").write_text(csv_text(failed) or "task,error\n")
        for name, png in (plots or {}).items():
            if png:
                (tmp / name).write_bytes(png)
                md.append(f"![{name}]({name})\n")
        (tmp / "summary.md").write_text("\n".join(md))
    return out


def histogram_png(values: dict[str, np.ndarray], xlabel: str) -> bytes:
    from graycal.report.plots import figure_png, new_figure

    plt, fig, ax = new_figure(size=(7, 3))
    for label, v in values.items():
        ax[0, 0].hist(np.asarray(v, float), bins=30, histtype="step", label=label)
    ax[0, 0].set_xlabel(xlabel)
    ax[0, 0].legend(fontsize=8)
    return figure_png(plt, fig)
