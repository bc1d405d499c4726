"""The initialisation's options (``initialize``; the short start-up filter run's in ``start_window``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEG = np.pi / 180.0


@dataclass(frozen=True)
class InitOptions:
    max_frames: int = 40  # frames given to calibrateCamera
    min_corners: int = 8
    time_search_s: float = 1.0  # ± range of the time-delay search
    ambiguous_delay_ratio: float = (
        1.15  # a second delay candidate whose gyro residual is within this factor is reported
    )
    min_rotation_rms_deg: float = 5.0
    refine_window_s: float = 15.0  # a short filter run over the start refines the guess (0: off)
    # conservative noise for that run (the upper end of MEMS IMUs: too large is safe)
    refine_accel_noise_density: float = 0.2
    refine_gyro_noise_density: float = 0.2 * DEG
    refine_snap_density: float = 300.0  # a loose motion prior: handheld motion can be violent
    fixed: tuple[str, ...] = ()  # blocks held in that run besides the model's default (e.g. line_delay_s)
