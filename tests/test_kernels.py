"""Each compiled kernel against its plain-numpy twin on random inputs (so a mismatch points at
one kernel, not at a whole filter run)."""

from __future__ import annotations

import numpy as np
import pytest

from graycal.estimate.filter import calib_model, kernels
from graycal.estimate.filter.calib_filter import FilterOptions, _setup
from graycal.estimate.filter.compiled_path import Stepper
from graycal.estimate.state.layout import SigmaPoints
from graycal.geometry import so3
from graycal.models.imu import imu_measurement, specific_force
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import simulate

pytestmark = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed: only the numpy path exists")


@pytest.fixture(scope="module")
def run():
    rec, truth = simulate(REFERENCE.replace(duration_s=3.0), seed=4)
    opts = FilterOptions(fixed=("principal_point",), keep_S=False)
    return rec, _setup(rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, opts)


def _random_state(run, rng, scale=0.05):
    """The run's start moved by a random tangent step, and a random SPD covariance."""
    L = run.layout
    x = L.boxplus(run.stepper.x[None, :].copy(), scale * rng.normal(size=(1, L.tangent_size)))[0]
    A = rng.normal(size=(L.tangent_size, L.tangent_size))
    P = 1e-4 * (A @ A.T) / L.tangent_size + np.diag(rng.uniform(1e-6, 1e-3, L.tangent_size))
    return x, P


def _pair(run, x):
    """A compiled and a numpy stepper at the same state."""
    args = (run.layout, run.model, run.stepper.w_imu, run.stepper.imu_reads)
    return Stepper(*args, x.copy(), True), Stepper(*args, x.copy(), False)


def test_so3_maps_match_geometry():
    rng = np.random.default_rng(0)
    for w in [*rng.normal(size=(20, 3)), *(1e-6 * rng.normal(size=(5, 3))), np.zeros(3)]:
        np.testing.assert_allclose(kernels._exp(w), so3.exp(w), atol=1e-14)
        np.testing.assert_allclose(kernels._right_jacobian(w), so3.right_jacobian(w), atol=1e-12)


def test_imu_model_matches_models_imu():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R, Rg = so3.exp(rng.normal(size=3)), so3.exp(rng.normal(size=3))
        vals = rng.normal(size=(8, 3))
        vals[[2, 5]] = 1.0 + 0.1 * vals[[2, 5]]  # scales near 1
        out = np.empty(6)
        kernels.imu_model(R, Rg, 9.81, vals, out)
        f = specific_force(R, vals[1], 9.81 * Rg[:, 2])
        np.testing.assert_allclose(
            out, imu_measurement(vals[0], f, tuple(vals[2:5]), tuple(vals[5:8])), rtol=1e-13, atol=1e-12
        )


def test_predict_matches_the_numpy_motion_model(run):
    rec, r = run
    rng = np.random.default_rng(2)
    for dt in (0.0, 0.004, 0.013, 0.05):
        x, P = _random_state(r, rng)
        c, n = _pair(r, x)
        Pc, Pn = c.predict(P.copy(), dt), n.predict(P.copy(), dt)
        np.testing.assert_allclose(c.x, n.x, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(Pc, Pn, rtol=1e-10, atol=1e-15)


def test_boxplus_matches_the_layout(run):
    rec, r = run
    rng = np.random.default_rng(3)
    x, _ = _random_state(r, rng)
    c, _ = _pair(r, x)
    dx = 0.1 * rng.normal(size=r.layout.tangent_size)
    np.testing.assert_allclose(c.boxplus(x, dx), r.layout.boxplus(x[None], dx[None])[0], rtol=1e-12, atol=1e-13)


def test_imu_step_matches_predict_and_ukf_update(run):
    rec, r = run
    rng = np.random.default_rng(4)
    z_all = r.imu_z
    for k in range(5):
        x, P = _random_state(r, rng, scale=0.01)
        c, n = _pair(r, x)
        z = z_all[rng.integers(len(z_all))] + rng.normal(0, 0.01, 6)
        Pc, rc = c.imu(P.copy(), 0.005, z, 1.0)
        Pn, rn = n.imu(P.copy(), 0.005, z, 1.0)
        np.testing.assert_allclose(c.x, n.x, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(Pc, Pn, rtol=1e-8, atol=1e-14)
        assert rc.nis == pytest.approx(rn.nis, rel=1e-8)
        assert rc.log_det_S == pytest.approx(rn.log_det_S, rel=1e-8, abs=1e-8)


@pytest.fixture(scope="module")
def global_shutter_run():
    from graycal.sim.scenario import scenario_from_dict

    rec, truth = simulate(scenario_from_dict({"duration_s": 3.0, "camera": {"line_delay_s": 0.0}}), seed=4)
    opts = FilterOptions(fixed=("principal_point", "line_delay_s"), keep_S=False)
    return rec, _setup(rec, "cam0", truth.cameras["cam0"], truth.imu, truth.noise, opts)


@pytest.mark.parametrize("shutter", ["rolling", "global"])
def test_camera_projection_matches_the_numpy_projection(shutter, request):
    """Both shutters: with the line delay held at 0 the kernel takes one pose per frame."""
    rec, r = request.getfixturevalue("run" if shutter == "rolling" else "global_shutter_run")
    rng = np.random.default_rng(5)
    stream = rec.cameras["cam0"]
    k = int(np.flatnonzero(stream.corners.counts() > 10)[0])
    _, uv, p_W = stream.corners.frame(k)
    x, P = _random_state(r, rng, scale=0.01)
    c, _ = _pair(r, x)
    assert c.camera_h is not None
    D = 0.01 * rng.normal(size=(7, r.layout.tangent_size))
    sp = SigmaPoints(r.layout, c.x, D)
    t_cam = float(stream.t_s[k])
    h_kernel = c.projection(t_cam + 0.01, t_cam, uv, p_W)(sp)
    h_numpy = r.model.project(SigmaPoints(r.layout, np.array(c.x), D), t_cam + 0.01, t_cam, uv, p_W)
    np.testing.assert_allclose(h_kernel, h_numpy, rtol=1e-10, atol=1e-8)


def test_kernel_layout_constants_match_the_state_layout(run):
    """The motion offsets the kernels index by are the layout's."""
    L = run[1].layout
    assert L.storage_slice("R_W_I").start == kernels.S_R and L.storage_slice("omega_I").start == kernels.S_OMEGA
    assert L.storage_slice("zeta_I").stop == kernels.S_END
    assert L.tangent_slice("R_W_I").start == kernels.T_R and L.tangent_slice("omega_I").start == kernels.T_OMEGA
    assert L.tangent_slice("zeta_I").stop == kernels.T_END
    assert calib_model.CalibrationModel.IMU_READS[0] == "R_W_I"
