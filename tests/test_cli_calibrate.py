import json
import subprocess
import sys

import numpy as np

from graycal.data.asl_folder import write_asl_folder
from graycal.data.calibration_json import read_calibration, write_calibration
from graycal.models.params import Calibration, ImuCalibration
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
from tests.golden import assert_matches_golden


def _run(*args):
    return subprocess.run([sys.executable, "-m", "graycal.cli", *map(str, args)], capture_output=True, text=True)


def test_calibrate_from_an_initial_guess_writes_calibration_json(tmp_path):
    rec, truth = simulate(REFERENCE.replace(duration_s=12.0), seed=4)
    ds = write_asl_folder(rec, tmp_path / "ds", truth)
    c = truth.cameras["cam0"]
    guess = Calibration(
        {"cam0": c.replace(intrinsics=c.intrinsics * [1.03, 1, 1], timeshift_cam_imu_s=0.11, line_delay_s=0.0)},
        ImuCalibration(),
    )
    write_calibration(tmp_path / "init.json", guess)
    before = (tmp_path / "init.json").read_text()
    out = tmp_path / "out"
    r = _run(
        "calibrate",
        ds,
        "--initial",
        tmp_path / "init.json",
        "--noise",
        "fixed",
        "--accel-noise-density",
        0.1,
        "--gyro-noise-density",
        1.745e-3,
        "--no-refine",
        "--out",
        out,
    )
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "calibration.json").read_text())
    from graycal.data.kalibr_yaml import read_camchain, read_imu_yaml

    assert (
        abs(
            read_camchain(out / "camchain-imucam.yaml")["cam0"].timeshift_cam_imu_s
            - d["cameras"]["cam0"]["timeshift_cam_imu_s"]
        )
        < 1e-15
    )
    assert read_imu_yaml(out / "imu.yaml")[0].accel_noise_density == 0.1
    assert d["format"] == "graycal.calibration/1"
    cam = d["cameras"]["cam0"]
    assert cam["std"]["intrinsics"][1] is None  # principal point held fixed -> null
    assert len(cam["std"]["rotation_rad"]) == 3 and cam["std"]["timeshift_cam_imu_s"] > 0
    cal = read_calibration(out / "calibration.json")
    assert abs(cal.cameras["cam0"].timeshift_cam_imu_s - 0.1) < 3e-3
    assert abs(cal.cameras["cam0"].intrinsics[0] - 700) < 5
    assert np.all(np.abs(cal.imu.gyroscope.scale - 1.1) < 0.02)
    assert d["imu"]["noise"]["accelerometer_noise_density"] == 0.1
    assert (tmp_path / "init.json").read_text() == before  # the user's file is untouched


def test_calibrate_bad_input_is_one_line_and_exit_2(tmp_path):
    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=0)
    ds = write_asl_folder(rec, tmp_path / "ds", truth)
    rec_s, truth_s = simulate(REFERENCE.replace(duration_s=2.0, camera_rate_hz=10.0), seed=0)
    short = write_asl_folder(rec_s, tmp_path / "short", truth_s)  # 1 s: too few target frames
    (tmp_path / "bad.json").write_text("{not json")
    cases = [
        (
            ["calibrate", tmp_path / "nope", "--initial", ds / "truth.json", "--noise", "fixed", "--no-refine"],
            "dataset not found",
        ),
        (["calibrate", ds, "--initial", tmp_path / "bad.json", "--noise", "fixed", "--no-refine"], "not valid JSON"),
        (
            ["calibrate", ds, "--initial", ds / "truth.json", "--noise", "fixed", "--no-refine", "--camera", "cam3"],
            "no camera 'cam3'",
        ),
        (
            ["calibrate", ds, "--initial", ds / "truth.json", "--noise", "fixed", "--no-refine", "--fix", "focus"],
            "unknown parameter",
        ),
        (
            [
                "calibrate",
                ds,
                "--initial",
                ds / "truth.json",
                "--noise",
                "fixed",
                "--gyro-noise-density",
                "-1",
                "--no-refine",
            ],
            "must be a positive finite number",
        ),
        (
            [
                "calibrate",
                ds,
                "--initial",
                ds / "truth.json",
                "--noise",
                "fixed",
                "--accel-noise-density",
                "inf",
                "--no-refine",
            ],
            "--accel-noise-density",
        ),
        (["calibrate", ds, "--outt", "x"], "No such option: --outt"),
        (["calibrate"], "Missing argument"),
        (["calibrate", ds, "--jobs", "two"], "Invalid value for '--jobs'"),
        (
            ["calibrate", ds, "--noise", "guess"],
            "--noise: must be one of identify, identify-filter, filter-likelihood, fixed",
        ),
        (
            ["calibrate", ds, "--noise", "fixed", "--no-refine", "--camera-model", "pinhole-fancy"],
            "unknown camera model",
        ),
        (["calibrate", short, "--noise", "fixed", "--no-refine"], "target corners"),
        (
            ["calibrate", ds, "--initial", ds / "truth.json", "--noise", "fixed", "--robust-loss", "tukey"],
            "must be one of linear, huber",
        ),
        (
            ["calibrate", ds, "--initial", ds / "truth.json", "--noise", "fixed", "--knots-per-second", "80"],
            "more than half the IMU rate",
        ),
        (
            ["calibrate", ds, "--noise", "fixed", "--from", "2.5", "--to", "1"],
            "--to: must be at least 1 s after --from",
        ),
        (["calibrate", ds, "--noise", "fixed", "--from", "7"], "--from: must be between 0 and the recording's"),
    ]
    for args, message in cases:
        out = tmp_path / "out"
        r = _run(*args, "--out", out)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, r.stderr)
        assert not (out / "calibration.json").exists()


