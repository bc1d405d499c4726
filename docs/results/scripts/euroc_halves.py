"""Are the reported 1-sigma honest on real data? The EuRoC recording cut in two halves, each
calibrated with the default pipeline (per camera); the halves' estimates differ by
``d = v_2 - v_1``, and with honest 1-sigma ``z = d / √(σ_1² + σ_2²)`` has an rms of about 1.
Run twice: with the refinement's white-noise 1-sigma (``correlation_window_s=0``) and with the
default, inflated by the residuals' correlation over time (``robust_covariance``).

    python docs/results/scripts/euroc_halves.py ../shared/data/euroc-imu-april [cam0 cam1]

Prints per camera and mode the rms and largest |z| over every calibration parameter (noise
densities excluded: their 1-sigma is the variance components' own) and the worst five.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from graycal.data.corner_files import read_corner_folder  # noqa: E402
from graycal.estimate.batch.refine import RefineOptions  # noqa: E402
from tests.test_euroc import halves, halves_z  # noqa: E402

MODES = {"white-noise 1-sigma": 0.0, "inflated (default)": RefineOptions().correlation_window_s}


def main(root: Path, cameras: list[str]) -> None:
    rec = read_corner_folder(root)
    for cam in cameras:
        for label, window in MODES.items():
            z = halves_z(halves(rec, cam, window), cam)
            a = np.array(list(z.values()))
            worst = sorted(z.items(), key=lambda kv: -abs(kv[1]))[:5]
            print(
                f"{cam}, {label}: {a.size} parameters, rms z {np.sqrt(np.mean(a**2)):.2f}, max |z| {np.abs(a).max():.1f}; "
                + ", ".join(f"{k} {v:+.1f}" for k, v in worst),
                flush=True,
            )


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:] or ["cam0", "cam1"])
