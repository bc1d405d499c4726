"""Batch refinement (spline trajectory, IMU samples as measurements) on simulated data."""

import numpy as np
import pytest

from graycal.errors import InputError
from graycal.estimate.batch.problem import RefineProblem, knots_for_rate
from graycal.estimate.filter.calib_filter import FilterOptions, run_calibration_filter
from graycal.estimate.options import NoiseOptions
from graycal.estimate.pipeline import CalibrateOptions, calibrate_camera_from_initial
from graycal.geometry import so3
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate
from tests.golden import file_diagnostics
from tests.test_calib_filter import error_ratios, perturbed_start


@pytest.fixture(scope="module")
def refined():
    rec, truth = simulate(REFERENCE, seed=11)
    start = perturbed_start(truth, np.random.default_rng(5))
    return truth, calibrate_camera_from_initial(rec, start, CalibrateOptions(noise=NoiseOptions.fixed(truth.noise)))


@pytest.mark.slow
def test_refinement_is_consistent_and_every_parameter_within_3_sigma(refined):
    """60 s of the reference scenario from a perturbed start: unlike the filter (whose
    accelerometer-side estimates are only within 4 sigma, test_calib_filter), every refined
    parameter, the accelerometer's included, is within 3 of its Gauss-Newton sigma."""
    truth, run = refined
    cal, filt = run.calibration, run.filter
    d = file_diagnostics(cal)
    assert d["stages"] == ["filter", "refinement"]
    assert 0.97 < d["refine_chi2_per_dof"] < 1.03  # whitened residuals: model and noise agree with the data
    assert (
        0.45 < d["refine_imu_chi2_per_sample"] < 0.7
    )  # 1 minus the share the spline absorbs (50 knots/s, 100-Hz IMU: 0.57)
    assert d["reprojection_rms_px"] < 1.05
    for name, r in error_ratios(cal, truth).items():
        assert np.all(r < 3.0), (name, r)
    factors = d["refine_sigma_inflation"]["factors"]
    assert max(factors.values()) < 1.3  # white simulated errors: little or no correlation inflation
    s, sf = cal.camera_std["cam0"], filt.calibration.camera_std["cam0"]
    ratio = s.translation_m / sf.translation_m  # sigma of the filter's size (same data, same prior)
    assert np.all((0.8 < ratio) & (ratio < 1.25 * factors["t_C_I"])), ratio
    assert np.isnan(s.intrinsics[1]) and np.isnan(s.intrinsics[2])  # principal point held fixed
    assert cal.noise == filt.calibration.noise


@pytest.mark.slow
def test_the_residual_records_are_the_fit_the_console_reports(refined):
    """``RefineResiduals`` undo the whitening: the kept corners' RMS is the console's
    reprojection RMS, the IMU residuals' mean squares over their weights are the refinement's
    chi2 per axis, and on white simulated noise every axis is centred and inside its weights."""
    truth, run = refined
    d, res = file_diagnostics(run.calibration), run.residuals
    corners = res.corners["cam0"]
    assert corners.rms_px == pytest.approx(d["reprojection_rms_px"], rel=1e-12)
    assert corners.n_rejected == d["refine_corners_rejected"]
    m = res.imu
    assert np.mean((m.gyro_rad_s / m.gyro_sigma_rad_s) ** 2) == pytest.approx(d["refine_gyro_chi2_per_axis"], 1e-12)
    assert np.mean((m.accel_m_s2 / m.accel_sigma_m_s2) ** 2) == pytest.approx(d["refine_accel_chi2_per_axis"], 1e-12)
    # the final weights are the noise the calibration reports (sigma = density * sqrt(rate))
    rate = 1.0 / np.median(np.diff(m.t_s))
    assert m.gyro_sigma_rad_s == pytest.approx(run.calibration.noise.gyro_noise_density * np.sqrt(rate), rel=1e-9)
    for r, sigma in ((m.gyro_rad_s, m.gyro_sigma_rad_s), (m.accel_m_s2, m.accel_sigma_m_s2)):
        assert np.all(np.abs(r.mean(axis=0)) < 5 * sigma / np.sqrt(r.shape[0]))
        assert np.all(np.sqrt(np.mean(r**2, axis=0)) < sigma)  # the spline absorbs a share


