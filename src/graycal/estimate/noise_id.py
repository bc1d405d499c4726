"""Noise identification: the IMU noise densities that make the filter's predictions most likely.

**Criterion.** For noise parameters θ the UKF yields innovations ν_k with covariance S_k(θ) at
every update (camera frames and IMU samples). Under the model the ν_k are independent and
Gaussian (innovation form of the likelihood, the prediction-error decomposition), so

    p(z_1..z_N | θ) = Π_k N(ν_k; 0, S_k)
    -2 log p = Σ_k (ν_kᵀ S_k⁻¹ ν_k + log det S_k) + const          =: J(θ)

Minimising J is the maximum-likelihood (prediction-error) estimate of graybox identification:
too small a density makes the filter overconfident (large ``νᵀS⁻¹ν``), too large a density
inflates ``log det S``. ``FilterResult.neg_log_likelihood`` is J.

**Search.** θ is optimised in log space, ``u = log θ``, within bounds. Each iteration evaluates
J on a stencil around u (centre, ±h per axis, and the mixed corners), all in parallel over
``jobs`` processes, fits the quadratic model ``J ≈ J0 + gᵀ δ + ½ δᵀ H δ`` and takes the Newton
step ``δ = -H⁻¹ g`` (clipped to a trust radius, gradient steps where H is not positive
definite), until the step is below ``tol`` in log units. J is smooth and nearly quadratic in
log space, so this converges in 3-5 iterations.

**Uncertainty.** J is -2 log-likelihood, so the Fisher information of u is ``H / 2`` and
``cov(u) = 2 H⁻¹``; a density's 1-sigma is ``θ sqrt(cov(u)_ii)`` (delta method).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from graycal.data.recording import Recording
from graycal.errors import EstimationError
from graycal.estimate.filter.calib_filter import FilterOptions, FilterResult, MotionPrior, run_calibration_filter
from graycal.models.params import CameraCalibration, ImuCalibration, NoiseParams

PARAMETERS = ("accel_noise_density", "gyro_noise_density")
OPTIONAL = ("pixel_noise_std_px", "accel_random_walk", "gyro_random_walk")
MOTION = ("snap_density", "angular_snap_density")  # nuisance densities of the motion prior
BOUNDS = {
    "snap_density": (0.1, 1e5),  # m/s^4/sqrt(Hz)
    "angular_snap_density": (0.1, 1e5),  # rad/s^4/sqrt(Hz)
    "accel_noise_density": (1e-4, 1.0),  # m/s^2/sqrt(Hz)
    "gyro_noise_density": (1e-6, 1.0),  # rad/s/sqrt(Hz) (down to 0.00006 deg/s/sqrt(Hz))
    "pixel_noise_std_px": (0.01, 20.0),
    "accel_random_walk": (1e-6, 1.0),
    "gyro_random_walk": (1e-7, 1.0),
}


@dataclass(frozen=True)
class NoiseIdOptions:
    parameters: tuple[str, ...] = PARAMETERS  # NoiseParams fields and/or MOTION names
    step_log: float = 0.15  # stencil half-width in log units (16 %)
    trust_log: float = 1.0  # largest Newton step in log units
    tol_log: float = 0.01
    max_iterations: int = 12
    jobs: int = 0  # 0: all cores


@dataclass(frozen=True, eq=False)
class NoiseIdResult:
    noise: NoiseParams
    motion: MotionPrior  # at the optimum (identified when asked)
    std: dict  # parameter name -> 1-sigma
    evaluations: tuple  # ((θ dict, J), ...) in evaluation order, for the criterion plot
    criterion: float
    iterations: int
    converged: bool
    at_bound: tuple[str, ...]
    filter_result: FilterResult
    runtime_s: float


# ------------------------------------------------------------------------- parallel workers
_WORK: dict = {}


def _init_worker(rec, camera, initial, imu_initial, options):
    _WORK.update(rec=rec, camera=camera, initial=initial, imu_initial=imu_initial, options=options)


def _criterion(job) -> float:
    noise, options = job
    w = _WORK
    try:
        res = run_calibration_filter(w["rec"], w["camera"], w["initial"], w["imu_initial"], noise, options)
    except (EstimationError, np.linalg.LinAlgError):
        return float("inf")
    return res.neg_log_likelihood()


def _with(base: NoiseParams, names, u: np.ndarray) -> NoiseParams:
    return replace(base, **{n: float(np.exp(v)) for n, v in zip(names, u) if n not in MOTION})


def _with_motion(base: FilterOptions, names, u: np.ndarray) -> FilterOptions:
    m = {n: float(np.exp(v)) for n, v in zip(names, u) if n in MOTION}
    return replace(base, motion=replace(base.motion, **m)) if m else base


def _start_value(name: str, noise: NoiseParams, options: FilterOptions) -> float:
    return getattr(options.motion, name) if name in MOTION else getattr(noise, name)


def _stencil(k: int, h: float) -> np.ndarray:
    """Centre, ±h on each axis, and (+h, +h) on each pair: enough for g and a full H."""
    pts = [np.zeros(k)]
    for i in range(k):
        for s in (1.0, -1.0):
            e = np.zeros(k)
            e[i] = s * h
            pts.append(e)
    for i in range(k):
        for j in range(i + 1, k):
            e = np.zeros(k)
            e[i] = e[j] = h
            pts.append(e)
    return np.array(pts)


def _quadratic(values: np.ndarray, k: int, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradient, Hessian and a per-axis sign constraint from the stencil's values.

    Central differences where both neighbours are finite. A neighbour where the filter
    diverged (J = inf, typically a density far too small) gives a one-sided gradient, no
    curvature, and forbids stepping towards it (constraint -1: step must be >= 0, +1: <= 0).
    """
    f0 = values[0]
    fp = values[1 : 1 + 2 * k : 2]
    fm = values[2 : 2 + 2 * k : 2]
    g = np.zeros(k)
    H = np.zeros((k, k))
    side = np.zeros(k)
    for i in range(k):
        if np.isfinite(fp[i]) and np.isfinite(fm[i]):
            g[i] = (fp[i] - fm[i]) / (2 * h)
            H[i, i] = (fp[i] - 2 * f0 + fm[i]) / (h * h)
        elif np.isfinite(fp[i]):
            g[i], side[i] = (fp[i] - f0) / h, -1.0
        elif np.isfinite(fm[i]):
            g[i], side[i] = (f0 - fm[i]) / h, 1.0
        else:
            side[i] = -1.0
    idx = 1 + 2 * k
    for i in range(k):
        for j in range(i + 1, k):
            fij = values[idx]
            idx += 1
            if np.isfinite(fij) and side[i] == 0 and side[j] == 0:
                H[i, j] = H[j, i] = (fij - fp[i] - fp[j] + f0) / (h * h)
    return g, H, side


