"""``graycal evaluate ...``: run a study through the executors and write its tables."""

from __future__ import annotations

import dataclasses as dc
import time
from pathlib import Path

import numpy as np

from graycal.evaluate import studies
from graycal.evaluate.executors import run_tasks
from graycal.evaluate.outputs import histogram_png, write_evaluation


def _scenario(spec: str, duration_s: float | None):
    from graycal.sim.scenario import load_scenario

    sc = load_scenario(spec)
    return dc.replace(sc, duration_s=duration_s) if duration_s else sc


def montecarlo(
    out: Path,
    runs: int,
    scenario: str,
    seed: int,
    duration_s: float | None,
    identify: bool,
    jobs: int,
    scheduler: str | None,
    progress=None,
    from_data: bool = False,
) -> tuple[list[dict], list]:
    sc = _scenario(scenario, duration_s)
    t0 = time.perf_counter()
    outcomes = run_tasks(
        studies.montecarlo_run, [(sc, seed + i, identify, from_data) for i in range(runs)], jobs, scheduler, progress
    )
    ok = [o.value for o in outcomes if o.ok]
    rows = studies.summarize_montecarlo(ok) if ok else []
    z2 = [r["mean_z2"] for r in rows if np.isfinite(r["mean_z2"])]
    start = (
        "random R_C_I and time delay in [-300, 300] ms per run, initialised from the data alone"
        if from_data
        else "start perturbed from the truth"
    )
    header = (
        f"Scenario '{sc.name}' ({sc.duration_s:g} s), seeds {seed}..{seed + runs - 1}, {start}, noise {'identified from a start 3x off' if identify else 'true, given'}; "
        f"wall time {time.perf_counter() - t0:.0f} s. Average NEES per dimension (marginal sigmas): {np.mean(z2) if z2 else float('nan'):.2f}."
    )
    plots = (
        {
            "z_scores.png": histogram_png(
                {
                    "err/sigma": np.concatenate(
                        [
                            [
                                (v["errors"][n][1] - v["errors"][n][0]) / v["errors"][n][2]
                                for n in v["errors"]
                                if v["errors"][n][2] > 0
                            ]
                            for v in ok
                        ]
                    )
                },
                "error / reported sigma",
            )
        }
        if ok
        else {}
    )
    tables = {"parameters": rows}
    if from_data and ok:
        tables = {
            "initialisation": studies.summarize_initialisation(ok),
            **tables,
            "runs": [
                {
                    "seed": o.task[1],
                    **o.value["initial"],
                    **{f"{n} err/sigma": (e[1] - e[0]) / e[2] for n, e in o.value["errors"].items() if e[2] > 0},
                }
                for o in outcomes
                if o.ok
            ],
        }
    write_evaluation(out, "Monte Carlo", header, tables, outcomes, plots)
    return rows, outcomes


def family_montecarlo(
    out: Path, runs: int, family: str, seed: int, jobs: int, scheduler: str | None, progress=None
) -> tuple[list[dict], list]:
    """A scenario family (``graycal.sim.families``), one random recording per seed, calibrated from
    the data alone with the default pipeline: per run the verdict (right / flagged by the
    self-check / silently wrong) and the key errors; the parameter table when all runs share
    one parameter set (the reference family)."""
    t0 = time.perf_counter()
    outcomes = run_tasks(studies.family_run, [(family, seed + i) for i in range(runs)], jobs, scheduler, progress)
    ok = [o.value for o in outcomes if o.ok]
    summary = studies.summarize_family(ok, crashed=len(outcomes) - len(ok))
    per_run = [
        {
            k: v[k]
            for k in (
                "seed",
                "scenario",
                "verdict",
                "worst",
                "worst_z",
                "initial_rotation_error_deg",
                "initial_timeshift_error_ms",
                "rotation_error_deg",
                "timeshift_error_ms",
                "accel_density_ratio",
                "gyro_density_ratio",
                "runtime_s",
            )
        }
        | {"self-check reasons": "; ".join(v["reasons"]) or "-"}
        for v in ok
    ]
    tables = {"verdicts": summary, "runs": per_run}
    with_errors = [v for v in ok if "errors" in v]
    if with_errors and all(set(v["errors"]) == set(with_errors[0]["errors"]) for v in with_errors):
        tables["parameters"] = studies.summarize_montecarlo(with_errors)
    header = (
        f"Scenario family '{family}', seeds {seed}..{seed + runs - 1}, each calibrated from the data alone with the default pipeline "
        f"(noise from the refinement's variance components); right = every parameter within 3.5 sigma, rotation < 1 deg, delay < 5 ms; "
        f"wall time {time.perf_counter() - t0:.0f} s."
    )
    write_evaluation(out, "Monte Carlo over a scenario family", header, tables, outcomes)
    return summary, outcomes


