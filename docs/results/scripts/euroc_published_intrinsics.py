"""Cameras only on the EuRoC corners, twice: intrinsics estimated from the corners, and the
dataset's published principal points and distortion held (focal lengths free). Prints each
run's T_cn_cnm1 against the dataset's T_cam0_cam1 and the corners' RMS.

    python docs/results/scripts/euroc_published_intrinsics.py ../shared/data/euroc-imu-april

The published start is put in place of OpenCV's by wrapping ``cameras_only._start`` (the
cameras-only calibration takes no starting intrinsics of its own).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

import graycal.estimate.cameras_only as cameras_only  # noqa: E402
from graycal.data.corner_files import read_corner_folder  # noqa: E402
from tests.test_euroc import _rot_trans  # noqa: E402


def main(root: Path) -> None:
    cfg = yaml.safe_load((root / "config.yaml").read_text())
    T01 = np.array(cfg["T_cam0_cam1"]["data"], float).reshape(4, 4)
    rec = read_corner_folder(root)
    opencv_start = cameras_only._start

    def published_start(stream, model, options):
        _, poses = opencv_start(stream, model, options)
        c = cfg[stream.name]
        return np.concatenate([c["proj_params"], c["dist_params"]]), poses

    models = {c: "pinhole-radtan" for c in rec.cameras}
    for label, start, opts in (
        ("intrinsics from the corners", opencv_start, cameras_only.CamerasOnlyOptions()),
        (
            "published pp + distortion held",
            published_start,
            cameras_only.CamerasOnlyOptions(fixed=("principal_point", "distortion")),
        ),
    ):
        cameras_only._start = start
        res = cameras_only.calibrate_cameras(rec.cameras, models, opts)
        rot, trans = _rot_trans(res.links[0].T @ T01)
        rms = {c: round(v["reprojection_rms_px"], 3) for c, v in res.per_camera.items()}
        intr = {c: np.round(res.calibration.cameras[c].intrinsics, 2).tolist() for c in res.calibration.cameras}
        print(f"{label}: link vs T_cam0_cam1 {rot:.3f} deg / {trans:.2f} mm; rms {rms}; intrinsics {intr}")
    cameras_only._start = opencv_start


if __name__ == "__main__":
    main(Path(sys.argv[1]))
