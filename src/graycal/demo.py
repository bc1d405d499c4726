"""``graycal demo``: simulate the reference scenario and show what graycal does with it."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console


def run_demo(out: Path, seed: int, console: Console) -> None:
    from graycal.data.asl_folder import write_asl_folder
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate

    rec, truth = simulate(REFERENCE, seed=seed)
    dataset = out / "dataset"
    write_asl_folder(rec, dataset, truth, overwrite=True)
    console.print(f"simulated the reference scenario into {dataset}")
    console.print("the estimator is not built yet: this demo stops after simulation")
