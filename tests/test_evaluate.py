"""graycal evaluate: each study end to end on reduced runs; local pool and Dask agree."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from graycal.evaluate import studies
from graycal.evaluate.commands import montecarlo
from graycal.evaluate.executors import run_tasks


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "graycal.cli", *map(str, args)], capture_output=True, text=True)


def test_montecarlo_local_pool_and_dask_cluster_give_the_same_table(tmp_path):
    distributed = pytest.importorskip("distributed")
    rows_local, out_local = montecarlo(tmp_path / "local", 2, "reference", 3, 6.0, False, 2, None)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        rows_dask, out_dask = montecarlo(tmp_path / "dask", 2, "reference", 3, 6.0, False, 0, cluster.scheduler_address)
    assert all(o.ok for o in out_local + out_dask)
    # the same table: equal to 1e-4 relative (NaN for fixed parameters); not bit-identical since
    # the two kinds of worker run BLAS with different thread counts, which moves the refinement's
    # stopping point in the 7th digit
    assert [r["parameter"] for r in rows_local] == [r["parameter"] for r in rows_dask]
    for a, b in zip(rows_local, rows_dask):
        for k, v in a.items():
            if isinstance(v, float):
                np.testing.assert_allclose(v, b[k], rtol=1e-4, atol=1e-9, err_msg=f"{a['parameter']} {k}")
            else:
                assert v == b[k], (a["parameter"], k)
    by_name = {r["parameter"]: r for r in rows_local}
    assert abs(by_name["timeshift_ms"]["mean"] - 100.0) < 3 * by_name["timeshift_ms"]["mean_sigma"] + 0.5
    with open(tmp_path / "local" / "parameters.csv") as f:
        assert len(list(csv.DictReader(f))) == len(rows_local)
    assert "Average NEES" in (tmp_path / "local" / "summary.md").read_text()


def test_montecarlo_with_random_extrinsics_starts_from_the_data_alone(tmp_path):
    rows, outcomes = montecarlo(tmp_path / "rx", 2, "reference", 11, 20.0, False, 2, None, from_data=True)
    assert all(o.ok for o in outcomes), [o.error for o in outcomes]
    truths = [o.value["errors"]["timeshift_ms"][0] for o in outcomes]
    assert len(set(truths)) == 2 and all(-300 <= t <= 300 for t in truths)  # a new delay per run
    for o in outcomes:
        assert o.value["initial"]["rotation_error_deg"] < 2.0 and abs(o.value["initial"]["timeshift_error_ms"]) < 5.0
    by_name = {r["parameter"]: r for r in rows}
    assert np.isnan(by_name["timeshift_ms"]["truth"]) and abs(by_name["timeshift_ms"]["mean_error"]) < 1.0
    assert all(abs(by_name[f"rotation_deg[{i}]"]["rms_error"]) < 0.2 for i in range(3))
    text = (tmp_path / "rx" / "summary.md").read_text()
    assert "## initialisation" in text and "initialised from the data alone" in text and "2/2" in text


def test_noise_study_counts_a_diverged_setting_and_keeps_the_run():
    def run(err, div=False):
        nan = float("nan")
        e = {k: (nan if div else err) for k in ("rotation_deg", "translation_mm", "timeshift_ms", "focal_px")}
        return {**e, "diverged": 1.0 if div else 0.0}

    values = [
        {"identified": run(1.0), "fixed 0.2/0.2": run(2.0), "fixed 0.001/0.001": run(9.0)},
        {"identified": run(3.0), "fixed 0.2/0.2": run(4.0), "fixed 0.001/0.001": run(0.0, div=True)},
        {"identified": run(2.0), "fixed 0.2/0.2": run(6.0), "fixed 0.001/0.001": run(7.0)},
    ]
    rows = {r["setting"]: r for r in studies.summarize_noise_study(values)}
    assert rows["fixed 0.001/0.001"]["diverged"] == "1/3" and rows["identified"]["diverged"] == "0/3"
    assert rows["fixed 0.001/0.001"]["translation_mm mean"] == 8.0 and rows["identified"]["translation_mm mean"] == 2.0
    assert rows["fixed 0.2/0.2"]["focal_px std"] == 2.0


def _explode(x):
    if x == 1:
        raise RuntimeError("diverged")
    return x * 2


def test_failed_runs_are_counted_and_listed_not_dropped():
    out = run_tasks(_explode, [(0,), (1,), (2,)], jobs=1)
    assert [o.ok for o in out] == [True, False, True]
    assert out[1].error.startswith("RuntimeError: diverged") and out[2].value == 4


def test_loop_closing_pairs_every_cam0_run_with_every_cam1_run():
    rng = np.random.default_rng(0)
    from graycal.geometry import make_transform, so3

    T01 = make_transform(so3.exp([0.01, -0.02, 0.005]), [0.11, 0.0, 0.0])
    T0 = [make_transform(so3.exp(rng.normal(0, 0.5, 3)), rng.normal(0, 0.1, 3)) for _ in range(3)]
    T1 = [np.linalg.inv(T01) @ T for T in T0]  # perfect: loops close exactly
    rot, tra = studies.loop_errors(T0, T1, T01)
    assert rot.shape == (3, 3) and np.allclose(np.diag(rot), 0, atol=1e-6) and np.allclose(np.diag(tra), 0, atol=1e-9)
    assert rot[0, 1] > 1.0  # different extrinsics do not close


def test_evaluate_cli_noise_study_and_loop_closing_run_end_to_end(tmp_path):
    r = _cli("evaluate", "noise-study", "--runs", 2, "--duration", 8, "--jobs", 2, "--out", tmp_path / "ns")
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "ns" / "summary.md").read_text()
    assert "fixed 0.2/0.2" in text and "Runs: 2 (2 succeeded, 0 failed)" in text
    assert "noise-study runs: 2/2 after" in r.stdout  # not a TTY: progress as log lines
    r = _cli("evaluate", "loop-closing", "--runs", 2, "--duration", 8, "--jobs", 2, "--out", tmp_path / "lc")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "lc" / "rotation_deg.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and len(rows[0]) == 3
    assert all(float(v) < 0.5 for row in rows for k, v in row.items() if k.startswith("cam1"))
    r = _cli("evaluate", "montecarlo", "--runs", 0, "--out", tmp_path / "x")
    assert r.returncode == 2 and "--runs: must be >= 1" in r.stderr


def test_prediction_error_ranks_truth_before_a_perturbed_calibration(tmp_path):
    from graycal.data.asl_folder import write_asl_folder
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate

    rec, truth = simulate(REFERENCE.replace(duration_s=15.0), seed=8)
    ds = write_asl_folder(rec, tmp_path / "ds", truth)
    r = _cli("evaluate", "prediction", ds, "--out", tmp_path / "pred")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "pred" / "prediction.csv") as f:
        rows = {row["calibration"]: row for row in csv.DictReader(f)}
    assert float(rows["truth"]["rmse_px"]) < float(rows["perturbed truth"]["rmse_px"])
    assert 0.9 < float(rows["truth"]["rmse_px"]) < 2.0  # 1-px corner noise plus the prediction's own uncertainty
    assert (tmp_path / "pred" / "prediction.png").stat().st_size > 1000


def test_loop_closing_on_the_real_recording_split_in_two(tmp_path, shared_data):
    r = _cli(
        "evaluate",
        "loop-closing",
        "--dataset",
        shared_data / "euroc-imu-april",
        "--runs",
        2,
        "--jobs",
        2,
        "--out",
        tmp_path / "lc",
    )
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "lc" / "rotation_deg.csv") as f:
        rot = [[float(v) for k, v in row.items() if k.startswith("cam1")] for row in csv.DictReader(f)]
    with open(tmp_path / "lc" / "translation_mm.csv") as f:
        tra = [[float(v) for k, v in row.items() if k.startswith("cam1")] for row in csv.DictReader(f)]
    assert np.array(rot).shape == (2, 2)
    # same half: the loop closes (filter then refinement, measured 0.12 / 0.37 deg, 3.0 / 5.1 mm)
    assert max(rot[0][0], rot[1][1]) < 0.5 and max(tra[0][0], tra[1][1]) < 8.0
