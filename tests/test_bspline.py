"""Uniform B-spline weights: exact for polynomials of the spline's degree, derivatives consistent."""

import numpy as np

from graycal.estimate.batch.bspline import UniformBSpline


def test_degree_five_spline_reproduces_a_quintic_and_its_derivatives():
    sp = UniformBSpline.covering(-1.0, 3.0, knots_per_second=7.0)
    coef = np.array([[0.3, -1.0, 0.5, 0.2, -0.05, 0.01], [1.0, 0.0, -0.4, 0.0, 0.1, -0.02]])  # 2 channels
    P = [np.polynomial.Polynomial(c) for c in coef]
    t_fit = np.linspace(-1.0, 3.0, 400)
    c = sp.fit(t_fit, np.stack([p(t_fit) for p in P], 1), smoothing=0.0)
    t = np.linspace(-0.9, 2.9, 777)
    for d in (0, 1, 2):
        i, w = sp.weights(t, d)
        got = sp.evaluate(c, i, w)
        want = np.stack([p.deriv(d)(t) if d else p(t) for p in P], 1)
        assert np.max(np.abs(got - want)) < 1e-8 * (10**d)


def test_weights_sum_to_one_and_derivative_weights_to_zero():
    sp = UniformBSpline.covering(0.0, 2.0, knots_per_second=20.0)
    t = np.linspace(0.0, 2.0, 501)
    assert np.allclose(sp.weights(t)[1].sum(1), 1.0, atol=1e-12)
    assert np.allclose(sp.weights(t, 1)[1].sum(1), 0.0, atol=1e-9)
    # the first derivative matches central differences of the value across segment borders
    c = np.random.default_rng(0).normal(size=(sp.n_control, 3))
    h = 1e-6
    num = (sp.evaluate(c, *sp.weights(t + h)) - sp.evaluate(c, *sp.weights(t - h))) / (2 * h)
    assert np.max(np.abs(num - sp.evaluate(c, *sp.weights(t, 1)))) < 1e-5
