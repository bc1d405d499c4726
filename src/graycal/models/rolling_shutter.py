"""Rolling-shutter timing.

An image stamp ``t_cam_s`` (camera clock) refers to row 0. Row ``v`` (the measured, distorted,
continuous pixel row) is exposed at IMU-clock time

    t_imu = t_cam + timeshift_cam_imu + v * line_delay

(``timeshift_cam_imu`` is Kalibr's ``timeshift_cam_imu``: ``t_imu = t_cam + shift``;
``line_delay`` is seconds per row, 41.8e-6 s in the reference scenario, so 960 rows take
40.1 ms).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from graycal.errors import EstimationError


def row_time_s(t_cam_s, v_px, timeshift_cam_imu_s, line_delay_s):
    """IMU-clock time at which row ``v_px`` of the image stamped ``t_cam_s`` was read."""
    return np.asarray(t_cam_s) + timeshift_cam_imu_s + np.asarray(v_px) * line_delay_s


def solve_row_times(
    rows_at_time: Callable[[np.ndarray], np.ndarray],
    t_cam_s: np.ndarray,
    timeshift_cam_imu_s: float,
    line_delay_s: float,
    tol_px: float = 1e-9,
    max_iter: int = 50,
    image_rows: float | None = None,  # only says "a simulation": unconverged points are unseen
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the rolling-shutter fixed point for a set of points (one per entry of ``t_cam_s``).

    A moving point is seen at the row ``v`` where it projects at the time that row is read:

        v = rows_at_time(t_cam + shift + v * line_delay)

    Iterating ``v_{k+1} = rows_at_time(row_time(v_k))`` from the row-0 time is a contraction
    whenever the image-row speed times the line delay is below one row per row (|dv/dt| *
    line_delay < 1), which holds by orders of magnitude for real motion (1000 px/s * 42 us =
    0.04). Under wild motion it need not: a point near the camera's plane, or one that crosses
    the image at tens of thousands of pixels per second (smeared over much of the frame during
    one exposure, which no detector finds), moves by a row or more per row read. With
    ``image_rows`` (a simulation of what a camera sees) a point that has not converged after
    ``max_iter`` iterations is returned as NaN, unseen; without it, that is an error. Returns
    the rows and their IMU-clock times.
    """
    t_cam_s = np.asarray(t_cam_s, dtype=float)
    v = np.asarray(rows_at_time(row_time_s(t_cam_s, 0.0, timeshift_cam_imu_s, 0.0)), dtype=float)
    if line_delay_s == 0.0:
        return v, row_time_s(t_cam_s, v, timeshift_cam_imu_s, 0.0)
    for _ in range(max_iter):
        t = row_time_s(t_cam_s, v, timeshift_cam_imu_s, line_delay_s)
        v_new = np.asarray(rows_at_time(t), dtype=float)
        moving = np.abs(v_new - v) >= tol_px  # NaN rows (not projectable) do not count
        v = v_new
        if not moving.any():
            return v, row_time_s(t_cam_s, v, timeshift_cam_imu_s, line_delay_s)
    if image_rows is None:
        raise EstimationError(f"rolling-shutter row times did not converge in {max_iter} iterations")
    v = np.where(moving, np.nan, v)
    return v, row_time_s(t_cam_s, v, timeshift_cam_imu_s, line_delay_s)
