"""Does a refactor change any number? Snapshot a set of runs with one checkout, again with the
other, and compare (docs/results/redesign-step-equality.md).

    PYTHONPATH=<checkout>/src python refactor_equality.py snapshot OUT [CASE ...]
    python refactor_equality.py compare BEFORE AFTER

A snapshot holds, per case, ``calibration.json`` of the merged result and of each camera's run,
the console summary and the report's text (figures and the generation time left out), and
``families.json``: one run of each scenario family per seed (``evaluate.studies.family_run``,
its runtime left out). ``compare`` lists what differs: floats beyond 1e-9 relative (clock keys
left out, as the golden-file test does), other values, the diagnostics' key order, and the
text lines that differ once durations are masked.

Cases: ``sim`` (a short-family recording, the default pipeline), ``simid`` (with the
filter-likelihood identification first), ``simnoref`` (no refinement), ``rig`` (EuRoC's two
cameras in one refinement), ``sep`` (EuRoC's cameras one by one), ``families``.
"""

from __future__ import annotations

import difflib
import io
import json
import math
import re
import sys
from pathlib import Path

CASES = ("sim", "simid", "simnoref", "rig", "sep", "families")
EUROC = Path(__file__).resolve().parents[4] / "shared" / "data" / "euroc-imu-april"
FAMILY_SEEDS = (1, 2)
_DURATION = re.compile(r"\d+(\.\d+)? s\b|generated [0-9-]+ [0-9:]+ UTC")
_FIGURE = re.compile(r"data:image/png;base64,[A-Za-z0-9+/=]+")


def _run_case(out: Path, rec, cameras: list[str], options, model=None, joint: bool = True) -> None:
    from rich.console import Console

    from graycal.data.calibration_json import write_calibration
    from graycal.models.params import RandomWalkPrior
    from graycal.report.summary import print_rig, print_self_check, print_summary
    from graycal.workflow import run_calibrate, write_outputs

    cal, runs, _, rec = run_calibrate(rec, cameras, options, None, model, lambda label: None, None, joint)
    write_outputs(out, cal, runs, rec, None, RandomWalkPrior())
    report = out / "report.html"
    (out / "report.txt").write_text(_FIGURE.sub("FIGURE", report.read_text()))
    report.unlink()
    console = Console(record=True, width=250, file=io.StringIO())
    print_self_check(console, cal)
    for r in runs:
        print_summary(console, r.calibration, camera=r.camera)
        write_calibration(out / f"run-{r.camera}.json", r.calibration)
    print_rig(console, cal)
    (out / "summary.txt").write_text(console.export_text())


def snapshot(out: Path, cases: list[str]) -> None:
    from graycal.estimate.options import CalibrateOptions, NoiseMode, NoiseOptions

    out.mkdir(parents=True, exist_ok=True)
    if {"sim", "simid", "simnoref"} & set(cases):
        from graycal.sim.families import draw_scenario
        from graycal.sim.simulate import simulate

        rec, _ = simulate(draw_scenario("short", 4), seed=4)
        sim = {
            "sim": CalibrateOptions(jobs=1),
            "simid": CalibrateOptions(noise=NoiseOptions(mode=NoiseMode.IDENTIFY_FILTER), jobs=2),
            "simnoref": CalibrateOptions(refine=None, jobs=1),
        }
        for case in [c for c in cases if c in sim]:
            _run_case(out / case, rec, ["cam0"], sim[case])
    if {"rig", "sep"} & set(cases):
        from graycal.data.corner_files import read_corner_folder

        rec = read_corner_folder(EUROC)
        options = CalibrateOptions(fixed=("line_delay_s",), jobs=2)
        for case in [c for c in cases if c in ("rig", "sep")]:
            _run_case(out / case, rec, ["cam0", "cam1"], options, "pinhole-radtan", joint=case == "rig")
    if "families" in cases:
        from graycal.evaluate.studies import family_run
        from graycal.sim.families import FAMILIES

        found = {}
        for family in FAMILIES:
            for seed in FAMILY_SEEDS:
                r = family_run(family, seed)
                r.pop("runtime_s", None)
                found[f"{family}-{seed}"] = r
        (out / "families.json").write_text(json.dumps(found, indent=1, default=str))


def _value_differences(a, b, path: str, out: list[str]) -> float:
    """Appends where ``a`` and ``b`` differ; returns the largest relative float difference."""
    worst = 0.0
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            out.append(f"{path}: keys {sorted(set(a) ^ set(b))}")
        for k in set(a) & set(b):
            worst = max(worst, _value_differences(a[k], b[k], f"{path}.{k}", out))
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            worst = max(worst, _value_differences(x, y, f"{path}[{i}]", out))
    elif isinstance(a, float) and isinstance(b, float):
        if not (math.isnan(a) and math.isnan(b)):
            worst = abs(a - b) / max(abs(a), abs(b), 1e-300)
            if worst > 1e-9:
                out.append(f"{path}: {a!r} against {b!r}")
    elif a != b:
        out.append(f"{path}: {a!r} against {b!r}")
    return worst


def compare(before: Path, after: Path) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
    from tests.golden import differences

    found = 0
    for old in sorted(before.rglob("*.json")):
        new = after / old.relative_to(before)
        if old.name == "families.json":
            out: list[str] = []
            worst = _value_differences(json.loads(old.read_text()), json.loads(new.read_text()), "", out)
            print(f"{old.relative_to(before)}: {len(out)} differences, largest relative {worst:.1e}")
        else:
            out = differences(new, old, 1e-9)
            keys = [list(json.loads(p.read_text())["diagnostics"]) for p in (old, new)]
            if keys[0] != keys[1]:
                out.append("the diagnostics' key order differs")
            print(f"{old.relative_to(before)}: {len(out)} differences")
        found += len(out)
        for line in out[:10]:
            print("   ", line)
    for old in sorted(before.rglob("*.txt")):
        new = after / old.relative_to(before)
        a, b = (_DURATION.sub("T", p.read_text()).splitlines() for p in (old, new))
        lines = [x for x in difflib.unified_diff(a, b, lineterm="", n=0) if not x.startswith(("---", "+++", "@@"))]
        print(f"{old.relative_to(before)}: {len(lines)} lines differ")
        found += len(lines)
        for line in lines[:10]:
            print("   ", line[:200])
    return found


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "snapshot":
        snapshot(Path(sys.argv[2]), sys.argv[3:] or list(CASES))
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(1 if compare(Path(sys.argv[2]), Path(sys.argv[3])) else 0)
    else:
        sys.exit(__doc__)
