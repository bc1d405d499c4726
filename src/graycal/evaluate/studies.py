"""The reference experiments, each a task function (one run, picklable arguments, seeded by
them) and a summary of the outcomes into table rows.

- Monte Carlo: the scenario with its true noise, a new noise realisation per seed, a perturbed
  start (``graycal.sim.perturb.perturbed_guess``), noise identified from a start 3x off (or given).
  Summary per scalar parameter: truth (NaN when it varies per run, as with random
  extrinsics), mean and std of the estimates, mean and rms error, mean reported sigma,
  ``mean((err / sigma)^2)`` (1 for a consistent estimator; averaged over all parameters it is
  the average NEES per dimension, from the marginal sigmas) and the fraction of runs with the
  error inside 3 sigma.
- Noise study: per seed, densities drawn uniformly in [0.001, 0.2] (accel m/s^2/sqrt(Hz), gyro
  deg/s/sqrt(Hz)); the same recording calibrated with identified noise and with the fixed
  wrong values 0.2/0.2 and 0.001/0.001. Summary: mean and std of the headline errors per setting
  over its non-diverged runs, and the number of runs in which that setting's filter diverged
  (counted, not dropped: the run's other settings still count).
- Loop closing: a stereo rig per seed; cam0-IMU and cam1-IMU calibrated separately; every
  cam0 result paired with every cam1 result: ``T_I_C0 T_C0_C1 T_C1_I`` against identity with
  the true ``T_C0_C1`` (rotation deg, translation mm), N x N.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from graycal.errors import EstimationError
from graycal.estimate.run_record import run_of
from graycal.evaluate.errors import HEADLINE_KEYS, calibration_errors, headline_errors

DEG = np.pi / 180.0


def _reference_noise(noise, identify: bool):
    """The reference experiments' noise: the filter-likelihood identification from ``noise``
    (``identify``), else ``noise`` as it is; no variance components."""
    from graycal.estimate.options import NoiseMode, NoiseOptions

    mode = NoiseMode.FILTER_LIKELIHOOD if identify else NoiseMode.FIXED
    return NoiseOptions(mode, noise, identify_pixel_noise=False)


def _calibrate(rec, truth, seed: int, camera: str, noise, identify: bool):
    from graycal.estimate.pipeline import CalibrateOptions, calibrate_from_initial
    from graycal.sim.perturb import perturbed_guess

    guess = perturbed_guess(truth, seed, camera)
    opts = CalibrateOptions(camera=camera, noise=_reference_noise(noise, identify), jobs=1)
    cal, result = calibrate_from_initial(rec, guess, opts)
    return cal, result


def random_extrinsics(scenario, seed: int):
    """The scenario with a uniformly random ``R_C_I`` (any rotation) and a time delay uniform
    in [-300, 300] ms, drawn from the seed."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng((104729, seed))
    euler = Rotation.random(random_state=rng).as_euler("xyz", degrees=True)
    ext = dc.replace(
        scenario.extrinsics,
        rotation_euler_xyz_deg=tuple(float(a) for a in euler),
        timeshift_cam_imu_s=float(rng.uniform(-0.3, 0.3)),
    )
    return dc.replace(scenario, extrinsics=ext)


def montecarlo_run(scenario, seed: int, identify: bool = True, from_data: bool = False) -> dict:
    """One Monte Carlo run. ``from_data``: random extrinsics (:func:`random_extrinsics`) and
    the whole pipeline from the data alone (initialisation, no guess), with the initial
    rotation and time-delay errors recorded."""
    from graycal.geometry import so3
    from graycal.sim.simulate import simulate

    if from_data:
        scenario = random_extrinsics(scenario, seed)
    rec, truth = simulate(scenario, seed=seed)
    start = (
        dc.replace(
            truth.noise,
            accel_noise_density=truth.noise.accel_noise_density / 3,
            gyro_noise_density=truth.noise.gyro_noise_density * 3,
        )
        if identify
        else truth.noise
    )
    out: dict = {}
    if from_data:
        from graycal.estimate.pipeline import CalibrateOptions, calibrate

        tc = truth.cameras["cam0"]
        cal, result = calibrate(
            rec, CalibrateOptions(camera="cam0", noise=_reference_noise(start, identify), jobs=1), None, tc.camera_model
        )
        ini = run_of(cal).initialisation
        assert ini is not None  # calibrate() initialises from the data
        out["initial"] = {
            "rotation_error_deg": float(np.rad2deg(np.linalg.norm(so3.boxminus(ini.T_cam_imu[:3, :3], tc.R_C_I)))),
            "timeshift_error_ms": float((ini.timeshift_cam_imu_s - tc.timeshift_cam_imu_s) * 1e3),
        }
    else:
        cal, result = _calibrate(rec, truth, seed, "cam0", start, identify)
    out.update(
        errors=calibration_errors(cal, truth),
        nis=result.nis_mean_per_dof,
        runtime_s=run_of(cal).total_runtime_s,
    )
    return out