def curvature_std(names: tuple[str, ...], u: np.ndarray, H: np.ndarray | None) -> dict:
    """1-sigma of each density from ``cov(u) = 2 H⁻¹`` (u = log θ, delta method
    ``σ_θ = θ σ_u``). NaN for every parameter unless H is a two-sided fit and positive
    definite: an indefinite fit says the stencil straddled no minimum, and clipping its
    negative variances would report a certainty (σ = 0) that the data never gave."""
    nan = {n: float("nan") for n in names}
    if H is None:
        return nan
    try:
        Lh = np.linalg.cholesky(0.5 * (H + H.T))
    except np.linalg.LinAlgError:
        return nan
    Li = np.linalg.inv(Lh)
    var_u = 2.0 * np.sum(Li * Li, axis=0)  # diag of 2 (L Lᵀ)⁻¹ = 2 L⁻ᵀ L⁻¹
    return {n: float(np.exp(u[i]) * np.sqrt(var_u[i])) for i, n in enumerate(names)}


def identify_noise(
    rec: Recording,
    camera: str,
    initial: CameraCalibration,
    imu_initial: ImuCalibration,
    start: NoiseParams,
    filter_options: FilterOptions,
    options: NoiseIdOptions = NoiseIdOptions(),
    progress: Callable[[int, int], None] | None = None,
) -> NoiseIdResult:
    """Maximum-likelihood IMU noise densities (see the module docstring)."""
    t0 = time.perf_counter()
    names = tuple(options.parameters)
    unknown = set(names) - set(BOUNDS)
    if unknown:
        raise ValueError(f"cannot identify {sorted(unknown)}; choose from {sorted(BOUNDS)}")
    lo = np.log([BOUNDS[n][0] for n in names])
    hi = np.log([BOUNDS[n][1] for n in names])
    u = np.clip(np.log([max(_start_value(n, start, filter_options), BOUNDS[n][0]) for n in names]), lo, hi)
    k = len(names)
    h = options.step_log
    fopts = replace(filter_options, keep_S=False)
    jobs = options.jobs or os.cpu_count() or 1
    evaluations: list = []
    stencil = _stencil(k, h)
    converged = False
    it = 0
    import multiprocessing as mp

    # fork shares the recording with the workers for free; elsewhere it is pickled once each
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    H_fit = None  # Hessian of the last two-sided stencil fit, for the 1-sigma
    with ProcessPoolExecutor(
        max_workers=min(jobs, len(stencil)),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(rec, camera, initial, imu_initial, fopts),
    ) as pool:
        for it in range(1, options.max_iterations + 1):
            pts = np.clip(u + stencil, lo, hi)
            jobs_ = [(_with(start, names, p), _with_motion(fopts, names, p)) for p in pts]
            values = np.array(list(pool.map(_criterion, jobs_)))
            evaluations += [({n: float(np.exp(v)) for n, v in zip(names, p)}, float(J)) for p, J in zip(pts, values)]
            if progress is not None:
                progress(it, options.max_iterations)
            if not np.isfinite(values[0]):  # diverged at the centre: densities far too small
                u = np.clip(u + options.trust_log, lo, hi)
                continue
            g, H, side = _quadratic(values, k, h)
            H_fit = None if np.any(side) else H
            try:
                np.linalg.cholesky(H)
                step = -np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                curv = max(float(np.abs(np.diag(H)).max()), float(np.linalg.norm(g)) / options.trust_log, 1e-12)
                step = -g / curv
            step = (
                np.where(side < 0, np.maximum(step, h), np.where(side > 0, np.minimum(step, -h), step))
                if np.any(side)
                else step
            )
            n = np.linalg.norm(step)
            if n > options.trust_log:
                step *= options.trust_log / n
            u_new = np.clip(u + step, lo, hi)
            moved = np.linalg.norm(u_new - u)
            u = u_new
            if moved < options.tol_log:
                converged = True
                break
    noise = _with(start, names, u)
    final_options = _with_motion(filter_options, names, u)
    final = run_calibration_filter(rec, camera, initial, imu_initial, noise, final_options)
    J_final = final.neg_log_likelihood()
    evaluations.append(({n: float(np.exp(v)) for n, v in zip(names, u)}, J_final))
    std = curvature_std(names, u, H_fit)
    at_bound = tuple(n for n, v, a, b in zip(names, u, lo, hi) if v <= a + 1e-9 or v >= b - 1e-9)
    return NoiseIdResult(
        noise,
        final_options.motion,
        std,
        tuple(evaluations),
        J_final,
        it,
        converged,
        at_bound,
        final,
        time.perf_counter() - t0,
    )
