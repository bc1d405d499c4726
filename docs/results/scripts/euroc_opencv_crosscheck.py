"""Cross-check graycal's EuRoC intrinsics and loop closure against OpenCV on the same corners.

Usage::

    graycal calibrate DATASET --camera-model pinhole-radtan --fix line_delay_s --out OUT
    python docs/results/scripts/euroc_opencv_crosscheck.py DATASET OUT/camchain-imucam.yaml

Prints (1) OpenCV's mono calibration of each camera, (2) OpenCV's stereo calibration with the
intrinsics free, with graycal's intrinsics held and with the published ones held, and for each
stereo transform the loop-closing error of graycal's two camera-IMU transforms against it.
"""

from __future__ import annotations

import sys

import cv2
import numpy as np
import yaml

from graycal.data.readers import read_dataset
from graycal.geometry import so3

FLAGS_FREE = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3
CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)


def camera_matrix(p) -> np.ndarray:
    return np.array([[p[0], 0.0, p[2]], [0.0, p[1], p[3]], [0.0, 0.0, 1.0]])


def common_views(rec, max_views: int = 400):
    """Object points and both cameras' pixels of the corners seen by both at one stamp."""
    c0, c1 = rec.cameras["cam0"], rec.cameras["cam1"]
    frame_of_stamp = {int(round(t * 1e6)): k for k, t in enumerate(c1.t_s)}
    obj, uv0, uv1 = [], [], []
    for k, t in enumerate(c0.t_s):
        j = frame_of_stamp.get(int(round(t * 1e6)))
        if j is None:
            continue
        a_id, a_uv, a_p = c0.corners.frame(k)
        b_id, b_uv, b_p = c1.corners.frame(j)
        _, ia, ib = np.intersect1d(a_id, b_id, return_indices=True)
        if len(ia) >= 30:
            obj.append(a_p[ia].astype(np.float32))
            uv0.append(a_uv[ia].astype(np.float32))
            uv1.append(b_uv[ib].astype(np.float32))
    keep = np.linspace(0, len(obj) - 1, min(max_views, len(obj))).astype(int)
    return [obj[i] for i in keep], [uv0[i] for i in keep], [uv1[i] for i in keep]


def loop_error(T_C1_C0_imu: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Angle [deg] and distance [mm] between the IMU-derived and the stereo T_C1_C0."""
    angle = np.rad2deg(np.linalg.norm(so3.log(R.T @ T_C1_C0_imu[:3, :3])))
    return angle, 1e3 * np.linalg.norm(T_C1_C0_imu[:3, 3] - t.ravel())


def main(dataset: str, camchain: str) -> None:
    rec = read_dataset(dataset)
    chain = yaml.safe_load(open(camchain))
    config = yaml.safe_load(open(f"{dataset}/config.yaml"))
    size = tuple(chain["cam0"]["resolution"])
    T = {n: np.array(chain[n]["T_cam_imu"]) for n in ("cam0", "cam1")}
    T_C1_C0_imu = T["cam1"] @ np.linalg.inv(T["cam0"])
    obj, uv0, uv1 = common_views(rec)
    ours = [
        (camera_matrix(chain[n]["intrinsics"]), np.r_[chain[n]["distortion_coeffs"], 0.0]) for n in ("cam0", "cam1")
    ]
    published = [
        (camera_matrix(config[n]["proj_params"]), np.r_[config[n]["dist_params"], 0.0]) for n in ("cam0", "cam1")
    ]
    for n, (K, d), uv in zip(("cam0", "cam1"), ours, (uv0, uv1)):
        rms, K1, *_ = cv2.calibrateCamera(obj, uv, size, K.copy(), d.copy(), flags=FLAGS_FREE, criteria=CRITERIA)
        print(f"{n} mono OpenCV: rms {rms:.3f} px, f {K1[0, 0]:.2f} {K1[1, 1]:.2f}, c {K1[0, 2]:.2f} {K1[1, 2]:.2f}")
    for label, (a, b), flags in (
        ("intrinsics free", ours, FLAGS_FREE),
        ("graycal's intrinsics held", ours, cv2.CALIB_FIX_INTRINSIC),
        ("published intrinsics held", published, cv2.CALIB_FIX_INTRINSIC),
    ):
        out = cv2.stereoCalibrate(
            obj, uv0, uv1, a[0].copy(), a[1].copy(), b[0].copy(), b[1].copy(), size, flags=flags, criteria=CRITERIA
        )
        rms, K0, _, K1, _, R, t = out[:7]
        angle, dist = loop_error(T_C1_C0_imu, R, t)
        print(
            f"stereo, {label}: rms {rms:.3f} px, c0 ({K0[0, 2]:.2f}, {K0[1, 2]:.2f}), c1 ({K1[0, 2]:.2f}, {K1[1, 2]:.2f}); "
            f"loop against it {angle:.3f} deg, {dist:.2f} mm"
        )


if __name__ == "__main__":
    main(*sys.argv[1:3])
