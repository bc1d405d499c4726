"""ROS bags, phone videos and the bad inputs each reader must name in one line."""

from __future__ import annotations

import dataclasses as dc
import subprocess
import sys

import cv2
import numpy as np
import pytest

from graycal.data.asl_folder import write_asl_folder
from graycal.data.readers import ReaderOptions, read_dataset
from graycal.data.rosbag import write_rosbag
from graycal.errors import DatasetError
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import render_recording, simulate

SMALL = REFERENCE.replace(
    duration_s=1.0,
    camera=dc.replace(REFERENCE.camera, resolution=(320, 240), intrinsics=(175.0, 160.0, 120.0)),
    render=dc.replace(REFERENCE.render, supersample=1, texture_m_per_px=0.002),
)


@pytest.fixture(scope="module")
def rendered():
    rec, truth = simulate(SMALL, seed=2)
    return render_recording(SMALL, rec, truth, seed=2), truth


def _same_recording(a, b):
    assert a.t0_ns == b.t0_ns
    np.testing.assert_array_equal(a.imu.t_s, b.imu.t_s)
    np.testing.assert_array_equal(a.imu.gyro_rad_s, b.imu.gyro_rad_s)
    np.testing.assert_array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2)
    assert list(a.cameras) == list(b.cameras)
    for name in a.cameras:
        ca, cb = a.cameras[name], b.cameras[name]
        np.testing.assert_array_equal(ca.t_s, cb.t_s)
        for k in (0, ca.n_frames // 2, ca.n_frames - 1):
            np.testing.assert_array_equal(ca.images.read(k), cb.images.read(k))


@pytest.mark.parametrize("ros_version", [1, 2])
def test_bag_and_asl_folder_of_the_same_recording_read_the_same(tmp_path, rendered, ros_version):
    rec, truth = rendered
    folder = read_dataset(write_asl_folder(rec, tmp_path / "ds", truth))
    bag = write_rosbag(rec, tmp_path / ("r.bag" if ros_version == 1 else "r2"), ros_version)
    _same_recording(folder, read_dataset(bag))


def test_a_compressed_image_bag_reads_the_same_and_takes_its_resolution_from_the_images(tmp_path, rendered):
    rec, truth = rendered
    folder = read_dataset(write_asl_folder(rec, tmp_path / "ds", truth))
    bag = read_dataset(write_rosbag(rec, tmp_path / "c.bag", 1, compressed=True))
    _same_recording(folder, bag)
    assert bag.cameras["cam0"].resolution == (320, 240)


def _as_kalibr_folder(asl, out):
    """The ASL folder re-laid as Kalibr's bag-creator input: imu0.csv (Kalibr's header), camN/<ns>.png."""
    import shutil

    out.mkdir()
    lines = (asl / "mav0" / "imu0" / "data.csv").read_text().splitlines()
    (out / "imu0.csv").write_text("\n".join(["timestamp,omega_x,omega_y,omega_z,alpha_x,alpha_y,alpha_z"] + lines[1:]))
    for cam in (asl / "mav0").glob("cam*"):
        (out / cam.name).mkdir()
        for f in (cam / "data").glob("*.png"):
            shutil.copy(f, out / cam.name / f.name)
    shutil.copy(asl / "target.yaml", out / "target.yaml")
    return out


def test_kalibrs_bag_creator_folder_reads_as_the_asl_folder_does(tmp_path, rendered):
    rec, truth = rendered
    asl = write_asl_folder(rec, tmp_path / "ds", truth)
    kalibr = _as_kalibr_folder(asl, tmp_path / "kalibr")
    got = read_dataset(kalibr)
    _same_recording(read_dataset(asl), got)
    assert got.cameras["cam0"].resolution == (320, 240) and got.target is not None
    (kalibr / "imu0.csv").write_text((kalibr / "imu0.csv").read_text().replace(",", ";", 8))
    with pytest.raises(DatasetError, match="imu0.csv.*line 2: expected 7 fields"):
        read_dataset(kalibr)


def test_bag_topics_missing_ambiguous_and_truncated(tmp_path, rendered):
    rec, _ = rendered
    bag = write_rosbag(rec, tmp_path / "r.bag", 1)
    with pytest.raises(DatasetError, match="no image topic '/cam9'"):
        read_dataset(bag, options=ReaderOptions(camera_topics=("/cam9",)))
    with pytest.raises(DatasetError, match="no sensor_msgs/Imu topic '/imu9'"):
        read_dataset(bag, options=ReaderOptions(imu_topic="/imu9"))
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    with pytest.raises(DatasetError, match="cut.bag: cannot read"):
        read_dataset(cut)


def test_phone_video_with_gcsv_and_plain_csv(tmp_path, rendered):
    rec, _ = rendered
    cam = rec.cameras["cam0"]
    video = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (320, 240), isColor=False)
    for k in range(cam.n_frames):
        w.write(cam.images.read(k))
    w.release()
    t = rec.imu.t_s - rec.imu.t_s[0]
    gcsv = tmp_path / "clip.gcsv"
    rows = [
        f"{ti * 1e3:.3f},{g[0] / 0.001:.6f},{g[1] / 0.001:.6f},{g[2] / 0.001:.6f},{a[0] / 9.80665 / 0.0005:.6f},{a[1] / 9.80665 / 0.0005:.6f},{a[2] / 9.80665 / 0.0005:.6f}"
        for ti, g, a in zip(t, rec.imu.gyro_rad_s, rec.imu.accel_m_s2)
    ]
    gcsv.write_text(
        "GYROFLOW IMU LOG\nversion,1.3\nid,test\norientation,XYZ\ntscale,0.001\ngscale,0.001\nascale,0.0005\nt,gx,gy,gz,ax,ay,az\n"
        + "\n".join(rows)
        + "\n"
    )
    r = read_dataset(video, options=ReaderOptions(imu_file=str(gcsv)))
    c = r.cameras["cam0"]
    assert c.n_frames == cam.n_frames and c.resolution == (320, 240)
    np.testing.assert_allclose(np.diff(c.t_s), 0.04, atol=1e-6)
    np.testing.assert_allclose(r.imu.gyro_rad_s, rec.imu.gyro_rad_s, atol=1e-6)
    np.testing.assert_allclose(r.imu.accel_m_s2, rec.imu.accel_m_s2, atol=1e-5)
    assert np.abs(c.images.read(5).astype(int) - cam.images.read(5)).mean() < 3  # MJPG is lossy
    plain = tmp_path / "imu.csv"
    plain.write_text(
        "t,gx,gy,gz,ax,ay,az\n"
        + "\n".join(
            f"{ti * 1e3:.3f},{g[0] * 57.29577951308232:.8f},{g[1] * 57.29577951308232:.8f},{g[2] * 57.29577951308232:.8f},{a[0]},{a[1]},{a[2]}"
            for ti, g, a in zip(t, rec.imu.gyro_rad_s, rec.imu.accel_m_s2)
        )
        + "\n"
    )
    r2 = read_dataset(video, options=ReaderOptions(imu_file=str(plain), imu_time_unit="ms", gyro_unit="deg/s"))
    np.testing.assert_allclose(r2.imu.gyro_rad_s, rec.imu.gyro_rad_s, atol=1e-7)
    bad = tmp_path / "dup.csv"
    bad.write_text("t,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,9.8\n0,0,0,0,0,0,9.8\n")
    with pytest.raises(DatasetError, match="dup.csv: timestamps not strictly increasing"):
        read_dataset(video, options=ReaderOptions(imu_file=str(bad)))
    late = tmp_path / "late.csv"
    late.write_text("t,gx,gy,gz,ax,ay,az\n1000,0,0,0,0,0,9.8\n1001,0,0,0,0,0,9.8\n")
    with pytest.raises(DatasetError, match="do not overlap"):
        read_dataset(video, options=ReaderOptions(imu_file=str(late)))
    with pytest.raises(DatasetError, match="no IMU telemetry inside the video .* pass the IMU log with --imu"):
        read_dataset(video)  # our own video has no IMU track


