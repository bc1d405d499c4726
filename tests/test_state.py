import numpy as np
import pytest

from graycal.errors import InputError
from graycal.estimate.state.calibration_blocks import CALIBRATION_BLOCKS, build_layout, values_from_calibration
from graycal.estimate.state.layout import Block, SigmaPoints, StateLayout, dir_boxminus, dir_boxplus, dir_from_vector
from graycal.geometry import so3
from graycal.sim.scenario import REFERENCE
from graycal.sim.simulate import truth_from_scenario


def _layout():
    return StateLayout(
        (Block("p", "vec", 3), Block("R", "rot"), Block("g", "dir"), Block("k", "vec", 1)), {"f": np.array([7.0])}
    )


def test_offsets_and_sizes_are_declared_once():
    L = _layout()
    assert L.storage_size == 3 + 9 + 9 + 1 and L.tangent_size == 3 + 3 + 2 + 1
    assert L.tangent_slice("g") == slice(6, 8) and L.storage_slice("g") == slice(12, 21)
    assert "f" not in L and L.get(np.zeros((4, L.storage_size)), "f").shape == (4, 1)
    with pytest.raises(KeyError, match="no block 'zz'"):
        L.get(np.zeros(L.storage_size), "zz")


def test_boxplus_boxminus_round_trip_over_every_kind():
    rng = np.random.default_rng(0)
    L = _layout()
    x = L.pack(
        {
            "p": rng.normal(size=3),
            "R": so3.exp(rng.normal(size=3)),
            "g": dir_from_vector(rng.normal(size=3)),
            "k": [1.0],
        }
    )
    d = 0.3 * rng.normal(size=(20, L.tangent_size))
    X = L.boxplus(x[None], d)
    np.testing.assert_allclose(L.boxminus(X, x[None]), d, atol=1e-10)
    # sigma points built lazily equal the eager ones
    sp = SigmaPoints(L, x, d)
    for name in ("p", "R", "g", "k"):
        np.testing.assert_allclose(sp.get(name), L.get(X, name), atol=1e-14)
    np.testing.assert_allclose(sp.get("f"), np.full((20, 1), 7.0))


def test_direction_block_moves_the_unit_vector_on_the_sphere():
    R = dir_from_vector(np.array([0.0, 9.8, 0.0]))
    np.testing.assert_allclose(R[:, 2], [0, 1, 0], atol=1e-15)
    delta = np.array([0.01, -0.02])
    R2 = dir_boxplus(R[None], delta[None])[0]
    angle = np.arccos(np.clip(R2[:, 2] @ R[:, 2], -1, 1))
    assert angle == pytest.approx(np.linalg.norm(delta), rel=1e-9)
    np.testing.assert_allclose(dir_boxminus(R2[None], R[None])[0], delta, atol=1e-12)
    # safe at the antipode of e_z
    np.testing.assert_allclose(dir_from_vector(np.array([0.0, 0.0, -1.0]))[:, 2], [0, 0, -1])


def test_weighted_mean_of_rotations_is_iterated():
    rng = np.random.default_rng(1)
    L = StateLayout((Block("R", "rot"),))
    R0 = so3.exp(np.array([1.0, 2.0, -0.5]))
    d = 0.4 * rng.normal(size=(50, 3))
    d -= d.mean(0)  # their mean in the tangent at R0 is zero
    X = L.boxplus(L.pack({"R": R0})[None], d)
    w = np.full(50, 1 / 50)
    m = L.weighted_mean(X, w, X[3], iterations=10)
    assert np.linalg.norm(w @ L.boxminus(X, m[None])) < 1e-10  # the defining property of the mean
    assert np.linalg.norm(so3.boxminus(L.get(m, "R"), R0)) < 0.05


def test_calibration_layout_holds_fixed_blocks_by_name():
    truth = truth_from_scenario(REFERENCE)
    values = values_from_calibration(truth.cameras["cam0"], truth.imu)
    values.update(
        p_W_I=np.zeros(3),
        v_W_I=np.zeros(3),
        a_W_I=np.zeros(3),
        j_W_I=np.zeros(3),
        R_W_I=np.eye(3),
        omega_I=np.zeros(3),
        alpha_I=np.zeros(3),
        zeta_I=np.zeros(3),
    )
    L = build_layout("pinhole-radial", values, ("principal_point", "line_delay_s"))
    assert "principal_point" not in L and "line_delay_s" not in L
    x = L.pack(values)
    np.testing.assert_allclose(L.get(x, "principal_point"), [640, 480])
    assert L.tangent_size == 24 + 3 + 3 + 1 + 1 + 2 + 18 + 2
    assert set(CALIBRATION_BLOCKS) - {"principal_point", "line_delay_s"} <= set(L.names())
    with pytest.raises(InputError, match=r"fixed: unknown parameter\(s\) principal_pont"):
        build_layout("pinhole-radial", values, ("principal_pont",))