def test_refinement_jacobian_matches_central_differences():
    rec, truth = simulate(REFERENCE.replace(duration_s=4.0), seed=2)
    filt = run_calibration_filter(
        rec,
        "cam0",
        truth.cameras["cam0"],
        truth.imu,
        truth.noise,
        FilterOptions(fixed=("principal_point",), keep_S=False),
    )
    prob = RefineProblem(rec, {"cam0": filt}, truth.noise, None, 20.0)
    rng = np.random.default_rng(0)
    z = rng.normal(0.0, 1e-5, prob.n_motion + prob.nc)
    J = prob.jacobian(z).tocsr()
    cols = list(rng.choice(prob.n_motion, 12, replace=False)) + list(prob.n_motion + np.arange(prob.nc))
    for col in cols:
        step = 1e-6 if col < prob.n_motion else 10 * prob.fd_step[col - prob.n_motion]
        e = np.zeros_like(z)
        e[col] = step
        num = (prob.residuals(z + e) - prob.residuals(z - e)) / (2 * step)
        assert np.max(np.abs(J[:, [col]].toarray().ravel() - num)) < 2e-3 * max(1.0, np.max(np.abs(num))), col


def test_knot_density_defaults_to_half_the_imu_rate_and_is_bounded_by_it():
    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=2)
    filt = run_calibration_filter(
        rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, FilterOptions(keep_S=False)
    )
    assert RefineProblem(rec, {"cam0": filt}, truth.noise, None, None).knots_per_second == 50.0  # 100-Hz IMU
    assert knots_for_rate(800.0) == 100.0
    with pytest.raises(InputError, match="more than half the IMU rate"):
        RefineProblem(rec, {"cam0": filt}, truth.noise, None, 60.0)


@pytest.mark.parametrize("family,seed", [("reference", 0), ("gentle", 3)])
def test_analytic_calibration_columns_match_central_differences(family, seed):
    """Every calibration column (extrinsics, intrinsics, time delay, line delay, IMU triads,
    gravity direction) against central differences of the residuals, away from the expansion
    point (dz of 1e-2 in every tangent, where the manifold blocks' J_r matters)."""
    from graycal.sim.families import draw_scenario

    sc = draw_scenario(family, seed).replace(duration_s=4.0)
    rec, truth = simulate(sc, seed=seed)
    tc = truth.cameras["cam0"]
    filt = run_calibration_filter(rec, "cam0", tc, truth.imu, truth.noise, FilterOptions(keep_S=False))
    prob = RefineProblem(rec, {"cam0": filt}, truth.noise, None, None)
    assert ("cam0", "line_delay_s") in prob.cal_layout and ("cam0", "principal_point") in prob.cal_layout
    rng = np.random.default_rng(1)
    z = np.r_[
        rng.normal(0.0, 1e-4, prob.n_motion),
        1e-2 * rng.choice([-1.0, 1.0], prob.nc) * np.maximum(prob.fd_step * 1e3, 1e-9),
    ]
    J = prob.jacobian(z).tocsr().tocsc()
    for k in range(prob.nc):
        col = prob.n_motion + k
        step = 10 * prob.fd_step[k]
        e = np.zeros_like(z)
        e[col] = step
        num = (prob.residuals(z + e) - prob.residuals(z - e)) / (2 * step)
        ana = J[:, [col]].toarray().ravel()
        scale = max(np.max(np.abs(num)), 1e-12)
        assert np.max(np.abs(ana - num)) < 1e-4 * scale, (prob.cal_layout.names(), k, np.max(np.abs(ana - num)) / scale)