def test_a_gopro_video_is_read_with_its_own_imu(shared_data):
    """3 s of a real GoPro HERO5 file (GPMF track kept, tests/data): no --imu needed; the
    samples are ~400 Hz rad/s and m/s^2 on the video's clock, the frames its container times."""
    from pathlib import Path

    clip = Path(__file__).parent / "data" / "gopro-karma-3s.mp4"
    rec = read_dataset(clip)
    imu, cam = rec.imu, rec.cameras["cam0"]
    assert imu.t_s.size > 900 and 350 < imu.rate_hz < 450
    assert np.all(np.diff(imu.t_s) > 0)
    g = np.linalg.norm(imu.accel_m_s2, axis=1)
    assert 8.5 < np.median(g) < 11.5  # m/s^2: gravity
    assert np.max(np.abs(imu.gyro_rad_s)) < 5.0  # rad/s, not deg/s: a drone gimbal turns slowly
    assert cam.n_frames == 90 and cam.resolution == (854, 480)
    assert abs(cam.t_s[-1] - cam.t_s[0] - 89 / 29.97) < 0.01 and cam.t_s[0] < 0.1
    assert cam.images.read(45).shape == (480, 854)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "graycal.cli", *map(str, args)], capture_output=True, text=True)


def test_cli_bad_inputs_name_the_file_exit_2_and_write_nothing(tmp_path, rendered):
    rec, truth = rendered
    ds = write_asl_folder(rec, tmp_path / "ds", truth)
    first = sorted((ds / "mav0" / "cam0" / "data").glob("*.png"))[0]
    broken = tmp_path / "broken"
    import shutil

    shutil.copytree(ds, broken)
    (broken / "mav0" / "cam0" / "data" / first.name).write_bytes(b"not a png")
    bag = write_rosbag(rec, tmp_path / "r.bag", 1)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bag.read_bytes()[:1000])
    wrong_target = tmp_path / "t.yaml"
    wrong_target.write_text("target_type: aprilgrid\ntagRows: 6\ntagCols: 6\ntagSize: 0.088\nspacing: 0.3\n")
    shifted = tmp_path / "shifted"
    shutil.copytree(ds, shifted)
    csv = shifted / "mav0" / "imu0" / "data.csv"
    lines = csv.read_text().splitlines()
    csv.write_text(
        "\n".join([lines[0]] + [str(int(l.split(",")[0]) + 10**12) + "," + l.split(",", 1)[1] for l in lines[1:]])
        + "\n"
    )
    cases = [
        ([broken], f"{first.name}: cannot decode the image"),
        ([cut], "cut.bag: cannot read"),
        ([bag, "--imu-topic", "/nope"], "no sensor_msgs/Imu topic '/nope'"),
        ([ds, "--target", wrong_target], "aprilgrid target is missing key(s) tagSpacing"),
        ([shifted], "do not overlap"),
        (
            [bag, "--target", ds / "target.yaml"],
            "target corners",
        ),  # detected (the corner cache goes into --out), then too short: the cache goes too
    ]
    for args, message in cases:
        out = tmp_path / "out"
        r = _cli("calibrate", *args, "--noise", "fixed", "--out", out)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2, (args, r.stderr)
        assert len(lines) == 1 and message in lines[0], (args, r.stderr)
        assert not out.exists() or not any(out.iterdir())
    assert first.read_bytes()[:4] == b"\x89PNG"


def test_a_target_file_that_does_not_match_the_images_is_refused_after_a_few_frames(rendered):
    """Checkerboard images with an AprilGrid target file: 12 probe frames find nothing, so the
    detection stops at once with a message naming the target (instead of minutes of detection)."""
    from graycal.errors import InsufficientDataError
    from graycal.models.target import AprilGrid
    from graycal.targets.detect import probe_target

    rec, _ = rendered
    images = rec.cameras["cam0"].images
    with pytest.raises(InsufficientDataError, match="aprilgrid 6x6 tags.*describes the board"):
        probe_target(AprilGrid(6, 6, 0.088, 0.3), images, min_frames=10)
    probe_target(rec.target, images, min_frames=10)  # the right target is found: no error