def noise_study(
    out: Path,
    runs: int,
    scenario: str,
    seed: int,
    duration_s: float | None,
    jobs: int,
    scheduler: str | None,
    progress=None,
) -> tuple[list[dict], list]:
    sc = _scenario(scenario, duration_s)
    t0 = time.perf_counter()
    outcomes = run_tasks(studies.noise_study_run, [(sc, seed + i) for i in range(runs)], jobs, scheduler, progress)
    ok = [o.value for o in outcomes if o.ok]
    rows = studies.summarize_noise_study(ok) if ok else []
    per_run = [
        {
            "seed": o.task[1],
            "accel_noise_density": o.value["accel_noise_density"],
            "gyro_noise_density_deg": o.value["gyro_noise_density_deg"],
            **{
                f"{s} {k}": o.value[s][k]
                for s in ("identified", "fixed 0.2/0.2", "fixed 0.001/0.001")
                for k in o.value[s]
            },
        }
        for o in outcomes
        if o.ok
    ]
    header = f"Scenario '{sc.name}' ({sc.duration_s:g} s), densities uniform in [0.001, 0.2] (accel m/s^2/sqrt(Hz), gyro deg/s/sqrt(Hz)); wall time {time.perf_counter() - t0:.0f} s."
    write_evaluation(out, "Noise study", header, {"errors by setting": rows, "runs": per_run}, outcomes)
    return rows, outcomes


def loop_closing(
    out: Path,
    runs: int,
    scenario: str,
    seed: int,
    duration_s: float | None,
    jobs: int,
    scheduler: str | None,
    progress=None,
    dataset: Path | None = None,
    T_C0_C1: np.ndarray | None = None,
    real_options: tuple = (),
) -> tuple[dict, list]:
    """Simulated stereo sequences, or with ``dataset`` a real two-camera recording split into
    ``runs`` parts (``T_C0_C1`` given, ``real_options`` = camera model, fixed blocks, motion
    density, accel and gyro densities)."""
    t0 = time.perf_counter()
    if dataset is None:
        sc = _scenario(scenario, duration_s)
        outcomes = run_tasks(studies.stereo_run, [(sc, seed + i) for i in range(runs)], jobs, scheduler, progress)
        what = f"Stereo scenario '{sc.name}' ({sc.duration_s:g} s)"
    else:
        outcomes = run_tasks(
            studies.dataset_part_run,
            [(str(dataset), i, runs, *real_options) for i in range(runs)],
            jobs,
            scheduler,
            progress,
        )
        what = f"Dataset {dataset} split into {runs} equal parts, options {real_options}"
    ok = [o.value for o in outcomes if o.ok]
    if T_C0_C1 is not None:
        for v in ok:
            v["T_C0_C1"] = np.asarray(T_C0_C1).tolist()
    result = {}
    tables = {}
    if ok:
        rot, tra = studies.loop_errors(
            [np.array(v["cam0"]) for v in ok], [np.array(v["cam1"]) for v in ok], np.array(ok[0]["T_C0_C1"])
        )
        result = {"rotation_deg": rot, "translation_mm": tra}
        tables["summary"] = [
            {"metric": "rotation [deg]", "mean": float(rot.mean()), "std": float(rot.std()), "max": float(rot.max())},
            {"metric": "translation [mm]", "mean": float(tra.mean()), "std": float(tra.std()), "max": float(tra.max())},
        ]
        tables["rotation_deg"] = [
            {"cam0 run": i, **{f"cam1 run {j}": float(rot[i, j]) for j in range(rot.shape[1])}}
            for i in range(rot.shape[0])
        ]
        tables["translation_mm"] = [
            {"cam0 run": i, **{f"cam1 run {j}": float(tra[i, j]) for j in range(tra.shape[1])}}
            for i in range(tra.shape[0])
        ]
    header = f"{what}: {len(ok)} sequences, every cam0 result paired with every cam1 result (diagonal: same sequence); wall time {time.perf_counter() - t0:.0f} s."
    write_evaluation(out, "Loop closing", header, tables, outcomes)
    return result, outcomes