def summarize_initialisation(values: list[dict]) -> list[dict]:
    """Initial rotation / time-delay errors over the runs (from-data Monte Carlo)."""
    rows = []
    for key, bound in (("rotation_error_deg", 2.0), ("timeshift_error_ms", 5.0)):
        e = np.abs([v["initial"][key] for v in values])
        rows.append(
            {
                "initial error": key,
                "mean": float(e.mean()),
                "max": float(e.max()),
                "bound": bound,
                "runs within bound": f"{int(np.sum(e < bound))}/{e.size}",
            }
        )
    return rows


def summarize_montecarlo(values: list[dict]) -> list[dict]:
    names = list(values[0]["errors"])
    rows = []
    for n in names:
        a = np.array([v["errors"][n] for v in values])  # (runs, 3): truth, est, sigma
        err, sd = a[:, 1] - a[:, 0], a[:, 2]
        has_sd = np.isfinite(sd) & (sd > 0)
        z = err[has_sd] / sd[has_sd]
        same_truth = bool(np.all(a[:, 0] == a[0, 0]))
        rows.append(
            {
                "parameter": n,
                "truth": a[0, 0] if same_truth else float("nan"),
                "mean": a[:, 1].mean(),
                "std": a[:, 1].std(ddof=1) if len(a) > 1 else 0.0,
                "mean_error": float(err.mean()),
                "rms_error": float(np.sqrt(np.mean(err**2))),
                "mean_sigma": sd[has_sd].mean() if has_sd.any() else float("nan"),
                "mean_z2": float(np.mean(z**2)) if z.size else float("nan"),
                "within_3sigma": float(np.mean(np.abs(z) <= 3)) if z.size else float("nan"),
            }
        )
    return rows


def noise_study_run(scenario, seed: int) -> dict:
    from graycal.models.params import NoiseParams
    from graycal.sim.simulate import simulate

    rng = np.random.default_rng((7919, seed))
    accel, gyro_deg = rng.uniform(0.001, 0.2, 2)
    sc = dc.replace(
        scenario,
        imu=dc.replace(scenario.imu, accel_noise_density=float(accel), gyro_noise_density=float(gyro_deg) * DEG),
    )
    rec, truth = simulate(sc, seed=seed)
    px = truth.noise.pixel_noise_std_px
    out = {"accel_noise_density": float(accel), "gyro_noise_density_deg": float(gyro_deg)}
    for label, noise, identify in (
        ("identified", NoiseParams(0.05, 0.05 * DEG, pixel_noise_std_px=px), True),
        ("fixed 0.2/0.2", NoiseParams(0.2, 0.2 * DEG, pixel_noise_std_px=px), False),
        ("fixed 0.001/0.001", NoiseParams(0.001, 0.001 * DEG, pixel_noise_std_px=px), False),
    ):
        try:
            cal, _ = _calibrate(rec, truth, seed, "cam0", noise, identify)
            out[label] = {**headline_errors(cal, truth), "diverged": 0.0}
        except EstimationError:  # a wrong density can make the filter diverge: that is a result
            out[label] = {k: float("nan") for k in HEADLINE_KEYS} | {"diverged": 1.0}
    return out


def summarize_noise_study(values: list[dict]) -> list[dict]:
    """Per setting: mean and std of each headline error over the runs where that setting's
    filter did not diverge, and how many diverged."""
    rows = []
    for setting in ("identified", "fixed 0.2/0.2", "fixed 0.001/0.001"):
        div = np.array([v[setting].get("diverged", 0.0) for v in values]) > 0
        row = {"setting": setting, "diverged": f"{int(div.sum())}/{div.size}"}
        for k in HEADLINE_KEYS:
            e = np.array([v[setting][k] for v in values])[~div]
            row[f"{k} mean"] = float(e.mean()) if e.size else float("nan")
            row[f"{k} std"] = float(e.std(ddof=1)) if e.size > 1 else float("nan")
        rows.append(row)
    return rows


