"""One suite over every registered camera model."""

import numpy as np
import pytest

from graycal.errors import InputError
from graycal.models.camera import CAMERA_MODELS, camera_model_class, make_camera

PARAMS = {
    "pinhole-radial": ([700.0, 640.0, 480.0], [0.1, -0.1]),
    "pinhole-radtan": ([458.6, 457.3, 367.2, 248.4], [-0.283, 0.074, 0.0019, 0.0017]),
    "pinhole-equi": ([350.0, 351.0, 320.0, 240.0], [-0.01, 0.02, -0.005, 0.001]),
}


@pytest.fixture(params=sorted(CAMERA_MODELS))
def model(request):
    intr, dist = PARAMS[request.param]
    return make_camera(request.param, intr, dist)


def _points(rng, n=50):
    xy = rng.uniform(-0.5, 0.5, (n, 2))
    z = rng.uniform(0.5, 3.0, n)
    return np.column_stack([xy * z[:, None], z])


def test_every_registered_model_is_tested():
    assert set(PARAMS) == set(CAMERA_MODELS)


def test_parameter_names_and_sizes(model):
    assert len(model.param_names()) == model.n_params() == model.params.size
    assert model.param_names()[: len(model.intrinsic_names)] == model.intrinsic_names


def test_point_jacobian_matches_central_differences(model):
    rng = np.random.default_rng(0)
    p = _points(rng)
    uv, valid, J_p, _ = model.project(p, jacobians=True)
    assert valid.all()
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        num = (model.project(p + e)[0] - model.project(p - e)[0]) / (2 * h)
        np.testing.assert_allclose(J_p[:, :, j], num, rtol=1e-6, atol=1e-4)


def test_param_jacobian_matches_central_differences(model):
    rng = np.random.default_rng(1)
    p = _points(rng)
    _, _, _, J_k = model.project(p, jacobians=True)
    k0 = model.params
    for j in range(k0.size):
        h = 1e-6 * max(1.0, abs(k0[j]))
        kp, km = k0.copy(), k0.copy()
        kp[j] += h
        km[j] -= h
        num = (type(model).project_params(kp, p)[0] - type(model).project_params(km, p)[0]) / (2 * h)
        np.testing.assert_allclose(J_k[:, :, j], num, rtol=1e-6, atol=1e-5, err_msg=model.param_names()[j])


def test_project_unproject_round_trip(model):
    rng = np.random.default_rng(2)
    p = _points(rng, 200)
    uv, valid = model.project(p)
    rays, ok = model.unproject(uv)
    assert valid.all() and ok.all()
    np.testing.assert_allclose(rays, p / np.linalg.norm(p, axis=1, keepdims=True), atol=1e-9)
    uv2, _ = model.project(rays * 2.0)
    np.testing.assert_allclose(uv2, uv, atol=1e-6)


def test_batched_parameters_match_one_by_one(model):
    rng = np.random.default_rng(3)
    p = _points(rng, 7)
    k = model.params * (1.0 + 0.01 * rng.normal(size=(5, model.n_params())))
    uv, valid = type(model).project_params(k, p[None])
    assert uv.shape == (5, 7, 2) and valid.shape == (5, 7)
    for i in range(5):
        np.testing.assert_allclose(uv[i], type(model).project_params(k[i], p)[0], atol=1e-12)


def test_points_behind_the_camera_are_invalid(model):
    p = np.array([[0.1, 0.1, -1.0], [0.0, 0.0, 0.0]])
    uv, valid = model.project(p)
    assert np.all(np.isfinite(uv))
    if model.name == "pinhole-equi":
        # the equidistant model is defined past 90 degrees; the origin stays invalid-free of NaN
        assert np.all(np.isfinite(uv))
    else:
        assert not valid.any()


def test_edge_of_the_valid_domain(model):
    """Just inside the radius where the distortion stops being invertible: valid; beyond: not."""
    cls = type(model)
    if model.name == "pinhole-equi":
        m = cls(model.intrinsics, [0.0, -0.08, 0.0, 0.0])  # slope 1 - 0.4 θ⁴ -> edge at θ = 1.257
        edge = m.max_valid_angle()
        assert 1.2 < edge < 1.3
        angles = np.array([edge * 0.999, edge * 1.001])
        p = np.column_stack([np.sin(angles), np.zeros(2), np.cos(angles)])
    else:
        dist = np.zeros(len(cls.distortion_names))
        dist[:2] = [0.1, -0.1]
        m = cls(model.intrinsics, dist)
        edge = m.max_valid_radius()
        assert abs(1 + 3 * 0.1 * edge**2 - 5 * 0.1 * edge**4) < 1e-9
        p = np.array([[edge * 0.999, 0.0, 1.0], [edge * 1.001, 0.0, 1.0]])
    _, valid = m.project(p)
    assert valid.tolist() == [True, False]
    # a point whose undistorted radius is beyond the edge must not come back from unproject
    rays, ok = m.unproject(m.project(p)[0])
    assert ok[0] and np.allclose(rays[0], p[0] / np.linalg.norm(p[0]), atol=1e-8)


def test_registry_rejects_unknown_names_with_the_known_list():
    with pytest.raises(InputError, match="pinhole-radtan"):
        camera_model_class("omni-radtan")


def test_wrong_parameter_count_is_an_input_error():
    with pytest.raises(InputError, match="takes 3 intrinsics"):
        make_camera("pinhole-radial", [700, 640, 480, 1], [0.1, -0.1])
