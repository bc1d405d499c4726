"""Row 6 of the speed table: the reference Monte Carlo, as ``graycal evaluate montecarlo
--random-extrinsics --scenario reference`` runs it (each run calibrated from the data alone).

    python benchmarks/bench_montecarlo.py [--runs 100] [--jobs 0]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _common import Timer, peak_rss_mb

from graycal.evaluate.commands import family_montecarlo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--jobs", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="keep summary.md and the per-run table here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d, Timer() as t:
        summary, outcomes = family_montecarlo(args.out or Path(d) / "mc", args.runs, "reference", 0, args.jobs, None)
    s = summary[0] if summary else {}
    wrong = [o.value["seed"] for o in outcomes if o.ok and o.value["verdict"] == "silently wrong"]
    if wrong:
        print(f"silently wrong: seeds {wrong}")
    print(f"{args.runs}-run reference Monte Carlo: {t.s:.0f} s wall (goal for 100 runs <= 600 s); "
          f"{s.get('right', '?')} right, {s.get('flagged', '?')} flagged, {s.get('silently wrong', '?')} silently wrong; "
          f"peak memory {peak_rss_mb():.0f} MB (this process)")  # fmt: skip


if __name__ == "__main__":
    main()
