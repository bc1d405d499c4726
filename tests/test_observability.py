"""Unobservable calibration directions: found in a badly scaled information, named, and held."""

import numpy as np
from scipy import sparse

from graycal.estimate.batch.observability import hold_sigma, null_directions, tangent_names
from graycal.estimate.batch.sparse_lm import BandedBorderFactor, SingularBorder
from graycal.estimate.state.layout import Block, StateLayout


def _information(rng, n_rows=400):
    """A least-squares information over [focal px, t_C_I m (3), delay s, gyro scale (3)] with
    columns ten orders of magnitude apart, the last gyro scale a combination of t_C_I[2] and the
    delay (an exact null direction), and a second free parameter with no column at all."""
    J = rng.normal(size=(n_rows, 9)) * np.array([1e-3, 1e2, 1e2, 1e2, 1e4, 1.0, 1.0, 1.0, 0.0])
    J[:, 7] = 2e-2 * J[:, 3] + 2e-4 * J[:, 4]
    return J.T @ J


LAYOUT = StateLayout(
    (
        Block("focal", "vec", 1),
        Block("t_C_I", "vec", 3, "cam0"),
        Block("timeshift_cam_imu_s", "vec", 1, "cam0"),
        Block("gyro_scale", "vec", 3),
        Block("accel_bias", "vec", 1),
    )
)


def test_tangent_names_index_multi_component_blocks():
    assert tangent_names(LAYOUT) == [
        "focal",
        "cam0/t_C_I[0]",
        "cam0/t_C_I[1]",
        "cam0/t_C_I[2]",
        "cam0/timeshift_cam_imu_s",
        "gyro_scale[0]",
        "gyro_scale[1]",
        "gyro_scale[2]",
        "accel_bias",
    ]


def test_a_dependent_column_and_an_empty_one_are_named_despite_the_scales():
    S = _information(np.random.default_rng(0))
    assert np.linalg.eigvalsh(S)[0] < 1e-12 * np.linalg.eigvalsh(S)[-1]  # singular, in any scaling
    dirs = null_directions(S, tangent_names(LAYOUT))
    named = sorted(tuple(sorted(d.parameters)) for d in dirs)
    assert named == [("accel_bias",), ("cam0/t_C_I[2]", "cam0/timeshift_cam_imu_s", "gyro_scale[2]")], named
    by_size = sorted(dirs, key=lambda d: len(d.parameters))
    assert by_size[0].cameras == () and by_size[1].cameras == ("cam0",)
    assert by_size[1].involves("cam0") and by_size[1].involves("cam1")  # gyro_scale is shared
    assert by_size[0].involves("cam1") and by_size[1].to_json()["cameras"] == ["cam0"]
    # a well-posed information of the same scales has none
    S_ok = S.copy()
    S_ok[8, 8] = 1.0
    S_ok[7, 7] *= 1.0 + 1e-3
    assert [d.parameters for d in null_directions(S_ok, tangent_names(LAYOUT))] == []


def test_the_border_factor_hands_the_singular_schur_complement_on():
    """A banded leading block with a border whose Schur complement has a null direction: the
    factor raises SingularBorder carrying that complement, whose null direction is the border's."""
    rng = np.random.default_rng(1)
    m, nc = 30, 3
    J = np.zeros((200, m + nc))
    for r in range(200):
        k = rng.integers(0, m - 2)
        J[r, k : k + 3] = rng.normal(size=3)
    J[:, m] = rng.normal(size=200)
    J[:, m + 1] = 3.0 * J[:, m]  # the second border variable repeats the first
    J[:, m + 2] = rng.normal(size=200)
    A = sparse.csr_matrix(J.T @ J)
    try:
        BandedBorderFactor(A, m, 2)
    except SingularBorder as e:
        dirs = null_directions(e.schur, ["a", "b", "c"])
        assert [sorted(d.parameters) for d in dirs] == [["a", "b"]]
    else:
        raise AssertionError("a singular border was factorised")


def test_held_parameters_take_the_tighter_of_prior_and_filter_sigma():
    prior = np.array([np.inf, 0.1, 0.01, np.nan])
    start = np.array([0.5, 0.05, 0.02, np.inf])
    np.testing.assert_allclose(hold_sigma(prior, start, np.arange(4)), [0.5, 0.05, 0.01, 1e-9])
    np.testing.assert_allclose(hold_sigma(None, start, np.array([1, 3])), [0.05, 1e-9])
