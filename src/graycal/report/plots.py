"""The report's figures (matplotlib, Agg backend), each from result records only, returned as
PNG bytes. A figure whose records are missing (no noise identification, fixed blocks) is None."""

from __future__ import annotations

import io

import numpy as np

# display name, block, scale to display units, unit
CONVERGENCE_BLOCKS = (
    ("rotation R_C_I", "R_C_I", 180.0 / np.pi, "deg"),
    ("translation t_C_I", "t_C_I", 1e3, "mm"),
    ("time delay", "timeshift_cam_imu_s", 1e3, "ms"),
    ("focal length", "focal", 1.0, "px"),
    ("distortion", "distortion", 1.0, ""),
    ("line delay", "line_delay_s", 1e6, "us"),
    ("gyro bias", "gyro_bias", 1.0, "rad/s"),
    ("accel bias", "accel_bias", 1.0, "m/s^2"),
)


def new_figure(nrows=1, ncols=1, size=(7.5, 3.2)):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(nrows, ncols, figsize=size, squeeze=False)
    return plt, fig, ax


def figure_png(plt, fig) -> bytes:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def convergence(history, truth_values: dict | None = None) -> bytes | None:
    """Error of each block (against the truth, or the final estimate) with its ±3-sigma band
    over time, as the reference text's Figure 6."""
    names = [b for b in CONVERGENCE_BLOCKS if b[1] in history.values]
    if not names:
        return None
    plt, fig, ax = new_figure((len(names) + 1) // 2, 2, (10, 2.1 * ((len(names) + 1) // 2)))
    t = history.t_s
    for a, (label, key, scale, unit) in zip(ax.ravel(), names):
        v = np.asarray(history.values[key], float)
        ref = truth_values.get(key) if truth_values else None
        ref = v[-1] if ref is None else np.asarray(ref, float)
        err = (v - ref) * scale
        sig = np.asarray(history.sigma[key], float) * scale
        for i in range(err.shape[1]):
            line = a.plot(t, err[:, i], lw=0.9)[0]
            if i < sig.shape[1]:
                a.fill_between(t, -3 * sig[:, i], 3 * sig[:, i], color=line.get_color(), alpha=0.12)
        a.set_title(f"{label} [{unit}] {'error vs truth' if truth_values else 'minus final'} ±3σ", fontsize=8)
        lim = 4 * np.nanmax(sig[len(sig) // 3 :]) if sig.size and np.isfinite(sig).any() else None
        if lim and lim > 0:
            a.set_ylim(-lim, lim)
        a.tick_params(labelsize=7)
    for a in ax.ravel()[len(names) :]:
        a.axis("off")
    return figure_png(plt, fig)


def reprojection(residual_px: np.ndarray, uv_px: np.ndarray, resolution) -> bytes | None:
    """Residuals over the image (arrows scaled x20, coloured by row) and their histogram."""
    if residual_px.size == 0:
        return None
    plt, fig, ax = new_figure(1, 2, (10, 3.6))
    a = ax[0, 0]
    sc = a.scatter(uv_px[:, 0], uv_px[:, 1], c=uv_px[:, 1], s=2, cmap="viridis")
    step = max(1, uv_px.shape[0] // 3000)
    a.quiver(
        uv_px[::step, 0],
        uv_px[::step, 1],
        residual_px[::step, 0],
        -residual_px[::step, 1],
        angles="xy",
        scale_units="xy",
        scale=1 / 20,
        width=0.002,
        color="k",
        alpha=0.5,
    )
    if resolution:
        a.set_xlim(0, resolution[0])
        a.set_ylim(resolution[1], 0)
    a.set_title("reprojection residuals over the image (x20), colour = row", fontsize=8)
    fig.colorbar(sc, ax=a, label="row [px]")
    norm = np.linalg.norm(residual_px, axis=1)
    ax[0, 1].hist(residual_px.ravel(), bins=80, color="tab:blue", alpha=0.8)
    ax[0, 1].set_title(
        f"residual per coordinate [px]: rms {np.sqrt(np.mean(residual_px**2)):.3f}, median |r| {np.median(norm):.3f}",
        fontsize=8,
    )
    return figure_png(plt, fig)


def reprojection_over_time(t_s: np.ndarray, residual_px: np.ndarray) -> bytes | None:
    """Reprojection error per frame over time: every corner's |r| (grey) and each frame's RMS
    per coordinate (blue), so a stretch of the recording that the model fits badly (blur, a
    fast turn under the rolling shutter) stands out."""
    if residual_px.size == 0:
        return None
    norm = np.linalg.norm(residual_px, axis=1)
    frames, inverse = np.unique(t_s, return_inverse=True)
    rms = np.sqrt(np.bincount(inverse, np.sum(residual_px**2, axis=1)) / (2.0 * np.bincount(inverse)))
    plt, fig, ax = new_figure(1, 1, (10, 2.6))
    step = max(1, norm.size // 40000)
    ax[0, 0].plot(t_s[::step] - t_s[0], norm[::step], ".", ms=1, color="0.6", label="|r| per corner")
    ax[0, 0].plot(frames - t_s[0], rms, lw=0.8, color="tab:blue", label="RMS per frame")
    ax[0, 0].set_ylim(0, max(float(np.percentile(norm, 99.9)), float(rms.max())) * 1.05)
    ax[0, 0].set_xlabel("time since the first frame [s]", fontsize=8)
    ax[0, 0].set_ylabel("[px]", fontsize=8)
    ax[0, 0].legend(fontsize=7, loc="upper right")
    ax[0, 0].set_title("reprojection error over time", fontsize=8)
    return figure_png(plt, fig)


def imu_axis_residuals(t_s, gyro_rad_s, accel_m_s2, gyro_sigma_rad_s: float, accel_sigma_m_s2: float) -> bytes | None:
    """Gyro and accelerometer residuals (measured minus predicted) per IMU axis over time, with
    the ±3-sigma band of the weights the fit used: residuals outside it, or a slow wander of
    the mean, are what a wrong noise density or an unmodelled bias drift leave."""
    if t_s is None or len(t_s) == 0:
        return None
    t = np.asarray(t_s, float) - float(t_s[0])
    step = max(1, t.size // 20000)
    plt, fig, ax = new_figure(2, 3, (10, 4.4))
    for row, (res, sigma, name, unit) in enumerate(
        ((gyro_rad_s, gyro_sigma_rad_s, "gyro", "rad/s"), (accel_m_s2, accel_sigma_m_s2, "accel", "m/s^2"))
    ):
        res = np.asarray(res, float)
        for k, axis in enumerate("xyz"):
            a = ax[row, k]
            a.plot(t[::step], res[::step, k], lw=0.4, color=("tab:red", "tab:green", "tab:blue")[k])
            for sgn in (-3, 3):
                a.axhline(sgn * sigma, color="k", ls="--", lw=0.7)
            rms = float(np.sqrt(np.mean(res[:, k] ** 2)))
            a.set_title(f"{name} {axis} [{unit}]: rms {rms:.3g}, 3σ {3 * sigma:.3g}", fontsize=8)
            a.tick_params(labelsize=7)
            if row == 1:
                a.set_xlabel("time [s]", fontsize=8)
    return figure_png(plt, fig)


def imu_residuals(t_s: np.ndarray, nis: np.ndarray, dof: int = 6) -> bytes | None:
    """IMU residuals as the filter sees them: the normalised innovation squared of every
    gyro + accelerometer update (histogram against its chi-square density with ``dof`` degrees
    of freedom, and its running mean over time; a consistent filter with the right noise
    densities gives mean ``dof``)."""
    if nis.size == 0:
        return None
    from scipy.stats import chi2

    plt, fig, ax = new_figure(1, 2, (10, 3.0))
    hi = max(float(np.percentile(nis, 99.5)), float(chi2.ppf(0.995, dof)))  # both the data and the reference in view
    ax[0, 0].hist(nis, bins=100, range=(0, hi), density=True, alpha=0.7, label=f"mean {nis.mean():.2f}")
    x = np.linspace(0, hi, 200)
    ax[0, 0].plot(x, chi2.pdf(x, dof), "k", lw=1, label=f"chi-square({dof})")
    ax[0, 0].legend(fontsize=7)
    ax[0, 0].set_title("IMU update NIS (gyro + accel innovations, normalised)", fontsize=8)
    w = max(1, nis.size // 200)
    run = np.convolve(nis, np.ones(w * 5) / (w * 5), mode="same")
    ax[0, 1].plot(t_s, run, lw=0.8)
    ax[0, 1].axhline(dof, color="k", ls="--", lw=0.8)
    ax[0, 1].set_xlabel("time [s]", fontsize=8)
    ax[0, 1].set_title("IMU NIS, running mean", fontsize=8)
    return figure_png(plt, fig)


def noise_criterion(evaluations: list[dict], optimum: dict) -> bytes | None:
    """The identification criterion at every evaluated noise setting, and the optimum."""
    if not evaluations:
        return None
    keys = [k for k in ("accel_noise_density", "gyro_noise_density") if k in evaluations[0]]
    plt, fig, ax = new_figure(1, len(keys), (10, 3.2))
    J = np.array([e["criterion"] for e in evaluations])
    for a, k in zip(ax.ravel(), keys):
        x = np.array([e[k] for e in evaluations])
        a.scatter(x, J - J.min(), c=np.arange(J.size), cmap="plasma", s=14)
        a.axvline(optimum.get(k, np.nan), color="k", ls="--", lw=0.8)
        a.set_xscale("log")
        a.set_yscale("symlog", linthresh=1.0)
        a.set_ylim(bottom=0.0)
        a.set_xlabel(k, fontsize=8)
        a.set_ylabel("criterion - min", fontsize=8)
        a.set_title("noise criterion (colour = evaluation order), optimum dashed", fontsize=8)
    return figure_png(plt, fig)


def time_delay_correlation(lag_s, corr, chosen_s) -> bytes | None:
    if lag_s is None or len(lag_s) == 0:
        return None
    plt, fig, ax = new_figure(1, 1, (7.5, 2.6))
    ax[0, 0].plot(np.asarray(lag_s) * 1e3, corr, lw=0.9)
    ax[0, 0].axvline(chosen_s * 1e3, color="k", ls="--", lw=0.8)
    ax[0, 0].set_xlabel("time delay [ms]", fontsize=8)
    ax[0, 0].set_title("angular-speed correlation (initialisation)", fontsize=8)
    return figure_png(plt, fig)


def excitation(gyro_rad_s: np.ndarray, accel_m_s2: np.ndarray, rotation_rms_deg) -> bytes:
    """Per-axis excitation: gyro rms, accelerometer std, and the rotation about the camera axes
    where the initialisation measured it (a run from ``--initial`` has no such record: two panels)."""
    panels = [
        (np.sqrt(np.mean(gyro_rad_s**2, axis=0)), "gyro rms [rad/s] (IMU axes)"),
        (np.std(accel_m_s2, axis=0), "accel std [m/s^2] (IMU axes)"),
    ]
    if rotation_rms_deg is not None:
        panels.append((np.asarray(rotation_rms_deg, float), "rotation rms [deg] (camera axes)"))
    plt, fig, ax = new_figure(1, len(panels), (3.4 * len(panels), 2.6))
    for a, (vals, title) in zip(ax.ravel(), panels):
        a.bar(["x", "y", "z"], vals, color=["tab:red", "tab:green", "tab:blue"])
        a.set_title(title, fontsize=8)
    return figure_png(plt, fig)


def rig_top_view(T_C_I: dict) -> bytes | None:
    """The rig seen from above the IMU frame (its x-y plane) and from its side (x-z): the IMU
    axes at the origin, each camera's centre ``c_I = -R_C_Iᵀ t_C_I`` with its optical axis
    ``R_C_Iᵀ e_z`` (and x axis, red), in mm, on equal axes."""
    if len(T_C_I) < 2:
        return None
    cams = {}
    for name, T in T_C_I.items():
        R, t = np.asarray(T)[:3, :3], np.asarray(T)[:3, 3]
        cams[name] = (-R.T @ t * 1e3, R.T @ np.array([0.0, 0.0, 1.0]), R.T @ np.array([1.0, 0.0, 0.0]))
    centres = np.array([c for c, _, _ in cams.values()] + [np.zeros(3)])
    span = max(float(np.ptp(centres, axis=0).max()), 20.0)
    arrow = 0.35 * span
    tips = np.array([c + arrow * z for c, z, _ in cams.values()])
    pts = np.vstack([centres, tips, np.eye(3) * 0.3 * span])
    mid = 0.5 * (pts.max(axis=0) + pts.min(axis=0))
    half = 0.5 * float(np.ptp(pts, axis=0).max()) * 1.2 + 1.0
    plt, fig, ax = new_figure(1, 2, (10, 4.6))
    for a, (i, j, h, v) in zip(ax[0], ((0, 1, "x", "y"), (0, 2, "x", "z"))):
        for k, col in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
            e = np.eye(3)[k] * 0.3 * span
            a.annotate("", (e[i], e[j]), (0, 0), arrowprops={"arrowstyle": "->", "color": col, "lw": 1.2})
        a.text(0, 0, "IMU ", fontsize=8, ha="right", va="top")
        for name, (c, z, x) in cams.items():
            a.plot(c[i], c[j], "ko", ms=4)
            tip = c + arrow * z
            a.annotate("", (tip[i], tip[j]), (c[i], c[j]), arrowprops={"arrowstyle": "->", "lw": 1.4})
            a.plot([c[i], c[i] + 0.5 * arrow * x[i]], [c[j], c[j] + 0.5 * arrow * x[j]], color="tab:red", lw=0.8)
            a.text(c[i], c[j], f" {name}", fontsize=8)
        a.set_xlim(mid[i] - half, mid[i] + half)
        a.set_ylim(mid[j] - half, mid[j] + half)
        a.set_aspect("equal", adjustable="box")
        a.set_xlabel(f"{h}_I [mm]")
        a.set_ylabel(f"{v}_I [mm]")
        a.grid(alpha=0.3)
        a.set_title(
            f"{'top' if v == 'y' else 'side'} view ({h}-{v} of the IMU frame); black arrows: optical axes", fontsize=8
        )
    return figure_png(plt, fig)
