"""Malformed inputs of every kind a user makes -> exit 2, one line on stderr naming the file or
option, nothing in --out, and the user's files untouched."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graycal.data.asl_folder import write_asl_folder
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def _run(*args):
    return subprocess.run(
        [sys.executable, "-m", "graycal.cli", *map(str, args)], capture_output=True, text=True, timeout=600
    )


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def asl(tmp_path_factory) -> Path:
    rec, truth = simulate(REFERENCE.replace(duration_s=6.0), seed=1)
    return write_asl_folder(rec, tmp_path_factory.mktemp("fuzz") / "ds", truth)


@pytest.fixture(scope="module")
def corner_folder(tmp_path_factory) -> Path:
    """A small per-frame corner folder (EuRoC/yac layout) with a config.yaml target."""
    rec, _ = simulate(REFERENCE.replace(duration_s=4.0), seed=2)
    root = tmp_path_factory.mktemp("fuzz") / "cf"
    (root / "cam0").mkdir(parents=True)
    t_imu = rec.to_ns(rec.imu.t_s)
    lines = ["#ts,wx,wy,wz,ax,ay,az"] + [
        ",".join([str(t), *(repr(float(v)) for v in (*w, *a))])
        for t, w, a in zip(t_imu, rec.imu.gyro_rad_s, rec.imu.accel_m_s2)
    ]
    (root / "imu0.csv").write_text("\n".join(lines) + "\n")
    cam = rec.cameras["cam0"]
    for k, ts in enumerate(rec.to_ns(cam.t_s)):
        ids, uv, p = cam.corners.frame(k)
        rows = [
            f"{ts},4,5,0.1,0.3,{float(u)!r},{float(v)!r},{float(x)!r},{float(y)!r},{float(z)!r},{i // 4},{i % 4}"
            for i, (u, v), (x, y, z) in zip(ids, uv, p)
        ]
        (root / "cam0" / f"{ts}.csv").write_text(
            "\n".join(["ts,tag_rows,tag_cols,tag_size,tag_spacing,kp_x,kp_y,p_x,p_y,p_z,tag_id,corner_idx", *rows])
            + "\n"
        )
    (root / "config.yaml").write_text(
        "calib_target:\n  target_type: aprilgrid\n  tag_rows: 6\n  tag_cols: 6\n  tag_size: 0.088\n  tag_spacing: 0.3\n"
        "cam0:\n  resolution: [1280, 960]\n"
    )
    return root


def _imu_csv(ds: Path) -> Path:
    return ds / "mav0" / "imu0" / "data.csv"


def _edit_imu(ds: Path, fn) -> None:
    lines = _imu_csv(ds).read_text().splitlines()
    rows = [list(map(float, ln.split(",")[1:])) for ln in lines[1:]]
    stamps = [ln.split(",")[0] for ln in lines[1:]]
    new = [fn(np.array(r)) for r in rows]
    _imu_csv(ds).write_text(
        "\n".join([lines[0]] + [",".join([s, *(repr(float(v)) for v in r)]) for s, r in zip(stamps, new)]) + "\n"
    )


def _set_first_stamp(ds: Path, stamp: str) -> None:
    lines = _imu_csv(ds).read_text().splitlines()
    lines[1] = ",".join([stamp] + lines[1].split(",")[1:])
    _imu_csv(ds).write_text("\n".join(lines) + "\n")


def _zero_rotation_initial(ds: Path, tmp: Path) -> Path:
    import json

    d = json.loads((ds / "truth.json").read_text())
    for c in d["cameras"].values():
        c["T_cam_imu"] = [[0, 0, 0, 0.05], [0, 0, 0, 0.05], [0, 0, 0, -0.05], [0, 0, 0, 1]]
    p = tmp / "zero.json"
    p.write_text(json.dumps(d))
    return p


# (kind, dataset fixture, how to break a copy of it (or None), extra CLI args (may use the copy/tmp), expected words)
CASES = [
    ("typo in an option", "asl", None, lambda ds, tmp: ["--outt", tmp / "x"], "No such option: --outt"),
    ("no DATASET", "asl", None, lambda ds, tmp: None, "Missing argument"),
    ("--jobs not a number", "asl", None, lambda ds, tmp: ["--jobs", "two"], "Invalid value for '--jobs'"),
    ("--noise unknown", "asl", None, lambda ds, tmp: ["--noise", "guess"], "--noise: must be one of"),
    (
        "--accel-noise-density inf",
        "asl",
        None,
        lambda ds, tmp: ["--accel-noise-density", "inf"],
        "--accel-noise-density: must be a positive finite",
    ),
    ("--fix unknown", "asl", None, lambda ds, tmp: ["--fix", "focus"], "--fix: unknown parameter"),
    (
        "--out below a file",
        "asl",
        None,
        lambda ds, tmp: ["--out", ds / "truth.json" / "out"],
        "cannot be created below the file",
    ),
    ("--out name too long", "asl", None, lambda ds, tmp: ["--out", tmp / ("x" * 300)], "longer than 255 bytes"),
    (
        "target file binary",
        "asl",
        lambda ds, tmp: (tmp / "t.yaml").write_bytes(bytes(range(256)) * 4),
        lambda ds, tmp: ["--target", tmp / "t.yaml"],
        "not a text file",
    ),
    (
        "target board absurd",
        "asl",
        lambda ds, tmp: (tmp / "t.yaml").write_text(
            "target_type: checkerboard\ntargetRows: 100000\ntargetCols: 5\n"
            "rowSpacingMeters: 0.1\ncolSpacingMeters: 0.1\n"
        ),
        lambda ds, tmp: ["--target", tmp / "t.yaml"],
        "not a printable board",
    ),
    (
        "target folder",
        "asl",
        lambda ds, tmp: (tmp / "t.yaml").mkdir(),
        lambda ds, tmp: ["--target", tmp / "t.yaml"],
        "is a folder",
    ),
    (
        "IMU stamp overflows int64",
        "asl",
        lambda ds, tmp: _set_first_stamp(ds, "99999999999999999999"),
        lambda ds, tmp: [],
        "does not fit a 64-bit integer",
    ),
    ("IMU NaN", "asl", lambda ds, tmp: _edit_imu(ds, lambda r: np.r_[np.nan, r[1:]]), lambda ds, tmp: [], "not finite"),
    (
        "accelerometer in g",
        "asl",
        lambda ds, tmp: _edit_imu(ds, lambda r: np.r_[r[:3], r[3:] / 9.80665]),
        lambda ds, tmp: [],
        "looks like it is in g",
    ),
    (
        "gyro in deg/s",
        "asl",
        lambda ds, tmp: _edit_imu(ds, lambda r: np.r_[np.rad2deg(r[:3]), r[3:]]),
        lambda ds, tmp: [],
        "gyro looks like deg/s",
    ),
    (
        "gyro and accel swapped",
        "asl",
        lambda ds, tmp: _edit_imu(ds, lambda r: np.r_[r[3:], r[:3]]),
        lambda ds, tmp: [],
        "swapped",
    ),
    (
        "object points in mm",
        "asl",
        lambda ds, tmp: _scale_object_points(ds, 1000.0),
        lambda ds, tmp: [],
        "look like mm",
    ),
    (
        "--initial rotation all zeros",
        "asl",
        None,
        lambda ds, tmp: ["--initial", _zero_rotation_initial(ds, tmp)],
        "is not a rotation",
    ),
    (
        "truth.json malformed",
        "asl",
        lambda ds, tmp: (ds / "truth.json").write_text("{oops"),
        lambda ds, tmp: [],
        "truth.json",
    ),
    (
        "corner file binary",
        "corners",
        lambda ds, tmp: _first_frame(ds).write_bytes(b"\xff\xfe\x00" * 100),
        lambda ds, tmp: [],
        "not a text file",
    ),
    (
        "corner file a folder",
        "corners",
        lambda ds, tmp: _replace_by_folder(_first_frame(ds)),
        lambda ds, tmp: [],
        "is a folder",
    ),
    (
        "config target without tag_size",
        "corners",
        lambda ds, tmp: _edit_config(ds, "  tag_size: 0.088\n", ""),
        lambda ds, tmp: [],
        "missing tag_size",
    ),
    (
        "config target sizes not numbers",
        "corners",
        lambda ds, tmp: _edit_config(ds, "tag_size: 0.088", "tag_size: big"),
        lambda ds, tmp: [],
        "must be numbers",
    ),
    (
        "config resolution not numbers",
        "corners",
        lambda ds, tmp: _edit_config(ds, "resolution: [1280, 960]", "resolution: [wide, 960]"),
        lambda ds, tmp: [],
        "resolution must be [width, height]",
    ),
    (
        "--initial negative focal length",
        "asl",
        None,
        lambda ds, tmp: ["--initial", _negative_focal_initial(ds, tmp)],
        "focal length f must be positive",
    ),
    (
        "--out where no folder can be made",
        "asl",
        None,
        lambda ds, tmp: ["--out", "/proc/graycal-test/out"],
        "cannot create a folder in /proc",
    ),
    (
        "IMU values of 1e30",
        "asl",
        lambda ds, tmp: _edit_imu(ds, lambda r: np.r_[r[:3], 1e30, r[4:]]),
        lambda ds, tmp: [],
        "data.csv: 601 accelerometer sample(s) beyond",
    ),
]


def _negative_focal_initial(ds: Path, tmp: Path) -> Path:
    import json

    d = json.loads((ds / "truth.json").read_text())
    for c in d["cameras"].values():
        c["intrinsics"][0] = -abs(c["intrinsics"][0])
    p = tmp / "negative-focal.json"
    p.write_text(json.dumps(d))
    return p


def _replace_by_folder(p: Path) -> None:
    p.unlink()
    p.mkdir()


def _first_frame(ds: Path) -> Path:
    return sorted((ds / "cam0").glob("*.csv"))[0]


def _edit_config(ds: Path, old: str, new: str) -> None:
    p = ds / "config.yaml"
    p.write_text(p.read_text().replace(old, new))


def _scale_object_points(ds: Path, factor: float) -> None:
    p = ds / "mav0" / "cam0" / "corners.csv"
    lines = p.read_text().splitlines()
    out = [lines[0]]
    for ln in lines[1:]:
        c = ln.split(",")
        out.append(",".join(c[:4] + [repr(float(v) * factor) for v in c[4:]]))
    p.write_text("\n".join(out) + "\n")


@pytest.mark.parametrize("kind, which, breaker, extra, message", CASES, ids=[c[0] for c in CASES])
def test_malformed_input_is_one_line_exit_2_and_no_output(kind, which, breaker, extra, message, request, tmp_path):
    src = request.getfixturevalue("asl" if which == "asl" else "corner_folder")
    ds = tmp_path / "data"
    shutil.copytree(src, ds)
    if breaker is not None:
        breaker(ds, tmp_path)
    before = _digest(ds)
    args = extra(ds, tmp_path)
    out = tmp_path / "out"
    if args is None:
        r = _run("calibrate")
    else:
        if "--out" not in args:
            args = [*args, "--out", out]
        r = _run("calibrate", ds, "--noise", "fixed", "--no-refine", *args)
    assert r.returncode == 2, (kind, r.returncode, r.stderr[-2000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], (kind, r.stderr[-2000:])
    assert not out.exists() or not any(out.iterdir()), (kind, list(out.iterdir()))
    assert _digest(ds) == before, kind  # nothing the user gave is modified


@pytest.mark.parametrize("fmt", ["jpg", "png"])
def test_a_truncated_image_is_one_line_naming_it(fmt, tmp_path):
    """A frame cut short (a copy interrupted): our line only, not the image library's too."""
    import cv2

    src = Path(__file__).parent / "data" / "tumvi-cam1-40"
    ds = tmp_path / "data"
    shutil.copytree(src, ds)
    frames = sorted((ds / "mav0" / "cam1" / "data").glob("*.jpg"))
    if fmt == "png":
        for f in frames:
            cv2.imwrite(str(f.with_suffix(".png")), cv2.imread(str(f), cv2.IMREAD_GRAYSCALE))
            f.unlink()
        csv = ds / "mav0" / "cam1" / "data.csv"
        csv.write_text(csv.read_text().replace(".jpg", ".png"))
        frames = sorted((ds / "mav0" / "cam1" / "data").glob("*.png"))
    cut = frames[5]
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    r = _run("calibrate-cameras", ds, "--camera-model", "pinhole-equi", "--out", tmp_path / "out")
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and cut.name in lines[0] and "truncated" in lines[0], r.stderr[-2000:]
    assert not (tmp_path / "out").exists()
