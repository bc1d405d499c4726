"""Is the lens radially symmetric about its principal point? A test for decentering.

The camera models without tangential terms (``pinhole-equi``, ``pinhole-radial``) put every ray
at an angle θ from the optical axis at the same distance from the principal point. A lens whose
elements are slightly decentred, or whose sensor is tilted, does not; its best symmetric fit
then moves the principal point and the focal length by amounts that depend on where in the
image, and at which tilts, the target was filmed. Those shifts are systematic, so the 1-sigma
(built from the corners' noise and its correlation over time) do not contain them: two parts of
one recording, filmed differently, disagree beyond their 1-sigma.

**The test.** The decentering of Brown and Conrady, on the model's normalised image point
``(x, y) = ((u - cx) / fx, (v - cy) / fy)``, ``r² = x² + y²``:

    δ(x, y) = (2 p1 x y + p2 (r² + 2x²),  p1 (r² + 2y²) + 2 p2 x y)

moves a corner by ``f ⊙ δ`` pixels; at ``p = 0`` its whitened derivative is ``D`` (two columns,
rows of the camera's kept corners, divided by their σ). With the solution's whitened Jacobian
``J`` (every variable of the fit: poses, lens, released target points), ``H = JᵀJ`` and the
whitened residuals ``f`` (model minus observed):

    D⊥ = D - J H⁻¹ Jᵀ D                 what no variable of the fit can take up
    p̂  = -(D⊥ᵀ D⊥)⁻¹ D⊥ᵀ f              one Gauss-Newton step from p = 0

Under white errors ``Cov(p̂) = (D⊥ᵀ D⊥)⁻¹``. The corners' errors are correlated over about a
second, which would make a symmetric lens fail that test far more often than its level, so the
covariance is inflated per
component as the 1-sigma are (``robust_covariance``: the scores ``D⊥ᵀ f̃`` summed per time
window, Bartlett-weighted, against white draws' ``f_w = ε - J H⁻¹ Jᵀ ε``), from the residuals
with the decentering taken up, ``f̃ = f + D⊥ p̂`` (a Wald test: from ``f`` itself the windows'
scores would carry the decentering's own signal, and the statistic could never exceed the
number of windows). ``T = p̂ᵀ Cov(p̂)⁻¹ p̂`` is χ²(2) for a symmetric lens.

**Flagged** when ``T`` exceeds ``χ²₂`` at ``p_value`` *and* the decentering moves the corners
by more than ``min_shift_px`` rms: certainly there, and large enough to move the lens. That is
a warning, not a failed self-check: the result is the best symmetric lens for these views. The
remedies are a model with tangential terms where one fits the lens (``pinhole-radtan`` for a
narrow-angle lens; no fisheye model here has them, nor Kalibr's, Basalt's or OpenCV's) and views
that cover the whole image at many tilts throughout the recording, so that every part of it
sees the same mix and the compromise does not depend on which part is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.stats import chi2

from graycal.estimate.batch.robust_covariance import inflation_from_scores, window_scores
from graycal.models.camera.pinhole_radtan import radtan_distort


@dataclass(frozen=True)
class LensSymmetryOptions:
    p_value: float = 1e-6  # the χ²₂ test's level
    min_shift_px: float = 0.02  # rms corner displacement of the decentering that is worth a warning
    n_probes: int = 4  # white draws calibrating the windows' sandwich


@dataclass(frozen=True, eq=False)
class LensSymmetry:
    """The decentering test of one camera: the one-step estimate ``(p1, p2)`` with its 1-sigma,
    the statistic ``T`` and its threshold, and the rms and largest corner displacement the
    estimate implies [px]."""

    p1: float
    p2: float
    p1_std: float
    p2_std: float
    statistic: float
    threshold: float
    shift_rms_px: float
    shift_max_px: float
    flagged: bool

    def note(self, model: str) -> str | None:
        """One line for the console when flagged (None otherwise)."""
        if not self.flagged:
            return None
        return (
            f"the lens is not radially symmetric about its principal point: a decentering "
            f"(p1 {self.p1:.2e} ± {self.p1_std:.0e}, p2 {self.p2:.2e} ± {self.p2_std:.0e}) moves the corners "
            f"{self.shift_rms_px:.3f} px rms, which {model} cannot follow - its principal point and focal "
            f"length depend on the views filmed by more than their 1-sigma"
        )

    def to_json(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def decentering_columns(uv_model_px: np.ndarray, focal_px: np.ndarray, centre_px: np.ndarray) -> np.ndarray:
    """``∂uv/∂(p1, p2)`` at ``p = 0`` (module docstring), ``(N, 2, 2)``: [corner, u/v, p1/p2] -
    ``pinhole-radtan``'s tangential columns at the model's normalised image point, in pixels."""
    f = np.broadcast_to(np.asarray(focal_px, float), (2,))
    x, y = ((uv_model_px - centre_px) / f).T
    _, _, J_d = radtan_distort(np.zeros(4), x, y, True)
    return J_d[..., 2:] * f[None, :, None]


def decentering_test(
    J: sparse.csr_matrix,
    f: np.ndarray,
    solve,
    rows: np.ndarray,
    dm_px: np.ndarray,
    sigma_px: float,
    row_cluster: np.ndarray,
    row_keep: np.ndarray,
    window_s: float,
    options: LensSymmetryOptions = LensSymmetryOptions(),
) -> LensSymmetry:
    """The test of the module docstring. ``J``, ``f``: the whitened solution; ``solve(b)``:
    ``H⁻¹ b``; ``rows`` ``(N, 2)``: the residual rows of the camera's kept corners; ``dm_px``:
    their :func:`decentering_columns`; ``row_cluster``: every row's time window; ``row_keep``: 1
    for a kept corner's rows, 0 otherwise (the white draws' weights)."""
    D = np.zeros((J.shape[0], 2))
    D[rows.ravel()] = dm_px.reshape(-1, 2) / sigma_px
    D_perp = D - J @ solve(np.asarray(J.T @ D))
    info = D_perp.T @ D_perp
    p_hat = -np.linalg.pinv(info) @ (D_perp.T @ f)  # pinv: a decentering the fit takes up wholly is 0
    fitted = np.asarray(f) + D_perp @ p_hat  # the residuals with the decentering taken up
    G = window_scores(J, solve, D_perp, fitted, row_cluster, row_keep, options.n_probes)
    k = inflation_from_scores(G, np.zeros(2), 2, window_s)
    cov = k.apply(np.linalg.pinv(info))
    statistic = float(p_hat @ np.linalg.pinv(cov) @ p_hat)
    shift = np.linalg.norm(dm_px @ p_hat, axis=1)
    threshold = float(chi2.isf(options.p_value, 2))
    rms = float(np.sqrt(np.mean(shift**2))) if shift.size else 0.0
    return LensSymmetry(
        float(p_hat[0]),
        float(p_hat[1]),
        float(np.sqrt(cov[0, 0])),
        float(np.sqrt(cov[1, 1])),
        statistic,
        threshold,
        rms,
        float(shift.max()) if shift.size else 0.0,
        bool(statistic > threshold and rms > options.min_shift_px),
    )