@pytest.mark.parametrize("family,seed", [("gentle", 3), ("vigorous", 2)])
def test_compiled_corner_kernels_equal_their_numpy_twin(family, seed, monkeypatch):
    """The corners' residuals, motion derivatives, spline weights and calibration columns from
    the compiled loops (``corner_kernels``, with the Brown models' ``project_brown``) against the
    numpy expressions they replace, away from the expansion point; pinhole-radtan (gentle 3)
    and pinhole-radial (vigorous 2), both with a rolling shutter."""
    import graycal.estimate.batch.corner_set as cs
    from graycal.sim.families import draw_scenario

    if not cs.HAVE_NUMBA:
        pytest.skip("numba not installed: only the numpy twin exists")
    sc = draw_scenario(family, seed).replace(duration_s=3.0)
    rec, truth = simulate(sc, seed=seed)
    tc = truth.cameras["cam0"]
    filt = run_calibration_filter(rec, "cam0", tc, truth.imu, truth.noise, FilterOptions(keep_S=False))
    prob = RefineProblem(rec, {"cam0": filt}, truth.noise, None, None)
    rng = np.random.default_rng(2)
    z = np.r_[
        rng.normal(0.0, 1e-4, prob.n_motion),
        1e-2 * rng.choice([-1.0, 1.0], prob.nc) * np.maximum(prob.fd_step * 1e3, 1e-9),
    ]
    s = prob.sets[0]
    s.corner_keep[::7] = 0.0  # dropped corners: zero rows in both
    c_r, c_p, vals = prob.split(z)
    view = prob.camera_view(vals, "cam0")
    tmap = {"R_C_I": prob._tangent_map(z[prob.n_motion :])[("cam0", "R_C_I")]}

    def evaluate():
        res, V, (i, w), at = s.residuals(c_r, c_p, view, local=True)
        return [res, V, i, w, s.calibration_columns(view, tmap, at), s.residuals(c_r, c_p, view)]

    compiled = evaluate()
    monkeypatch.setattr(cs, "HAVE_NUMBA", False)
    twin = evaluate()
    assert tc.camera_model == {"gentle": "pinhole-radtan", "vigorous": "pinhole-radial"}[family] and tc.line_delay_s > 0
    for a, b in zip(compiled, twin):
        assert a.shape == b.shape
        assert np.max(np.abs(a - b)) <= 1e-9 * max(1.0, float(np.max(np.abs(b))))


@pytest.mark.parametrize("shutter", ["rolling", "global"])
def test_banded_normal_equations_equal_the_sparse_products(shutter):
    """The block Jacobian's directly assembled ``Jᵀ W J`` and ``Jᵀ W f`` (band + border) against
    the same products of its sparse matrix, with and without robust weights, and the VCE traces
    from the selected inverse (``selected_inverse.exact_traces``) against dense ``tr(A⁻¹ J_kᵀ J_k)``. With a global shutter (line delay held
    at 0) a frame's corners share their spline weights and are summed before they are written."""
    from scipy import sparse

    from graycal.estimate.batch.selected_inverse import exact_traces
    from graycal.estimate.batch.sparse_lm import factorise, robust_weights
    from graycal.sim.scenario import scenario_from_dict

    gs = shutter == "global"
    sc = (
        scenario_from_dict({"duration_s": 4.0, "camera": {"line_delay_s": 0.0}})
        if gs
        else REFERENCE.replace(duration_s=4.0)
    )
    rec, truth = simulate(sc, seed=3)
    opts = FilterOptions(keep_S=False, fixed=("line_delay_s",) if gs else ())
    filt = run_calibration_filter(rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, opts)
    prob = RefineProblem(rec, {"cam0": filt}, truth.noise, None, None)
    rng = np.random.default_rng(2)
    z = rng.normal(0.0, 1e-4, prob.n_motion + prob.nc)
    BJ = prob.jacobian(z)
    J = BJ.tocsr()
    corners = BJ.groups["corners"][0]
    distinct = len(np.unique(corners.w, axis=0))
    assert (distinct < corners.w.shape[0] / 5) == gs  # a frame's corners share one time only with a global shutter
    f = prob.residuals(z)
    for w in (None, robust_weights(f, "cauchy", 3.0)):
        A, g = BJ.normal_equations(f, w)
        Wd = np.ones_like(f) if w is None else w
        A_ref = (J.T @ J.multiply(Wd[:, None])).toarray()
        np.testing.assert_allclose(A.to_sparse().toarray(), A_ref, rtol=1e-10, atol=1e-9 * np.abs(A_ref).max())
        np.testing.assert_allclose(g, J.T @ (Wd * f), rtol=1e-10, atol=1e-9 * np.abs(g).max())
        x = rng.normal(size=A.shape[0])
        np.testing.assert_allclose(A @ x, A_ref @ x, rtol=1e-9, atol=1e-9 * np.abs(A_ref @ x).max())
    mask = np.ones(corners.w.shape[0])
    mask[::5] = 0.0  # dropped corners: skipped by the kernels, not copied (f need not be zero on them)
    BJm = BJ.reweighted({}, {"corners": mask})
    Jd = BJm.tocsr()
    A, g = BJm.normal_equations(f)
    A_ref = (Jd.T @ Jd).toarray()
    np.testing.assert_allclose(A.to_sparse().toarray(), A_ref, rtol=1e-10, atol=1e-9 * np.abs(A_ref).max())
    np.testing.assert_allclose(g, Jd.T @ f, rtol=1e-10, atol=1e-9 * np.abs(g).max())
    A, _ = BJ.normal_equations(f)
    factor = factorise(A, diagonal=np.r_[np.full(A.m, 1e-6), np.zeros(prob.nc)])
    ours = exact_traces(BJ.group_systems(f), factor)
    A_inv = np.linalg.inv((A.to_sparse() + sparse.diags(np.r_[np.full(A.m, 1e-6), np.zeros(prob.nc)])).toarray())
    rows = prob.group_rows()
    assert set(ours) == set(rows) == {"corners", "gyro", "accel"}
    for k in ours:
        Jk = J[rows[k]].toarray()
        assert ours[k] == pytest.approx(float(np.sum((Jk @ A_inv) * Jk)), rel=1e-8)


