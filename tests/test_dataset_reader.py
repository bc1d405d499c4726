"""Bad dataset input: typed error naming the file and the problem; CLI one line + exit 2."""

import shutil
import subprocess
import sys

import pytest

from graycal.data.asl_folder import read_asl_folder, write_asl_folder
from graycal.errors import DatasetError, InputError
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=0)
    return write_asl_folder(rec, tmp_path_factory.mktemp("ds") / "ds", truth)


@pytest.fixture
def copy(dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(dataset, out)
    return out


def _edit_line(path, lineno, fn):
    lines = path.read_text().splitlines()
    lines[lineno - 1] = fn(lines[lineno - 1])
    path.write_text("\n".join(lines) + "\n")


def test_reads_a_corners_only_dataset_without_images(dataset):
    rec = read_asl_folder(dataset)
    assert "cam0" in rec.cameras and rec.cameras["cam0"].corners.counts().sum() > 0
    assert not any((dataset / "mav0" / "cam0" / "data").iterdir())  # images absent, no error


@pytest.mark.parametrize(
    "mutate, file, message",
    [
        (lambda d: (d / "mav0/imu0/data.csv").unlink(), "mav0/imu0/data.csv", "file not found"),
        (
            lambda d: _edit_line(d / "mav0/imu0/data.csv", 1, lambda s: s.replace("w_RS_S_x", "gx")),
            "mav0/imu0/data.csv",
            "unexpected header",
        ),
        (
            lambda d: _edit_line(
                d / "mav0/imu0/data.csv", 7, lambda s: s.replace(",", ",abc,", 1).replace(",abc,", ",x", 1)
            ),
            "mav0/imu0/data.csv",
            "line 7",
        ),
        (
            lambda d: _edit_line(
                d / "mav0/imu0/data.csv", 9, lambda s: ",".join(s.split(",")[:3] + ["nan"] + s.split(",")[4:])
            ),
            "mav0/imu0/data.csv",
            "not finite",
        ),
        (
            lambda d: _edit_line(d / "mav0/imu0/data.csv", 5, lambda s: s.rsplit(",", 1)[0]),
            "mav0/imu0/data.csv",
            "expected 7 fields",
        ),
        (lambda d: _swap_lines(d / "mav0/imu0/data.csv", 10, 11), "mav0/imu0/data.csv", "unsorted timestamps"),
        (lambda d: _dup_line(d / "mav0/cam0/data.csv", 4), "mav0/cam0/data.csv", "duplicate frame timestamps"),
        (
            lambda d: _edit_line(d / "mav0/cam0/corners.csv", 3, lambda s: "123," + s.split(",", 1)[1]),
            "mav0/cam0/corners.csv",
            "is not a frame",
        ),
        (lambda d: shutil.rmtree(d / "mav0"), "copy", "no mav0"),
        (
            lambda d: (d / "target.yaml").write_text("target_type: checkerboard\ntargetRows: 4\n"),
            "target.yaml",
            "missing key",
        ),
        (lambda d: (d / "mav0/cam0/sensor.yaml").write_text("resolution: [1280]\n"), "sensor.yaml", "resolution"),
    ],
)
def test_bad_input_names_file_and_problem(copy, mutate, file, message):
    mutate(copy)
    with pytest.raises(InputError) as err:
        read_asl_folder(copy)
    text = str(err.value)
    assert file in text and message in text, text
    assert "\n" not in text


def _swap_lines(path, a, b):
    lines = path.read_text().splitlines()
    lines[a - 1], lines[b - 1] = lines[b - 1], lines[a - 1]
    path.write_text("\n".join(lines) + "\n")


def _dup_line(path, a):
    lines = path.read_text().splitlines()
    lines.insert(a, lines[a - 1])
    path.write_text("\n".join(lines) + "\n")


def test_missing_dataset_folder(tmp_path):
    with pytest.raises(DatasetError, match="dataset folder not found"):
        read_asl_folder(tmp_path / "nope")


def test_reads_the_real_euroc_imu_csv_header(shared_data):
    # the EuRoC corner recording ships its IMU with a short header; our reader checks the ASL
    # header exactly, so it must reject it with a message that shows what it found
    from graycal.data.asl_folder import read_imu_csv

    with pytest.raises(DatasetError, match="unexpected header"):
        read_imu_csv(shared_data / "euroc-imu-april" / "imu0.csv")


def test_cli_turns_bad_input_into_one_line_and_exit_2(copy, tmp_path):
    (copy / "mav0/imu0/data.csv").unlink()
    from graycal.data.asl_folder import read_asl_folder as _r  # noqa: F401  (import check)

    out = tmp_path / "sim"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "graycal.cli",
            "simulate",
            "--out",
            str(out),
            "--scenario",
            str(tmp_path / "missing.yaml"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing.yaml" in lines[0] and "not found" in lines[0]
    assert not out.exists()


def test_output_folder_is_complete_or_absent_and_has_normal_permissions(tmp_path):
    import os

    from graycal.data.csv_table import atomic_output_dir

    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with atomic_output_dir(out) as tmp:
            (tmp / "half.csv").write_text("a\n")
            raise RuntimeError("interrupted")
    assert not out.exists() and not any(tmp_path.iterdir())  # nothing half-written left behind
    umask = os.umask(0o022)
    try:
        with atomic_output_dir(out) as tmp:
            (tmp / "done.csv").write_text("a\n")
    finally:
        os.umask(umask)
    assert (out / "done.csv").exists() and (out.stat().st_mode & 0o777) == 0o755


def test_resolution_comes_from_the_first_image_when_no_sensor_yaml_gives_it(copy):
    import cv2
    import numpy as np

    from graycal.data.readers import read_dataset

    cam = copy / "mav0" / "cam0"
    (cam / "sensor.yaml").unlink()
    (cam / "corners.csv").unlink()
    names = [line.split(",")[1].strip() for line in (cam / "data.csv").read_text().splitlines()[1:]]
    (cam / "data").mkdir(exist_ok=True)
    (cam / "data" / names[0]).write_bytes(b"not a png")  # an unreadable first frame is skipped
    for n in names[1:3]:
        cv2.imwrite(str(cam / "data" / n), np.zeros((120, 160), np.uint8))
    rec = read_dataset(copy)
    assert rec.cameras["cam0"].resolution == (160, 120)


def test_a_recording_cut_to_a_time_window_keeps_what_lies_inside():
    """--from / --to (Kalibr's --bag-from-to): the IMU samples and frames (with their corners)
    inside the window, times still since the first IMU sample."""
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import simulate

    rec, _ = simulate(REFERENCE.replace(duration_s=6.0), seed=1)
    cut = rec.cut(2.0, 4.5)
    assert cut.imu.t_s[0] >= 2.0 and cut.imu.t_s[-1] <= 4.5 and cut.imu.t_s.size > 200
    cam = cut.cameras["cam0"]
    assert cam.t_s.min() >= 2.0 and cam.t_s.max() <= 4.5
    assert cam.corners.counts().sum() > 0 and cam.corners.n_frames == cam.t_s.size
    assert rec.cut(None, None) is rec


def test_a_camera_stream_keeps_the_frames_asked_for_with_their_corners():
    """``CameraStream.frames``: the frames in the order given, each with its own corners."""
    import numpy as np

    rec, _ = simulate(REFERENCE.replace(duration_s=3.0), seed=1)
    cam = rec.cameras["cam0"]
    keep = np.array([7, 2, 30])
    part = cam.frames(keep)
    assert part.n_frames == 3 and np.array_equal(part.t_s, cam.t_s[keep])
    for j, k in enumerate(keep):
        for a, b in zip(part.corners.frame(j), cam.corners.frame(k)):
            assert np.array_equal(a, b)
    assert cam.frames(np.zeros(0, int)).corners.n_frames == 0
