"""Terminal summary: a table of estimate / 1-sigma (/ truth / error) per parameter."""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.table import Table

from graycal.estimate.run_record import run_of
from graycal.models.params import Calibration


def parameter_table(
    cal: Calibration, truth: Calibration | None = None, camera: str = "cam0"
) -> list[tuple[str, np.ndarray, np.ndarray | None, np.ndarray | None]]:
    """Rows ``(name, estimate, 1-sigma, truth)`` in display units (deg, mm, ms, us, px, rad/s,
    m/s^2; ``[-]`` for the dimensionless), each name ending with its unit in brackets."""
    from graycal.geometry import matrix_to_euler_xyz_deg

    c = cal.cameras[camera]
    s = cal.camera_std.get(camera)
    t = truth.cameras[camera] if truth is not None and camera in truth.cameras else None
    deg = 180.0 / np.pi
    rows = [
        (
            "R_C_I euler xyz [deg]",
            matrix_to_euler_xyz_deg(c.R_C_I),
            None if s is None else s.rotation_rad * deg,
            None if t is None else matrix_to_euler_xyz_deg(t.R_C_I),
        ),
        (
            "t_C_I [mm]",
            c.t_C_I * 1e3,
            None if s is None else s.translation_m * 1e3,
            None if t is None else t.t_C_I * 1e3,
        ),
        (
            "timeshift [ms]",
            np.array([c.timeshift_cam_imu_s * 1e3]),
            None if s is None else np.array([s.timeshift_cam_imu_s]) * 1e3,
            None if t is None else np.array([t.timeshift_cam_imu_s * 1e3]),
        ),
        ("intrinsics [px]", c.intrinsics, None if s is None else s.intrinsics, None if t is None else t.intrinsics),
        ("distortion [-]", c.distortion, None if s is None else s.distortion, None if t is None else t.distortion),
        (
            "line delay [us]",
            np.array([c.line_delay_s * 1e6]),
            None if s is None else np.array([s.line_delay_s]) * 1e6,
            None if t is None else np.array([t.line_delay_s * 1e6]),
        ),
    ]
    for sensor, label, bias_unit in (("gyroscope", "gyro", "rad/s"), ("accelerometer", "accel", "m/s^2")):
        for part, unit in (("scale", "-"), ("misalignment", "-"), ("bias", bias_unit)):
            est = getattr(getattr(cal.imu, sensor), part)
            sd = None if cal.imu_std is None else getattr(getattr(cal.imu_std, sensor), part)
            tr = None if truth is None else getattr(getattr(truth.imu, sensor), part)
            rows.append((f"{label} {part} [{unit}]", est, sd, tr))
    gs = None if cal.imu_std is None else cal.imu_std.gravity_in_target
    rows.append(
        (
            "gravity in target [m/s^2]",
            cal.imu.gravity_in_target,
            gs,
            None if truth is None else truth.imu.gravity_in_target,
        )
    )
    return rows


def _fmt(a, digits: int = 5) -> str:
    if a is None:
        return ""
    a = np.atleast_1d(np.asarray(a, dtype=float))
    return " ".join("fixed" if not np.isfinite(v) else f"{v:.{digits}g}" for v in a)


def print_self_check(console: Console, cal: Calibration) -> None:
    """The self-check verdict, first: passed, or each reason on its own line."""
    check = run_of(cal).self_check
    if check is None:
        return
    if check.passed:
        console.print(
            "[green]self-check passed[/green]: the result explains its data and is plausible for a camera and a MEMS IMU"
        )
        return
    console.print("[bold red]self-check FAILED[/bold red] - do not use this calibration without looking at the report:")
    for reason in check.reasons:
        console.print(f"  - {reason}")