def test_a_reweighting_pass_starts_from_the_reweighted_jacobian_equal_to_a_fresh_one():
    """``refine._reweighted_start``: new corner and IMU weights, corners dropped and dropped
    ones re-admitted, twice in a row, at the same point: the Jacobian the problem evaluates
    afresh."""
    from types import SimpleNamespace

    from graycal.estimate.batch.refine import _reweighted_start

    rec, truth = simulate(REFERENCE.replace(duration_s=4.0), seed=4)
    filt = run_calibration_filter(
        rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, FilterOptions(keep_S=False)
    )
    prob = RefineProblem(rec, {"cam0": filt}, truth.noise, None, None)
    z = np.random.default_rng(3).normal(0.0, 1e-4, prob.n_motion + prob.nc)
    (s,) = prob.sets
    s.corner_keep[::7] = 0.0
    J = prob.jacobian(z)
    for drop, factor, step in ((slice(1, None, 11), 0.37, {"gyro": 0.2, "accel": 3.0}), (slice(2, None, 5), 1.9, {})):
        keep = np.ones_like(s.corner_keep)
        keep[drop] = 0.0  # others dropped, the ones dropped before re-admitted
        J = _reweighted_start(prob, SimpleNamespace(jacobian=J), [factor * s.sigma_px], [keep], step)
        s.sigma_px, s.corner_keep = factor * s.sigma_px, keep
        prob.sigma_g, prob.sigma_a = prob.sigma_g * step.get("gyro", 1.0), prob.sigma_a * step.get("accel", 1.0)
        fresh = prob.jacobian(z).tocsr()
        assert abs(J.tocsr() - fresh).max() <= 1e-12 * abs(fresh).max()


def test_a_short_first_solve_reaches_the_same_reweighted_solution_in_fewer_iterations():
    """``RefineOptions.first_iterations``: with variance components and outlier passes after it,
    the first solve (at the start's weights, here pixel noise 3x too large and IMU densities
    2x too small) stops after 2 steps; the passes and the last full solve must land on the
    converged first solve's answer: every parameter within 0.02 sigma, the same noise."""
    from dataclasses import replace

    from graycal.estimate.batch.refine import RefineOptions, refine

    rec, truth = simulate(REFERENCE.replace(duration_s=12.0), seed=8)
    start = perturbed_start(truth, np.random.default_rng(2))
    noise = replace(
        truth.noise,
        pixel_noise_std_px=3.0 * truth.noise.pixel_noise_std_px,
        gyro_noise_density=0.5 * truth.noise.gyro_noise_density,
        accel_noise_density=0.5 * truth.noise.accel_noise_density,
    )
    filt = run_calibration_filter(rec, "cam0", start.cameras["cam0"], start.imu, noise, FilterOptions(keep_S=False))
    runs = {
        k: refine(rec, "cam0", filt, noise, start.cameras["cam0"], RefineOptions(first_iterations=k)) for k in (2, 20)
    }
    short, full = runs[2], runs[20]
    assert short.iterations < full.iterations
    a, b, s = short.calibration.cameras["cam0"], full.calibration.cameras["cam0"], full.calibration.camera_std["cam0"]
    assert np.all(np.abs(so3.boxminus(a.R_C_I, b.R_C_I)) < 0.02 * s.rotation_rad)
    assert np.all(np.abs(a.t_C_I - b.t_C_I) < 0.02 * s.translation_m)
    assert abs(a.timeshift_cam_imu_s - b.timeshift_cam_imu_s) < 0.02 * s.timeshift_cam_imu_s
    fin = np.isfinite(s.intrinsics)
    assert np.all(np.abs(a.intrinsics - b.intrinsics)[fin] < 0.02 * s.intrinsics[fin])
    assert np.all(np.abs(a.distortion - b.distortion) < 0.02 * s.distortion)
    for sensor in ("gyroscope", "accelerometer"):
        for part in ("scale", "misalignment", "bias"):
            d = getattr(getattr(short.calibration.imu, sensor), part) - getattr(
                getattr(full.calibration.imu, sensor), part
            )
            assert np.all(np.abs(d) < 0.02 * getattr(getattr(full.calibration.imu_std, sensor), part)), (sensor, part)
    for k in ("pixel_noise_std_px", "gyro_noise_density", "accel_noise_density"):
        assert getattr(short.noise, k) == pytest.approx(getattr(full.noise, k), rel=1e-3), k
    assert short.noise.pixel_noise_std_px == pytest.approx(truth.noise.pixel_noise_std_px, rel=0.1)