def test_demo_runs_end_to_end(tmp_path):
    r = _run("demo", "--out", tmp_path / "demo", "--seed", "3")
    assert r.returncode == 0, r.stderr
    cal = read_calibration(tmp_path / "demo" / "calibration.json")
    truth = read_calibration(tmp_path / "demo" / "dataset" / "truth.json")
    assert abs(cal.cameras["cam0"].timeshift_cam_imu_s - truth.cameras["cam0"].timeshift_cam_imu_s) < 1e-3
    assert "error / sigma" in r.stderr + r.stdout
    assert "self-check passed" in r.stderr + r.stdout
    report = (tmp_path / "demo" / "report.html").read_text()
    assert "Self-check: passed" in report and "filter ran with" in report  # both noise estimates side by side
    assert "1σ includes the residuals' correlation over time" in report  # and what the 1-sigma cover
    assert abs(cal.noise.gyro_noise_density / truth.noise.gyro_noise_density - 1) < 0.05
    assert_matches_golden(tmp_path / "demo" / "calibration.json", "demo-seed3.json")


def test_a_failed_self_check_writes_everything_and_exits_3(tmp_path):
    """Fixed gyro noise 6x the truth: the refinement's gyro residuals have chi2 ~ 1/36 per
    redundancy, which the self-check names; every output is still written."""
    rec, truth = simulate(REFERENCE.replace(duration_s=10.0), seed=6)
    ds = write_asl_folder(rec, tmp_path / "ds", truth)
    out = tmp_path / "out"
    r = _run(
        "calibrate",
        ds,
        "--initial",
        ds / "truth.json",
        "--noise",
        "fixed",
        "--gyro-noise-density",
        1.05e-2,
        "--out",
        out,
    )
    assert r.returncode == 3, r.stderr
    fails = [ln for ln in r.stderr.splitlines() if ln.startswith("self-check failed:")]
    assert fails and any("gyro residuals" in ln for ln in fails), r.stderr
    assert sorted(p.name for p in out.iterdir() if p.is_file()) == [
        "calibration.json",
        "camchain-imucam.yaml",
        "imu.yaml",
        "kalibr_imu_chain.yaml",
        "report.html",
    ]
    d = json.loads((out / "calibration.json").read_text())
    assert d["diagnostics"]["self_check"]["passed"] is False
    rw = d["diagnostics"]["random_walks"]  # never 0 in the files for VIO systems, and said to be a prior
    assert rw["source"].startswith("stated prior") and rw["accel_random_walk"] > 0 and rw["gyro_random_walk"] > 0
    from graycal.data.kalibr_yaml import read_imu_yaml

    assert read_imu_yaml(out / "imu.yaml")[0].gyro_random_walk == rw["gyro_random_walk"]
    assert "stated prior" in (out / "report.html").read_text()
    assert "Self-check: FAILED" in (out / "report.html").read_text()


def test_the_library_and_the_command_line_give_the_same_calibration(tmp_path):
    """``graycal.calibrate(recording)`` with ``CalibrateOptions()`` is ``graycal calibrate`` with
    its defaults: the same calibration.json (every number, every diagnostic but the clock and
    the output files' own warnings)."""
    import graycal
    from graycal.data.readers import read_dataset
    from graycal.estimate.options import CalibrateOptions, NoiseMode
    from tests.golden import differences

    rec, truth = simulate(REFERENCE.replace(duration_s=12.0), seed=5)
    ds = write_asl_folder(rec, tmp_path / "ds", truth)
    r = _run("calibrate", ds, "--out", tmp_path / "cli")
    assert r.returncode == 0, r.stderr
    assert CalibrateOptions().noise.mode is NoiseMode.IDENTIFY and CalibrateOptions().variance_components == (
        "corners",
        "gyro",
        "accel",
    )
    write_calibration(tmp_path / "library.json", graycal.calibrate(read_dataset(ds)))
    diff = differences(tmp_path / "library.json", tmp_path / "cli" / "calibration.json", 1e-9, ("warnings",))
    assert not diff, "\n".join(diff[:10])
