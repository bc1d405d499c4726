"""The bias random walk from residuals (estimate.random_walk): calibrated 1-sigma and bound on
series with a known walk, silence on white noise, and the files' sources in a real run."""

import dataclasses as dc
import os

import numpy as np
import pytest

from graycal.estimate.batch.walk_absorption import walk_covariance, window_bins
from graycal.estimate.pipeline import CalibrateOptions, calibrate_camera
from graycal.estimate.random_walk import MIN_WINDOWS, bias_random_walk
from graycal.models.params import RandomWalkPrior
from graycal.report.summary import random_walk_line
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
from graycal.workflow import with_random_walks

RATE_HZ, SPAN_S = 100.0, 60.0


def _residuals(walk: float, seed: int, sigma: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """White noise of ``sigma`` per sample plus a random walk of density ``walk``, with its
    mean taken out (what a constant bias in the fit leaves)."""
    rng = np.random.default_rng(seed)
    n = int(RATE_HZ * SPAN_S)
    r = rng.normal(0.0, sigma, (n, 3)) + np.cumsum(rng.normal(0.0, walk / np.sqrt(RATE_HZ), (n, 3)), axis=0)
    return np.arange(n) / RATE_HZ, r - r.mean(axis=0)


def test_a_walk_well_above_the_noise_is_found_with_a_1_sigma_that_holds():
    """20 draws of a walk of 0.1 (an accelerometer at 1 m/s² per sample): every one carried,
    the errors over their 1-sigma centred with unit spread, the true value under the 95 % bound
    in at least 17 of them."""
    z, under = [], 0
    for seed in range(20):
        e = bias_random_walk("accel", *_residuals(0.1, seed))
        assert e.carried and e.windows == 30  # a thirtieth of the span (walk_absorption.default_window_s)
        z.append((e.value - 0.1) / e.std)
        under += e.upper_95 >= 0.1
    assert abs(np.mean(z)) < 0.5 and 0.7 < np.std(z) < 1.4, z
    assert under >= 17


def test_white_noise_carries_no_walk_and_the_bound_covers_a_weak_one():
    """White noise alone: no draw carried. A walk near the detection limit (0.01): the 95 %
    bound above it in at least 36 of 40 draws."""
    assert not any(bias_random_walk("gyro", *_residuals(0.0, seed)).carried for seed in range(20))
    covered = sum(bias_random_walk("accel", *_residuals(0.01, 100 + s)).upper_95 >= 0.01 for s in range(40))
    assert covered >= 36


def test_the_white_part_is_free_so_a_share_taken_by_the_fit_is_not_a_walk():
    """The fit takes a share of the white noise (the residuals are smaller than the noise and
    not white at short lags): a moving average over 0.1 s stands in for that, and no walk is found."""
    t, r = _residuals(0.0, 7)
    kernel = np.ones(10) / 10.0
    smooth = np.stack([np.convolve(r[:, a], kernel, mode="same") for a in range(3)], axis=1)
    e = bias_random_walk("accel", t, r - smooth)
    assert not e.carried


def test_too_short_a_recording_says_nothing():
    t, r = _residuals(0.1, 0)
    keep = t < MIN_WINDOWS - 2  # 1-s windows there
    e = bias_random_walk("accel", t[keep], r[keep])
    assert not e.carried and e.upper_95 == np.inf and e.value == 0.0


@pytest.mark.parametrize("sensor", ["accel", "gyro"])
def test_the_estimate_has_the_sensors_units(sensor):
    """Scaling the residuals by 1e-3 scales the estimate, its 1-sigma and its bound by 1e-3."""
    t, r = _residuals(0.1, 3)
    a, b = bias_random_walk(sensor, t, r), bias_random_walk(sensor, t, 1e-3 * r)
    assert b.value == pytest.approx(1e-3 * a.value, rel=1e-3)
    assert b.std == pytest.approx(1e-3 * a.std, rel=1e-2)
    assert b.upper_95 == pytest.approx(1e-3 * a.upper_95, rel=1e-3)


def test_with_nothing_fitted_the_walk_covariance_is_window_averaged_brownian_motion():
    """``walk_covariance`` with ``P = I``: ``Cov(A_i, A_j) = a_i + W/2`` and ``Var A_i = a_i + W/3``;
    white noise's window means independent with variance ``1/n_i``."""
    t = np.arange(int(RATE_HZ * SPAN_S)) / RATE_HZ
    S, white = walk_covariance(t, 1.0)
    _, a, counts = window_bins(t, 1.0)
    K = np.minimum.outer(a, a) + 0.5
    K[np.diag_indices_from(K)] = a + 1.0 / 3.0
    for axis in range(3):
        np.testing.assert_allclose(S[axis], K, atol=0.01)
        np.testing.assert_allclose(white[axis], np.diag(1.0 / counts), atol=1e-15)


@pytest.fixture(scope="module")
def walked():
    """40 s of the reference scenario whose gyro bias wanders by 3e-3 rad/s²/√Hz (0.019 rad/s
    over the recording), calibrated with the defaults; and the same without the wander."""
    sc = REFERENCE.replace(duration_s=40.0)
    runs = {}
    for walk in (0.0, 3e-3):
        imu = dc.replace(sc.imu, gyro_random_walk=walk)
        rec, _ = simulate(sc.replace(imu=imu), seed=4)
        runs[walk] = calibrate_camera(rec, CalibrateOptions())
    return runs


def test_a_gyro_walk_the_fit_partly_follows_is_estimated_within_its_sigma(walked):
    """The trajectory follows part of a gyro walk (the camera pins the orientation only
    loosely): with that share modelled the estimate is within 3 sigma of the truth; the
    accelerometer, which has none, carries none; without the wander neither is carried and the
    files get the stated prior."""
    d = walked[3e-3].calibration.diagnostics.random_walk_estimates
    g = d["gyro"]
    assert g.carried and abs(g.value - 3e-3) < 3 * g.std, g
    assert not d["accel"].carried
    quiet = walked[0.0].calibration
    assert not any(w.carried for w in quiet.diagnostics.random_walk_estimates.values())
    assert quiet.noise.gyro_random_walk == 0.0  # not estimated: the writers state the prior
    rw = with_random_walks(quiet, RandomWalkPrior()).diagnostics.random_walks
    assert rw.source.startswith("stated prior") and "the recording carries neither" in rw.source
    assert rw.gyro_random_walk == RandomWalkPrior().gyro_random_walk
    loud = with_random_walks(walked[3e-3].calibration, RandomWalkPrior()).diagnostics.random_walks
    assert loud.gyro_source.startswith("estimated") and loud.accel_source.startswith("stated prior")
    assert loud.gyro_random_walk == g.value
    line = random_walk_line(walked[3e-3].calibration.diagnostics.random_walk_estimates)
    assert f"gyro {g.value:.3g} +- " in line and "accel not carried, below" in line


def test_the_probes_in_a_forked_process_give_the_probes_run_here(monkeypatch):
    """``WalkCovarianceJob``: the forked child's covariances are the in-process ones, to the bit;
    a job whose result is never asked for is reaped."""
    import graycal.estimate.batch.refine as refine_module
    from graycal.estimate.batch.walk_absorption import WalkCovarianceJob

    seen = []

    def recording_job(prob, jac, factor, background=True):
        seen.append((prob, jac, factor))
        return WalkCovarianceJob(prob, jac, factor, background)

    monkeypatch.setattr(refine_module, "WalkCovarianceJob", recording_job)
    rec, _ = simulate(REFERENCE.replace(duration_s=20.0), seed=2)
    calibrate_camera(rec, CalibrateOptions(jobs=1))
    prob, jac, factor = seen[-1]
    here = WalkCovarianceJob(prob, jac, factor, background=False).result()
    there = WalkCovarianceJob(prob, jac, factor, background=True).result()
    for sensor in ("gyro", "accel"):
        np.testing.assert_array_equal(here.windows[sensor], there.windows[sensor])
        np.testing.assert_array_equal(here.white[sensor], there.white[sensor])
    abandoned = WalkCovarianceJob(prob, jac, factor, background=True)
    pid = abandoned._pid
    del abandoned  # never asked for: the child is stopped and reaped
    if pid is not None:  # None on one core: nothing was forked
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, 0)


def test_a_recording_too_short_to_bound_the_walk_says_so_plainly(walked):
    """No bound (too few windows, ``inf``): the files' source states the prior without a bound."""
    cal = walked[0.0].calibration
    found = {k: dc.replace(v, upper_95=float("inf")) for k, v in cal.diagnostics.random_walk_estimates.items()}
    short = dc.replace(cal, diagnostics=dc.replace(cal.diagnostics, random_walk_estimates=found))
    rw = with_random_walks(short, RandomWalkPrior()).diagnostics.random_walks
    assert rw.gyro_source == "stated prior (--gyro-random-walk), the recording does not carry it"
    assert "inf" not in random_walk_line(found)