def test_fixed_block_test_borders_the_solution_factor_and_chunked_jacobian_is_the_one_piece_one(monkeypatch):
    """``fixed_check``: the score test of the blocks held fixed (line delay, principal point),
    computed by bordering the information's own factor with the blocks' columns ``F``, equals
    the dense computation with the extended information ``[J F]ᵀ [J F]`` (statistic, preferred
    value, shift of the extrinsics and delay); and the Jacobian evaluated 97 corners at a time
    (``CornerSet.local_jacobian``) is the one-piece one."""
    from graycal.estimate.batch import corner_set
    from graycal.estimate.batch.fixed_check import _fixed_columns, fixed_block_tests
    from graycal.estimate.batch.problem import block_key
    from graycal.estimate.batch.refine import _information_factor
    from graycal.sim.scenario import scenario_from_dict

    rec, truth = simulate(scenario_from_dict({"duration_s": 4.0, "camera": {"line_delay_s": 0.0}}), seed=3)
    opts = FilterOptions(keep_S=False, fixed=("line_delay_s", "principal_point"))
    filt = run_calibration_filter(rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, opts)
    prob = RefineProblem(rec, {"cam0": filt}, truth.noise, None, None)
    z = np.random.default_rng(2).normal(0.0, 1e-4, prob.n_motion + prob.nc)
    J = prob.jacobian(z)
    monkeypatch.setattr(corner_set, "CORNER_CHUNK", 97)
    assert prob.sets[0].uv.shape[0] > 5 * 97
    whole, chunked = J.groups["corners"][0], prob.jacobian(z).groups["corners"][0]
    for name in ("start", "w", "V_all", "Jc_all"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name))
    f = prob.residuals(z)
    A, _ = J.normal_equations(f)
    tests = fixed_block_tests(prob, z, f, J, _information_factor(A))
    F, where = _fixed_columns(prob, z, J.n_rows)
    assert [(t.camera, t.block) for t in tests] == [(c, b) for c, b, *_ in where]
    assert {t.block for t in tests} == {"line_delay_s", "principal_point"}
    JF = np.hstack([J.tocsr().toarray(), F])
    n = J.shape[1]
    ridge = np.r_[np.full(A.m, 1e-9 * float(np.mean(A.ab[-1]))), np.zeros(JF.shape[1] - A.m)]
    cov = np.linalg.inv(JF.T @ JF + np.diag(ridge))
    g = JF.T @ f
    for t, (cam, block, j, size, _) in zip(tests, where):
        idx = n + np.arange(j, j + size)
        C, gf = cov[np.ix_(idx, idx)], g[idx]
        assert t.chi2 == pytest.approx(float(gf @ C @ gf), rel=1e-6)
        np.testing.assert_allclose(t.preferred, np.asarray(t.value) - C @ gf, rtol=1e-6, atol=1e-12)
        d_e = -cov[np.ix_(J.n_motion + np.arange(prob.nc), idx)] @ gf
        for shift, name, scale in (("translation_mm", "t_C_I", 1e3), ("timeshift_ms", "timeshift_cam_imu_s", 1e3)):
            ref = scale * np.max(np.abs(d_e[prob.cal_layout.tangent_slice(block_key(cam, name))]))
            assert t.shift[shift] == pytest.approx(ref, rel=1e-5, abs=1e-12)
