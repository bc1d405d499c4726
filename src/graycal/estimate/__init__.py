"""Estimators: state layout, manifold UKF, calibration filter, noise identification, refinement."""