def stereo_run(scenario, seed: int, identify: bool = False) -> dict:
    """cam0-IMU and cam1-IMU calibrated separately on one stereo sequence: their ``T_C_I``."""
    from graycal.sim.simulate import simulate

    rec, truth = simulate(scenario, seed=seed, stereo=True)
    out = {}
    for cam in ("cam0", "cam1"):
        cal, _ = _calibrate(rec, truth, seed, cam, truth.noise, identify)
        out[cam] = cal.cameras[cam].T_C_I.tolist()
    out["T_C0_C1"] = (truth.cameras["cam0"].T_C_I @ np.linalg.inv(truth.cameras["cam1"].T_C_I)).tolist()
    return out


def loop_errors(
    T_C0_I: list[np.ndarray], T_C1_I: list[np.ndarray], T_C0_C1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """N x M rotation [deg] and translation [mm] errors of ``T_I_C0 T_C0_C1 T_C1_I``."""
    from graycal.geometry import so3

    rot = np.zeros((len(T_C0_I), len(T_C1_I)))
    tra = np.zeros_like(rot)
    for i, A in enumerate(T_C0_I):
        for j, B in enumerate(T_C1_I):
            L = np.linalg.inv(A) @ T_C0_C1 @ B
            rot[i, j] = np.linalg.norm(so3.log(L[:3, :3])) / DEG
            tra[i, j] = np.linalg.norm(L[:3, 3]) * 1e3
    return rot, tra


def dataset_part_run(
    dataset: str,
    part: int,
    n_parts: int,
    camera_model: str,
    fixed: tuple[str, ...],
    motion_density: float,
    accel_noise_density: float,
    gyro_noise_density: float,
) -> dict:
    """cam0-IMU and cam1-IMU calibrated from the data alone on part ``part`` of ``n_parts``
    equal time slices of a real two-camera recording (fixed noise): their ``T_C_I``."""
    from graycal.data.readers import read_dataset
    from graycal.estimate.filter.calib_filter import MotionPrior
    from graycal.estimate.pipeline import CalibrateOptions, calibrate
    from graycal.models.params import NoiseParams

    rec = read_dataset(dataset)
    t0, t1 = float(rec.imu.t_s[0]), float(rec.imu.t_s[-1])
    step = (t1 - t0) / n_parts
    part_rec = rec.window(t0 + part * step, t0 + (part + 1) * step)
    out = {}
    for cam in ("cam0", "cam1"):
        opts = CalibrateOptions(
            camera=cam,
            fixed=fixed or None,
            noise=_reference_noise(NoiseParams(accel_noise_density, gyro_noise_density), False),
            motion=MotionPrior(motion_density, motion_density),
            jobs=1,
        )
        cal, _ = calibrate(part_rec, opts, None, camera_model)
        out[cam] = cal.cameras[cam].T_C_I.tolist()
    return out


def verdict(
    errors: dict, self_check_passed: bool, z_max: float = 3.5, rotation_max_deg: float = 1.0, delay_max_ms: float = 5.0
) -> tuple[str, str, float]:
    """``("right" | "flagged" | "silently wrong", worst parameter, its |error| / sigma)``: right when
    every parameter with a 1-sigma is within ``z_max`` of the truth, the rotation error below
    ``rotation_max_deg`` and the delay error below ``delay_max_ms``; else flagged if the
    self-check failed, silently wrong if it passed. (A right run can still be flagged: a false
    alarm, counted by the caller.)"""
    z = {
        n: abs(e[1] - e[0]) / e[2]
        for n, e in errors.items()
        if np.isfinite(e[2]) and e[2] > 0 and not n.endswith("noise_density")
    }
    worst = max(z, key=z.get) if z else ""
    rot = float(np.linalg.norm([errors[f"rotation_deg[{i}]"][1] for i in range(3)]))
    dt = abs(errors["timeshift_ms"][1] - errors["timeshift_ms"][0])
    right = (not z or z[worst] <= z_max) and rot < rotation_max_deg and dt < delay_max_ms
    if right:
        return "right", worst, z.get(worst, float("nan"))
    return ("flagged" if not self_check_passed else "silently wrong"), worst, z.get(worst, float("nan"))


def family_run(family: str, seed: int, identify: bool = False) -> dict:
    """One recording of a scenario family (``graycal.sim.families``), calibrated as a new user
    would: from the data alone, default options (line delay held for a global shutter; noise
    re-estimated by the refinement's variance components, the filter-likelihood identification
    first with ``identify``). Records the errors, the self-check and the verdict; an input or estimation
    error raised by the pipeline is a refusal, which counts as flagged."""
    from graycal.errors import GraycalError
    from graycal.estimate.options import NoiseMode, NoiseOptions
    from graycal.estimate.pipeline import CalibrateOptions, calibrate
    from graycal.geometry import so3
    from graycal.sim.families import describe, draw_scenario
    from graycal.sim.simulate import simulate

    sc = draw_scenario(family, seed)
    rec, truth = simulate(sc, seed=seed)
    tc = truth.cameras["cam0"]
    fixed = (
        ("line_delay_s",) + (("principal_point",) if tc.camera_model == "pinhole-radial" else ())
        if tc.line_delay_s == 0
        else None
    )
    out: dict = {"seed": seed, "scenario": describe(sc)}
    try:
        cal, _ = calibrate(
            rec,
            CalibrateOptions(
                camera="cam0",
                fixed=fixed,
                noise=NoiseOptions(NoiseMode.IDENTIFY_FILTER if identify else NoiseMode.IDENTIFY),
                jobs=1,
            ),
            None,
            tc.camera_model,
        )
    except GraycalError as e:
        return out | {
            "verdict": "flagged",
            "reasons": [f"refused: {e}"],
            "worst": "",
            "worst_z": float("nan"),
            "rotation_error_deg": float("nan"),
            "initial_rotation_error_deg": float("nan"),
            "initial_timeshift_error_ms": float("nan"),
            "timeshift_error_ms": float("nan"),
            "accel_density_ratio": float("nan"),
            "gyro_density_ratio": float("nan"),
            "runtime_s": float("nan"),
        }
    d = run_of(cal)
    check, ini = d.self_check, d.initialisation
    assert check is not None and ini is not None  # calibrate() initialises from the data and checks its result
    errors = calibration_errors(cal, truth)
    v, worst, z = verdict(errors, check.passed)
    c = cal.cameras["cam0"]
    out["initial_rotation_error_deg"] = float(np.rad2deg(np.linalg.norm(so3.boxminus(ini.T_cam_imu[:3, :3], tc.R_C_I))))
    out["initial_timeshift_error_ms"] = float((ini.timeshift_cam_imu_s - tc.timeshift_cam_imu_s) * 1e3)
    return out | {
        "verdict": v,
        "reasons": list(check.reasons),
        "worst": worst,
        "worst_z": z,
        "errors": errors,
        "rotation_error_deg": float(np.rad2deg(np.linalg.norm(so3.boxminus(c.R_C_I, tc.R_C_I)))),
        "timeshift_error_ms": float((c.timeshift_cam_imu_s - tc.timeshift_cam_imu_s) * 1e3),
        "accel_density_ratio": cal.noise.accel_noise_density / truth.noise.accel_noise_density,
        "gyro_density_ratio": cal.noise.gyro_noise_density / truth.noise.gyro_noise_density,
        "runtime_s": d.total_runtime_s,
        "random_walks_carried": sorted(k for k, w in (d.random_walk_estimates or {}).items() if w.carried),
    }


def summarize_family(values: list[dict], crashed: int = 0) -> list[dict]:
    """Counts per verdict over the runs that finished (``values``) and ``crashed`` runs that
    raised an internal error: right (of which right but flagged: a false alarm), flagged by the
    self-check, refused (the pipeline stopped on the data: on valid data a false refusal),
    silently wrong, crashed."""
    n = len(values)
    count = lambda v: sum(1 for x in values if x["verdict"] == v)  # noqa: E731
    refused = sum(1 for x in values if x["verdict"] == "flagged" and any(r.startswith("refused") for r in x["reasons"]))
    false_alarms = sum(1 for x in values if x["verdict"] == "right" and x["reasons"])
    return [
        {
            "runs": n + crashed,
            "right": count("right"),
            "right but flagged (false alarm)": false_alarms,
            "flagged": count("flagged") - refused,
            "refused": refused,
            "silently wrong": count("silently wrong"),
            "crashed": crashed,
        }
    ]
