"""EuRoC imu_april, both cameras and the IMU in one refinement (docs/results/euroc-joint.md):
the rig's T_cn_cnm1 against the dataset's T_cam0_cam1 and, if given, against a cameras-only
calibration of the same corners (``graycal calibrate-cameras EUROC --camera-model
pinhole-radtan --out CAMS``), each camera's T_cam_imu against EuRoC's published one, the wall
time and the fixed-block tests.

    python docs/results/scripts/euroc_joint.py OUT.json EUROC_FOLDER [CAMS/calibration.json]
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from graycal.data.calibration_json import read_calibration  # noqa: E402
from graycal.data.corner_files import read_corner_folder  # noqa: E402
from graycal.estimate.joint import calibrate_rig  # noqa: E402
from graycal.estimate.pipeline import CalibrateOptions  # noqa: E402
from tests.test_euroc import T_IMU_CAM, _rot_trans  # noqa: E402


def main(out_file: str, root: Path, cameras_only: str | None) -> None:
    rec = read_corner_folder(root)
    T01 = np.array(yaml.safe_load((root / "config.yaml").read_text())["T_cam0_cam1"]["data"]).reshape(4, 4)
    T_pub = {k: np.array(v, float).reshape(4, 4) for k, v in T_IMU_CAM.items()}
    opts = CalibrateOptions(fixed=("line_delay_s",))
    t = time.time()
    runs = calibrate_rig(rec, ["cam0", "cam1"], opts, camera_model="pinhole-radtan")
    out = {"wall_s": time.time() - t}
    for cam, cal, _ in runs:
        d, c = cal.diagnostics, cal.cameras[cam]
        rot, trans = _rot_trans(np.linalg.inv(T_pub[cam]) @ np.linalg.inv(c.T_C_I))
        out[cam] = {
            "rot_deg_vs_published": rot,
            "trans_mm_vs_published": trans,
            "self_check": d["self_check"],
            "intrinsics": c.intrinsics.tolist(),
            "intrinsics_std": cal.camera_std[cam].intrinsics.tolist(),
            "pixel_noise_px": cal.noise.pixel_noise_std_px,
            "timings_s": d["timings_s"],
            "fixed_block_checks": d.get("fixed_block_checks"),
        }
    link = runs[0][1].diagnostics["rig"]["links"][0]
    T = np.array(link["T_cn_cnm1"])  # cam0 points into cam1: the inverse of T_cam0_cam1
    rot, trans = _rot_trans(T @ T01)
    out["link"] = {
        "T": T.tolist(),
        "rot_deg_vs_dataset": rot,
        "trans_mm_vs_dataset": trans,
        "rot_std_deg": np.rad2deg(link["rotation_std_rad"]).tolist(),
        "trans_std_mm": (np.array(link["translation_std_m"]) * 1e3).tolist(),
    }
    if cameras_only:
        T10 = read_calibration(cameras_only).cameras["cam1"].T_C_I
        out["link"]["rot_deg_vs_cameras_only"], out["link"]["trans_mm_vs_cameras_only"] = _rot_trans(
            T @ np.linalg.inv(T10)
        )
        out["cameras_only_vs_dataset"] = _rot_trans(T10 @ T01)
    out["rig"] = {k: v for k, v in runs[0][1].diagnostics["rig"].items() if k != "links"}
    Path(out_file).write_text(json.dumps(out, indent=1, default=float))
    print(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else None)
