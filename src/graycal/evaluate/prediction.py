"""Motion-prediction error of a calibration: a pose-only UKF tracks the rig (predicted by the
IMU through the calibration's IMU model, corrected by the corners) with *every* calibration
block held fixed at the calibration under test. Just before each frame's correction the state
is the IMU's one-step prediction, so the camera update's innovation ``ν = uv_measured -
uv_predicted`` is the prediction error in pixels; a better calibration predicts better (the
reference text reports 3.03 px for Kalibr's against 2.45 px for its own).

Per calibration: RMSE over all corners, and per frame ``sqrt(mean ν²)``; a run whose
innovations blow up (non-finite, or an RMSE above ``diverged_px``) is marked diverged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
from graycal.estimate.state.calibration_blocks import CALIBRATION_BLOCKS
from graycal.models.params import Calibration, NoiseParams


@dataclass(frozen=True)
class PredictionResult:
    label: str
    rmse_px: float
    median_frame_rms_px: float
    t_s: np.ndarray
    frame_rms_px: np.ndarray
    diverged: bool


def prediction_error(
    rec, camera: str, label: str, cal: Calibration, noise: NoiseParams, diverged_px: float = 1000.0
) -> PredictionResult:
    cam = cal.cameras[camera] if camera in cal.cameras else next(iter(cal.cameras.values()))
    with np.errstate(all="ignore"):
        r = run_calibration_filter(
            rec,
            camera,
            cam,
            cal.imu,
            noise,
            FilterOptions(fixed=CALIBRATION_BLOCKS, keep_S=False, gate_probability=None),
        )
        inn = [x.innovation for x in r.records if x.innovation.size]
        per = np.array([np.sqrt(np.mean(v**2)) for v in inn])
        rmse = float(np.sqrt(np.mean(np.concatenate(inn) ** 2))) if inn else float("nan")
    diverged = not np.isfinite(rmse) or rmse > diverged_px
    return PredictionResult(
        label,
        rmse,
        float(np.nanmedian(per)) if per.size else float("nan"),
        np.array([x.t_s for x in r.records if x.innovation.size]),
        per,
        diverged,
    )


def prediction_plot(results: list[PredictionResult]) -> bytes:
    from graycal.report.plots import figure_png, new_figure

    plt, fig, axs = new_figure(size=(8, 3))
    ax = axs[0, 0]
    for res in results:
        if not res.diverged:
            ax.plot(res.t_s, res.frame_rms_px, lw=0.8, label=f"{res.label}: RMSE {res.rmse_px:.2f} px")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("one-step prediction RMS [px]")
    ax.legend(fontsize=8)
    return figure_png(plt, fig)


def load_calibration_file(path, camera: str) -> Calibration:
    """calibration.json, or a Kalibr camchain-imucam.yaml (IMU intrinsics neutral: Kalibr's
    default IMU model has none)."""
    from pathlib import Path

    from graycal.data.calibration_json import read_calibration
    from graycal.data.kalibr_yaml import read_camchain

    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        cams = read_camchain(p)
        return Calibration(cams)
    return read_calibration(p)