def prediction(
    out: Path,
    dataset: Path,
    target: Path | None,
    camera: str,
    files: list[Path],
    accel_noise_density: float = 0.0,
    gyro_noise_density: float = 0.0,
) -> list[dict]:
    """Prediction error of each calibration file (calibration.json or Kalibr camchain), plus the
    truth and a perturbed truth when the dataset is simulated; noise: the calibration's own,
    else the truth's, else 0.1 / 1.745e-3 (overridden by positive densities)."""
    from graycal.data.calibration_json import read_calibration
    from graycal.data.readers import read_dataset
    from graycal.errors import InputError
    from graycal.evaluate.executors import TaskOutcome
    from graycal.evaluate.prediction import load_calibration_file, prediction_error, prediction_plot
    from graycal.models.params import NoiseParams
    from graycal.sim.perturb import perturbed_extrinsics
    from graycal.targets.corner_cache import ensure_corners

    rec = read_dataset(dataset, target)
    stream = rec.cameras.get(camera)
    cache = None if stream is None or stream.folder else out.parent / f".{out.name}-corners"  # out itself is replaced
    rec, _, _ = ensure_corners(rec, camera, rec.target, 0, None, cache)
    truth_file = dataset / "truth.json" if dataset.is_dir() else None
    truth = read_calibration(truth_file) if truth_file is not None and truth_file.exists() else None
    cands = [("truth", truth), ("perturbed truth", perturbed_extrinsics(truth, camera))] if truth is not None else []
    cands += [(str(p), load_calibration_file(p, camera)) for p in files]
    if not cands:
        raise InputError(
            "calibration",
            "nothing to test: give --calibration FILE or --compare camchain.yaml (or a simulated dataset with truth.json)",
        )
    results = []
    for label, cal in cands:
        base = cal.noise or (truth.noise if truth is not None else None) or NoiseParams(0.1, 1.745e-3)
        over = {
            k: v
            for k, v in (("accel_noise_density", accel_noise_density), ("gyro_noise_density", gyro_noise_density))
            if v > 0
        }
        results.append(prediction_error(rec, camera, label, cal, dc.replace(base, **over)))
    rows = [
        {
            "calibration": r.label,
            "rmse_px": r.rmse_px,
            "median_frame_rms_px": r.median_frame_rms_px,
            "diverged": r.diverged,
        }
        for r in results
    ]
    outcomes = [
        TaskOutcome(
            ("prediction", r.label),
            not r.diverged,
            None,
            "" if not r.diverged else "filter diverged with this calibration",
        )
        for r in results
    ]
    write_evaluation(
        out,
        "Motion prediction",
        f"Dataset {dataset}, camera {camera}, one-step prediction of the corners by a pose-only UKF.",
        {"prediction": rows},
        outcomes,
        {"prediction.png": prediction_plot(results)},
    )
    return rows
