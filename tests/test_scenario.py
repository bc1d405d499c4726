import subprocess
import sys

import numpy as np
import pytest

from graycal.errors import ScenarioError
from graycal.sim.scenario import REFERENCE, load_scenario


def test_yaml_overrides_keep_the_rest(tmp_path):
    f = tmp_path / "short.yaml"
    f.write_text("duration_s: 12\ncamera:\n  line_delay_s: 0.0\nimu:\n  gyroscope:\n    bias: 0.0\n")
    sc = load_scenario(f)
    assert sc.name == "short" and sc.duration_s == 12.0 and sc.camera.line_delay_s == 0.0
    assert sc.imu.gyroscope.bias == (0.0, 0.0, 0.0) and sc.imu.gyroscope.scale == (1.1, 1.1, 1.1)
    assert sc.camera.intrinsics == REFERENCE.camera.intrinsics


@pytest.mark.parametrize(
    "text, message",
    [
        ("durration_s: 12\n", "unknown key 'durration_s'"),
        ("camera:\n  focal: 5\n", "unknown key 'camera.focal'"),
        ("duration_s: fast\n", "duration_s must be a finite number"),
        ("extrinsics:\n  translation_m: [1, 2]\n", "must have 3 values"),
        ("camera:\n  camera_model: pinhole-radtan\n", "takes intrinsics"),
        ("- a\n- b\n", "must be a YAML mapping"),
        ("camera: [\n", "not valid YAML"),
    ],
)
def test_bad_scenarios_are_named(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(f)
    assert message in str(err.value) and "bad.yaml" in str(err.value)


def test_cli_simulate_writes_a_dataset_that_reads_back(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("duration_s: 4\n")
    out = tmp_path / "ds"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "graycal.cli",
            "simulate",
            "--out",
            str(out),
            "--scenario",
            str(f),
            "--seed",
            "3",
            "--stereo",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    from graycal.data.asl_folder import read_asl_folder

    rec = read_asl_folder(out)
    assert set(rec.cameras) == {"cam0", "cam1"} and abs(rec.imu.t_s[-1] - 4.0) < 1e-9
    assert (out / "truth.json").exists() and (out / "target.yaml").exists()
    # a second run into the same folder is refused, and leaves it untouched
    before = sorted(p.name for p in out.rglob("*"))
    r2 = subprocess.run(
        [sys.executable, "-m", "graycal.cli", "simulate", "--out", str(out)], capture_output=True, text=True
    )
    assert r2.returncode == 2 and "not empty" in r2.stderr
    assert sorted(p.name for p in out.rglob("*")) == before
    assert np.all(np.diff(rec.cameras["cam0"].t_s) > 0)
