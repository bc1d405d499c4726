"""``report.html``: one self-contained page (figures embedded as PNG data URIs) rendered from
the result records: the calibration, each camera's filter result, the recording's IMU."""

from __future__ import annotations

import base64
import html
from datetime import datetime, timezone

import numpy as np

from graycal.estimate.run_record import RunDiagnostics, run_of
from graycal.report import detections, plots
from graycal.report.summary import parameter_table

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1060px;margin:24px auto;color:#222;padding:0 12px}
h1{font-size:22px;margin-bottom:2px} h2{font-size:17px;border-bottom:1px solid #ddd;padding-bottom:3px;margin-top:28px}
.meta{color:#666;font-size:13px} table{border-collapse:collapse;font-size:12.5px;margin:8px 0}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:right} th{background:#f3f3f3} td:first-child,th:first-child{text-align:left}
.warn{background:#fff6e0;border-left:4px solid #e0a000;padding:6px 10px;margin:6px 0;font-size:13px}
.fail{background:#fde8e8;border-left:4px solid #c00;padding:6px 10px;margin:6px 0;font-size:13px}
img{max-width:100%;display:block;margin:6px 0 14px} figure{margin:0} figcaption{font-size:12px;color:#555}
"""


def _img(png: bytes | None, caption: str) -> str:
    if png is None:
        return ""
    b64 = base64.b64encode(png).decode("ascii")
    return f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{b64}"><figcaption>{html.escape(caption)}</figcaption></figure>'


def _fmt(a) -> str:
    if a is None:
        return "fixed"
    a = np.atleast_1d(np.asarray(a, float))
    return ", ".join("fixed" if np.isnan(x) else f"{x:.5g}" for x in a)


def residuals_of(result, stream) -> tuple[np.ndarray, np.ndarray]:
    """Reprojection residuals (measured - predicted, px) and their corners' pixels, for frames
    whose update used every corner (gated frames are left out)."""
    res, uv = [], []
    fi = result.history.frame_index
    if fi is None or stream.corners is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    for rec, f in zip(result.records, fi):
        _, pix, _ = stream.corners.frame(int(f))
        if rec.innovation.size == pix.size:
            res.append(rec.innovation.reshape(-1, 2))
            uv.append(pix)
    if not res:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(res), np.concatenate(uv)


def _camera_residuals(run, stream) -> list[str]:
    """The reprojection figures of one camera: over the image and over time from the final
    refinement's residuals (the console's RMS), or from the filter's innovations without one."""
    resolution = stream.resolution or run.calibration.cameras[run.camera].resolution
    res = None if run.residuals is None else run.residuals.corners.get(run.camera)
    if res is None:
        r, uv = residuals_of(run.result, stream)
        return [
            _img(
                plots.reprojection(r, uv, resolution),
                "Reprojection residuals: the filter's innovations before each update (no refinement ran)",
            )
        ]
    k = res.kept
    caption = (
        f"Reprojection residuals of the final refinement: rms {res.rms_px:.3f} px per coordinate over "
        f"{int(k.sum())} corners ({res.n_rejected} dropped as outliers)"
    )
    return [
        _img(plots.reprojection(res.residual_px[k], res.uv_px[k], resolution), caption),
        _img(plots.reprojection_over_time(res.t_s[k], res.residual_px[k]), "Reprojection error over time"),
    ]


def _imu_residuals(residuals) -> str:
    """The IMU's residuals per axis over time, from the final refinement (shared by a rig's
    cameras, so shown once)."""
    if residuals is None:
        return ""
    m = residuals.imu
    png = plots.imu_axis_residuals(m.t_s, m.gyro_rad_s, m.accel_m_s2, m.gyro_sigma_rad_s, m.accel_sigma_m_s2)
    return "<h2>IMU residuals</h2>" + _img(
        png, "Gyro and accelerometer residuals of the final refinement per IMU axis, ±3σ of its weights dashed"
    )


def _table(cal, truth, camera) -> str:
    if truth is not None and (
        camera not in truth.cameras or truth.cameras[camera].camera_model != cal.cameras[camera].camera_model
    ):
        truth = None  # another lens model than the truth's: its parameters are not comparable one by one
    rows = parameter_table(cal, truth, camera)
    head = (
        "<tr><th>parameter</th><th>estimate</th><th>1σ</th>"
        + ("<th>truth</th><th>error/σ</th>" if truth is not None else "")
        + "</tr>"
    )
    body = []
    for name, est, sd, tr in rows:
        cells = [html.escape(name), _fmt(est), _fmt(sd)]
        if truth is not None:
            cells.append(_fmt(tr))
            if sd is not None and tr is not None:
                sd_ = np.atleast_1d(np.asarray(sd, float))
                err = np.atleast_1d(np.asarray(est, float)) - np.atleast_1d(np.asarray(tr, float))
                cells.append(", ".join(f"{e / s:+.1f}" if s > 0 else "-" for e, s in zip(err, sd_)))
            else:
                cells.append("-")
        body.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return "<table>" + head + "".join(body) + "</table>"


def _inflation(d: RunDiagnostics) -> str:
    """What the 1-sigma column includes: the factors by which the residuals' correlation over
    time inflated the model's 1-sigma, per block (``refine_sigma_inflation``)."""
    inf = None if d.refinement is None else d.refinement.refine_sigma_inflation
    if not inf:
        return ""
    factors = " · ".join(f"{html.escape(k)} {v:.2f}x" for k, v in inf.factors.items())
    return (
        f"<p class='meta'>1σ includes the residuals' correlation over time ({inf.window_s:g}-s windows, "
        f"{inf.clusters} of them; docs/method.md §3b): {factors}</p>"
    )


def _corner_bias(d: RunDiagnostics) -> str:
    """The corner-bias diagnostic (``refine_corner_bias``): per-tag scale by tag size and radial
    offset by image radius of the corners against the calibration, flagged bins marked."""
    record = None if d.refinement is None else d.refinement.refine_corner_bias
    if record is None:
        return ""

    def rows(bins):
        return "".join(
            f"<tr><td>{b.lo_px:g}{'+' if np.isinf(b.hi_px) else '-' + format(b.hi_px, 'g')}</td>"
            f"<td>{b.count}</td><td>{b.mean_px:+.4f}</td><td>{b.std_error_px:.4f}</td>"
            f"<td>{'<b>biased</b>' if b.flagged else ''}</td></tr>"
            for b in bins
        )

    head = "<tr><th>{}</th><th>{}</th><th>observed - model [px]</th><th>1σ of the mean [px]</th><th></th></tr>"
    out = (
        "<h3>Corner-detector bias left in the residuals</h3><p class='meta'>A detector whose tags look larger "
        "or smaller than they are, or whose corners shift with the image radius, leaves this structure; "
        "a bin is flagged above 0.02 px and 5σ (docs/detection.md).</p>"
    )
    if record.shift_sigma is not None:
        verdict = "fails the self-check" if record.shift_sigma > record.relevance else "a warning"
        out += (
            f"<p class='meta'>The flagged bins' bias moved the calibration by {record.shift_sigma:.1f}σ "
            f"(first order, the largest parameter shift in its 1σ): {verdict}.</p>"
        )
    if record.tag_scale:
        out += "<table>" + head.format("tag side [px]", "tags") + rows(record.tag_scale) + "</table>"
    return out + "<table>" + head.format("image radius [px]", "corners") + rows(record.radial) + "</table>"


def _noise_table(cal) -> str:
    """The final densities with 1-sigma; beside them what the filter ran with (its starting or
    filter-likelihood values) when the refinement re-estimated them."""
    if cal.noise is None:
        return ""
    d = run_of(cal)
    r = d.refinement
    nf = r.noise_filter if r is not None and r.noise_variance_components else None
    head = (
        "<tr><th>density</th><th>value</th><th>1σ</th>"
        + ("<th>filter ran with</th><th>its 1σ</th>" if nf else "")
        + "</tr>"
    )
    rows = []
    for k in ("accel_noise_density", "gyro_noise_density", "pixel_noise_std_px"):
        v = getattr(cal.noise, k, None)
        s = cal.noise_std.get(k)
        cells = [k, _fmt(v), "-" if s is None else _fmt(s)]
        if nf:
            cells += [_fmt(nf[k]), "-" if nf.get(f"{k}_std") is None else _fmt(nf[f"{k}_std"])]
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    rw, found = d.random_walks, d.random_walk_estimates or {}
    note = ""
    if rw is not None:
        for sensor in ("accel", "gyro"):
            k, e = f"{sensor}_random_walk", found.get(sensor)
            source = getattr(rw, f"{sensor}_source")
            sd = e.std if e is not None and e.carried and source.startswith("estimated") else None
            cells = [k, _fmt(getattr(rw, k)), "-" if sd is None else _fmt(sd)] + (["-", "-"] if nf else [])
            rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        sources = [f"{s}: {getattr(rw, f'{s}_source')}" for s in ("accel", "gyro")]
        note = f"<p class='meta'>bias random walks: {html.escape('; '.join(sources))}</p>"
    mode = d.noise_mode
    return f"<p>noise: <b>{html.escape(str(mode))}</b></p><table>{head}{''.join(rows)}</table>{note}"


def _self_check(d: RunDiagnostics) -> str:
    check = d.self_check
    if check is None:
        return ""
    if check.passed:
        return "<h2>Self-check: passed</h2><p>The result explains its data and is plausible for a camera and a MEMS IMU (docs/method.md, Self-check).</p>"
    items = "".join(f"<div class='fail'>{html.escape(r)}</div>" for r in check.reasons)
    return f"<h2>Self-check: FAILED</h2><p>Do not use this calibration before you understand these:</p>{items}"


def _rig(cal) -> str:
    """The rig of a joint calibration: each link ``T_cn_cnm1`` (baseline, rotation and translation
    with 1-sigma), each camera's corner fit, and the top and side views of the frames."""
    rig = run_of(cal).rig
    if rig is None:
        return ""
    rows = []
    for k in rig.links:
        rows.append(
            f"<tr><td>{html.escape(k.previous)} → {html.escape(k.camera)}</td>"
            f"<td>{1e3 * k.baseline_m:.3f} ± {1e3 * k.baseline_std_m:.3f}</td><td>{k.rotation_deg:.4f}</td>"
            f"<td>{_fmt(np.degrees(k.rotation_std_rad))}</td><td>{_fmt(1e3 * k.T[:3, 3])}</td>"
            f"<td>{_fmt(1e3 * np.asarray(k.translation_std_m))}</td></tr>"
        )
    head = (
        "<tr><th>T_cn_cnm1</th><th>baseline [mm]</th><th>rotation [deg]</th><th>rotation 1σ [deg]</th>"
        "<th>translation [mm]</th><th>translation 1σ [mm]</th></tr>"
    )
    fit = "".join(
        f"<tr><td>{html.escape(cam)}</td><td>{v.corners - v.corners_rejected}</td><td>{v.corners_rejected}</td>"
        f"<td>{v.reprojection_rms_px:.3f}</td><td>{v.pixel_noise_std_px:.3f}</td><td>{v.frame_whiteness:.2f}</td></tr>"
        for cam, v in rig.per_camera.items()
    )
    fit_head = (
        "<tr><th>camera</th><th>corners used</th><th>rejected</th><th>reprojection rms [px]</th>"
        "<th>corner noise [px]</th><th>frame whiteness</th></tr>"
    )
    T_C_I = {name: c.T_C_I for name, c in cal.cameras.items()}
    return (
        f"<h2>Rig (joint calibration, {len(cal.cameras)} cameras)</h2>"
        f"<p class='meta'>one trajectory and one refinement for every camera · chi2/dof {rig.refine_chi2_per_dof:.3f} · "
        f"{rig.refine_iterations} iterations · {rig.runtime_s:.1f} s</p>"
        f"<table>{head}{''.join(rows)}</table><table>{fit_head}{fit}</table>"
        + _img(plots.rig_top_view(T_C_I), "The rig from above and from the side, in the IMU frame")
    )


def render_report(cal, runs, rec, truth=None) -> str:
    """The whole page as a string."""
    d = run_of(cal)
    parts = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>graycal report</title><style>{_CSS}</style></head><body>",
        "<h1>graycal calibration report</h1>",
        f"<p class='meta'>{html.escape(str(rec.source))} · {len(rec.imu)} IMU samples at {rec.imu.rate_hz:.0f} Hz · "
        f"cameras {', '.join(r.camera for r in runs)} · generated {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}</p>",
    ]
    parts.append(_self_check(d))
    warnings = list(d.warnings)
    if warnings:
        parts.append("<h2>Warnings</h2>" + "".join(f"<div class='warn'>{html.escape(w)}</div>" for w in warnings))
    parts.append(_rig(cal))
    if d.target_points is not None:
        s = d.target_points.summary_mm()
        parts.append(
            "<h2>Target</h2><p>The corners' target points are the cameras-only calibration's released ones "
            f"({d.target_points.ids.size} corners, {s['rms_in_plane_mm']:.2f} mm rms in the plane and "
            f"{s['rms_normal_mm']:.2f} mm along its normal from the specification, at most {s['max_mm']:.2f} mm).</p>"
        )
    parts.append("<h2>Noise</h2>" + _noise_table(cal))
    parts.append(
        _img(
            plots.noise_criterion(
                [] if d.noise_identification is None else d.noise_identification.noise_evaluations,
                {k: getattr(cal.noise, k) for k in ("accel_noise_density", "gyro_noise_density")} if cal.noise else {},
            ),
            "Maximum-likelihood criterion of the IMU noise densities",
        )
    )
    parts.append(_imu_residuals(runs[0].residuals))
    for run in runs:
        cam = run.camera
        rd = run_of(run.calibration)
        stream = rec.cameras[cam]
        parts.append(f"<h2>{html.escape(cam)} - IMU</h2>")
        timings = rd.timings_s
        parts.append(
            "<p class='meta'>"
            + " · ".join(
                [
                    f"corners {html.escape(run.corners)}",
                    f"{run.result.n_frames_used} frames, {run.result.n_corners_used} corners used, {run.result.n_corners_gated} gated",
                    f"reprojection rms {rd.reprojection_rms_px:.3f} px"
                    + (" (final refinement)" if run.residuals is not None else " (filter)"),
                    f"NIS/dof {run.result.nis_mean_per_dof:.2f}",
                ]
                + [f"{k.replace('_s', '')} {v:.1f} s" for k, v in timings.items()]
            )
            + "</p>"
        )
        parts.append(_table(run.calibration, truth, cam))
        parts.append(_inflation(rd))
        parts.append(_corner_bias(rd))
        parts.append(
            _img(plots.convergence(run.result.history), "Estimates over time with ±3σ (minus the final estimate)")
        )
        parts.append(_img(detections.contact_sheet(stream), "Detected corners on frames spread over the recording"))
        parts += _camera_residuals(run, stream)
        imu = run.result.imu_records
        parts.append(
            _img(
                plots.imu_residuals(
                    np.array([x.t_s for x in imu]), np.array([x.nis for x in imu]), imu[0].dof if imu else 6
                ),
                "The filter's IMU updates (normalised innovations, before the refinement)",
            )
        )
        init = rd.initialisation
        parts.append(
            _img(
                plots.time_delay_correlation(
                    None if init is None else init.correlation_lag_s,
                    None if init is None else init.correlation,
                    0.0 if init is None else init.timeshift_cam_imu_s,
                ),
                "Time delay from the angular-speed correlation",
            )
        )
        parts.append(
            _img(
                plots.excitation(
                    rec.imu.gyro_rad_s, rec.imu.accel_m_s2, None if init is None else init.rotation_rms_deg
                ),
                "Excitation per axis",
            )
        )
    parts.append("</body></html>")
    return "\n".join(p for p in parts if p)
