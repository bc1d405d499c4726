"""Pick the reader for a dataset path (each reader returns the same :class:`Recording`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from graycal.data.recording import Recording
from graycal.errors import DatasetError

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".insv")


@dataclass(frozen=True)
class ReaderOptions:
    """What some formats need beyond the path: bag topics, a phone video's IMU log and units."""

    camera_topics: tuple[str, ...] | None = None
    imu_topic: str | None = None
    imu_file: str | None = None
    frame_times: str | None = None
    imu_time_unit: str = "s"
    gyro_unit: str = "rad/s"
    accel_unit: str = "m/s2"


def read_dataset(
    path: str | Path,
    target_file: str | Path | None = None,
    options: ReaderOptions = ReaderOptions(),
    require_imu: bool = True,
) -> Recording:
    """ASL/EuRoC folder (``mav0/``), Kalibr's bag-creator folder (``imu0.csv`` + ``camN/<ns>.png``),
    per-frame corner files (``imu0.csv`` + ``camN/<ts>.csv``),
    a ROS1/ROS2 bag, or a video file with ``options.imu_file``. A camera whose resolution the
    format does not state gets it from its first decodable image. ``require_imu=False``: an
    ASL folder may have no ``imu0`` (cameras only)."""
    return with_image_resolution(_read_any(path, target_file, options, require_imu))


def with_image_resolution(rec: Recording) -> Recording:
    """``rec`` with every camera that has images but no resolution given the first image's size."""
    from dataclasses import replace

    cams = dict(rec.cameras)
    changed = False
    for name, cam in cams.items():
        if cam.resolution is None and cam.images is not None and len(cam.images):
            res = cam.images.first_resolution()
            if res is not None:
                cams[name] = replace(cam, resolution=res)
                changed = True
    return replace(rec, cameras=cams) if changed else rec


def _read_any(
    path: str | Path, target_file: str | Path | None, options: ReaderOptions, require_imu: bool = True
) -> Recording:
    from graycal.data.asl_folder import read_asl_folder
    from graycal.data.corner_files import is_corner_folder, read_corner_folder
    from graycal.data.rosbag import is_rosbag, read_rosbag

    p = Path(path)
    if not p.exists():
        raise DatasetError(p, "dataset not found")
    if is_rosbag(p):
        return read_rosbag(
            p, target_file, list(options.camera_topics) if options.camera_topics else None, options.imu_topic
        )
    if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:  # without --imu: the IMU track inside it
        from graycal.data.phone import read_phone_recording

        return read_phone_recording(
            p,
            options.imu_file,
            target_file,
            options.frame_times,
            options.imu_time_unit,
            options.gyro_unit,
            options.accel_unit,
        )
    if not p.is_dir():
        raise DatasetError(p, "not a dataset: expected a folder (mav0/ or corner files), a ROS bag, or a video file")
    if (p / "mav0").is_dir():
        return read_asl_folder(p, target_file, require_imu)
    from graycal.data.kalibr_folder import is_kalibr_folder, read_kalibr_folder

    if is_kalibr_folder(p):  # Kalibr's bag-creator layout: imu0.csv, camN/<ns>.png
        return read_kalibr_folder(p, target_file)
    if is_corner_folder(p):
        return read_corner_folder(p)
    raise DatasetError(
        p,
        "not a dataset folder: expected mav0/ (ASL/EuRoC), a ROS2 bag (metadata.yaml), or imu0.csv with cam0/<ts>.png images (Kalibr's bag-creator folder) or cam0/<ts>.csv corner files",
    )