def print_summary(console: Console, cal: Calibration, truth: Calibration | None = None, camera: str = "cam0") -> None:
    table = Table(title=f"calibration of {camera} and the IMU", show_lines=False)
    table.add_column("parameter")
    table.add_column("estimate", justify="right")
    table.add_column("1-sigma", justify="right")
    if truth is not None:
        table.add_column("truth", justify="right")
        table.add_column("error / sigma", justify="right")
    model = cal.cameras[camera].camera()
    for name, est, sd, tr in parameter_table(cal, truth, camera):
        est = np.atleast_1d(est)
        if name.startswith("intrinsics"):
            labels = list(model.intrinsic_names)
        elif name.startswith("distortion"):
            labels = list(model.distortion_names)
        elif "misalignment" in name:
            labels = ["m1", "m2", "m3"]
        else:
            labels = [""] if est.size == 1 else ["x", "y", "z"]
        for i, lab in enumerate(labels):
            pick = lambda a: None if a is None else np.atleast_1d(a)[i]  # noqa: E731
            row = [f"{name} {lab}".strip() if i == 0 or not lab else f"  {lab}", _fmt(pick(est), 6), _fmt(pick(sd), 2)]
            if truth is not None:
                ratio = None
                if tr is not None and sd is not None:
                    with np.errstate(invalid="ignore", divide="ignore"):
                        ratio = abs(float(pick(est)) - float(pick(tr))) / float(pick(sd))
                row += [_fmt(pick(tr), 6), _fmt(ratio, 2)]
            table.add_row(*row)
    console.print(table)
    d = run_of(cal)
    r = d.refinement
    if cal.noise is not None:
        n = cal.noise
        mode = d.noise_mode
        parts = []
        for field, label, unit in (
            ("accel_noise_density", "accel", "m/s^2/sqrt(Hz)"),
            ("gyro_noise_density", "gyro", "rad/s/sqrt(Hz)"),
        ):
            text = f"{label} {getattr(n, field):.4g}"
            if field in cal.noise_std:
                text += f" +- {cal.noise_std[field]:.2g}"
            if truth is not None and truth.noise is not None:
                text += f" (truth {getattr(truth.noise, field):.4g})"
            parts.append(text + f" {unit}")
        console.print(f"noise ({mode}): " + ", ".join(parts) + f"; pixel {n.pixel_noise_std_px:.3g} px")
        nf = None if r is None else r.noise_filter
        if r is not None and r.noise_variance_components and nf:
            console.print(
                f"  the filter ran with accel {nf['accel_noise_density']:.4g}, gyro {nf['gyro_noise_density']:.4g}, "
                f"pixel {nf['pixel_noise_std_px']:.3g} px ({mode})"
            )
        walks = random_walk_line(d.random_walk_estimates)
        if walks:
            console.print(walks)
    if d.timings_s:
        console.print("stages: " + ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in d.timings_s.items()))
    if r is not None:
        groups = ", ".join(f"{k} {g.chi2:.3f}" for k, g in r.refine_groups.items())
        console.print(
            f"refinement: chi2 per redundancy {groups}; {r.refine_iterations} iterations in {r.refine_reweightings + 1} "
            f"solves, {r.refine_corners_rejected} outlying corners dropped ({r.refine_status})"
        )
    if d.target_points is not None:
        s = d.target_points.summary_mm()
        console.print(
            f"target: the cameras-only calibration's released corners ({d.target_points.ids.size}; "
            f"rms {s['rms_in_plane_mm']:.2f} mm in the plane, {s['rms_normal_mm']:.2f} mm along its normal from the specification)"
        )
    f = d.filter
    console.print(
        f"frames {f.frames_used}, corners {f.corners_used} ({f.corners_gated} gated), "
        f"reprojection rms {d.reprojection_rms_px:.3f} px, camera NIS/dof {f.nis_mean:.3f}, "
        f"IMU NIS/dof {f.imu_nis_mean:.3f}, filter {f.filter_runtime_s:.1f} s"
    )


def random_walk_line(found: dict | None) -> str:
    """One line on the bias random walks the refinement's residuals carry (or bound): ``found``
    maps each sensor to its ``RandomWalkEstimate`` (``RunDiagnostics.random_walk_estimates``)."""
    if not found:
        return ""
    parts = []
    for sensor, unit in (("accel", "m/s^3/sqrt(Hz)"), ("gyro", "rad/s^2/sqrt(Hz)")):
        e = found[sensor]
        if e.carried:
            sd = e.std
            parts.append(f"{sensor} {e.value:.3g}" + ("" if sd is None or sd != sd else f" +- {sd:.2g}") + f" {unit}")
        else:
            bound = "" if e.upper_95 is None or not np.isfinite(e.upper_95) else f", below {e.upper_95:.3g} (95 %)"
            parts.append(f"{sensor} not carried{bound}: the stated prior is written")
    return "bias random walk from the residuals: " + "; ".join(parts)


def print_rig(console: Console, cal: Calibration) -> None:
    """One line per link of a jointly calibrated rig: baseline and rotation with 1-sigma."""
    rig = run_of(cal).rig
    for k in () if rig is None else rig.links:
        console.print(
            f"rig {k.previous} -> {k.camera} (T_cn_cnm1, one refinement): baseline "
            f"{1e3 * k.baseline_m:.2f} ± {1e3 * k.baseline_std_m:.3f} mm, rotation {k.rotation_deg:.3f} deg "
            f"(1σ {np.degrees(np.max(k.rotation_std_rad)):.4f} deg)"
        )
