"""Typed diagnostics records: their JSON keys are what calibration.json carries."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from graycal.estimate.diagnostics import FilterDiagnostics, NoiseIdDiagnostics, RefinementDiagnostics
from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate


def test_to_json_gives_plain_values_under_the_field_names():
    d = FilterDiagnostics(
        frames_used=np.int64(3), corners_used=60, corners_gated=0, imu_samples_used=300, reprojection_rms_px=np.float64(0.9),
        nis_mean=1.0, imu_nis_mean=1.1, neg_log_likelihood=-5.0, fixed=["principal_point"],
        motion_prior={"snap_density": 100.0, "angular_snap_density": 100.0}, filter_runtime_s=0.5,
    )  # fmt: skip
    j = d.to_json()
    assert list(j) == [f.name for f in dataclasses.fields(FilterDiagnostics)]
    assert type(j["frames_used"]) is int and type(j["reprojection_rms_px"]) is float
    assert json.loads(json.dumps(j)) == j
    assert j["stage"] == "filter" and j["converged"] is True


def test_filter_run_writes_every_filter_field():
    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=1)
    r = run_calibration_filter(
        rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, FilterOptions(fixed=("principal_point",))
    )
    d = r.calibration.diagnostics
    assert isinstance(d, FilterDiagnostics)
    assert d.frames_used == r.n_frames_used and d.imu_samples_used == len(r.imu_records)
    assert d.filter_runtime_s > 0


def test_record_field_names_do_not_collide():
    """The three records fill one diagnostics dict: a shared name would overwrite silently,
    except the reprojection RMS (the refinement's replaces the filter's on purpose)."""
    names = [
        {f.name for f in dataclasses.fields(c)} for c in (FilterDiagnostics, NoiseIdDiagnostics, RefinementDiagnostics)
    ]
    assert names[0] & names[1] == set() and names[1] & names[2] == set()
    assert names[0] & names[2] == {"reprojection_rms_px"}


def test_every_row_of_the_parameter_table_names_its_unit():
    """The console's and the report's parameter table: each row's name ends with its unit."""
    import re

    from graycal.report.summary import parameter_table
    from graycal.sim.scenario import REFERENCE
    from graycal.sim.simulate import truth_from_scenario

    truth = truth_from_scenario(REFERENCE)
    names = [row[0] for row in parameter_table(truth, truth)]
    assert len(names) == 13 and all(re.search(r"\[[^\]]+\]$", n) for n in names), names
    assert "gyro bias [rad/s]" in names and "accel bias [m/s^2]" in names and "accel scale [-]" in names


def test_the_excitation_figure_has_no_empty_panel_without_an_initialisation_record():
    """A run from --initial has no rotation-rms record: two panels, not a third drawn empty."""
    import cv2

    from graycal.report import plots

    g = np.random.default_rng(0).normal(size=(200, 3))
    widths = [
        cv2.imdecode(np.frombuffer(plots.excitation(g, g, r), np.uint8), cv2.IMREAD_COLOR).shape[1]
        for r in (None, [5.0, 6.0, 7.0])
    ]
    assert abs(widths[0] / widths[1] - 2 / 3) < 0.02, widths
