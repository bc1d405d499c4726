"""Generate a recording and its truth from a :class:`Scenario`.

- IMU samples at ``k / rate_hz`` (IMU clock, seconds from the first sample) come from the exact
  body rate and acceleration of the trajectory through the IMU model (``models.imu``), plus
  white noise of standard deviation ``density * sqrt(rate_hz)`` and optional bias random walks
  (per-sample step ``random_walk * sqrt(1 / rate_hz)``).
- Frames are stamped ``k / camera_rate_hz`` on the camera clock. Every corner is observed at the
  time of its own image row, the fixed point ``v = row(t_cam + timeshift + v * line_delay)``
  (``models.rolling_shutter.solve_row_times``); Gaussian pixel noise is added afterwards.
  Corners outside the image or the model's valid domain are not observed.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from graycal.data.recording import CameraStream, CornerObservations, ImuSamples, Recording, seconds_since
from graycal.geometry import euler_xyz_deg_to_matrix, make_transform
from graycal.models.camera import make_camera
from graycal.models.imu import TriadIntrinsics, accel_measurement, discretise_density, gyro_measurement
from graycal.models.params import Calibration, CameraCalibration, ImuCalibration, NoiseParams
from graycal.models.rolling_shutter import solve_row_times
from graycal.sim.scenario import DEG, CameraScenario, Scenario, StereoScenario
from graycal.sim.trajectory import SinusoidTrajectory
from graycal.targets import AprilGrid, Charuco, Checkerboard, Target

SIM_T0_NS = 1_600_000_000_000_000_000
_EDGE_MARGIN_S = 0.02


def _triad(t) -> TriadIntrinsics:
    return TriadIntrinsics(scale=t.scale, misalignment=t.misalignment, bias=t.bias)


def rig_of(sc: Scenario, stereo: bool = False, rig: tuple[StereoScenario, ...] | None = None):
    """The cameras after camera 0: ``rig`` if given, else the scenario's camera 1 with ``stereo``."""
    return tuple(rig) if rig is not None else ((sc.stereo,) if stereo else ())


def truth_from_scenario(
    sc: Scenario, stereo: bool = False, rig: tuple[StereoScenario, ...] | None = None
) -> Calibration:
    """The true calibration of a scenario (camera 1 only with ``stereo``, cameras 1..N with ``rig``)."""
    T_C0_I = make_transform(euler_xyz_deg_to_matrix(sc.extrinsics.rotation_euler_xyz_deg), sc.extrinsics.translation_m)

    def cam(c: CameraScenario, T_C_I, offset_s: float = 0.0) -> CameraCalibration:
        return CameraCalibration(
            camera_model=c.camera_model,
            resolution=c.resolution,
            intrinsics=c.intrinsics,
            distortion=c.distortion,
            T_C_I=T_C_I,
            timeshift_cam_imu_s=sc.extrinsics.timeshift_cam_imu_s + offset_s,
            line_delay_s=c.line_delay_s,
        )

    cameras = {"cam0": cam(sc.camera, T_C0_I)}
    for k, spec in enumerate(rig_of(sc, stereo, rig), start=1):
        T_C0_Ck = make_transform(euler_xyz_deg_to_matrix(spec.rotation_euler_xyz_deg), spec.translation_m)
        cameras[f"cam{k}"] = cam(spec.camera, np.linalg.inv(T_C0_Ck) @ T_C0_I, spec.timeshift_offset_s)
    imu = ImuCalibration(_triad(sc.imu.accelerometer), _triad(sc.imu.gyroscope), sc.imu.gravity_in_target)
    noise = NoiseParams(
        accel_noise_density=sc.imu.accel_noise_density,
        gyro_noise_density=sc.imu.gyro_noise_density,
        accel_random_walk=sc.imu.accel_random_walk,
        gyro_random_walk=sc.imu.gyro_random_walk,
        pixel_noise_std_px=sc.camera.pixel_noise_std_px,
    )
    return Calibration(cameras=cameras, imu=imu, noise=noise, diagnostics={"scenario": sc.name})


def target_of(sc: Scenario) -> Target:
    t = sc.target
    if t.kind == "aprilgrid":
        return AprilGrid(t.rows, t.cols, t.spacing_m, t.tag_spacing)
    if t.kind == "charuco":
        return Charuco(t.cols + 1, t.rows + 1, t.spacing_m, t.marker_ratio * t.spacing_m, t.dictionary)
    return Checkerboard(t.rows, t.cols, t.spacing_m, t.spacing_m)


def trajectory_of(sc: Scenario, truth: Calibration) -> SinusoidTrajectory:
    """The scenario's trajectory: the camera faces the target (z = 0 plane) from its printed
    side (``-z`` for checkerboard and ChArUco, ``+z`` for Kalibr's AprilGrid; the camera's y axis
    then points along ``+y_W`` or ``-y_W``)."""
    target = target_of(sc)
    w, h = target.size_m()
    m = sc.motion
    cam0 = truth.cameras["cam0"]
    side = target.face_z_sign
    return SinusoidTrajectory(
        R_W_C0=np.eye(3) if side < 0 else np.diag([1.0, -1.0, -1.0]),
        c0_W=np.array([w / 2.0, h / 2.0, side * m.distance_m]),  # facing the board's centre
        R_C_I=cam0.R_C_I,
        t_C_I=cam0.t_C_I,
        distance_m=m.distance_m,
        tracking_gain=m.tracking_gain,
        rot_amp_rad=tuple(a * DEG for a in m.rotation_amplitude_deg),
        rot_freq_hz=m.rotation_frequency_hz,
        rot_phase_rad=m.rotation_phase_rad,
        trans_amp_m=m.translation_amplitude_m,
        trans_freq_hz=m.translation_frequency_hz,
        trans_phase_rad=m.translation_phase_rad,
        rot2_amp_rad=tuple(a * DEG for a in m.rotation_amplitude2_deg),
        rot2_freq_hz=m.rotation_frequency2_hz,
        rot2_phase_rad=m.rotation_phase2_rad,
        trans2_amp_m=m.translation_amplitude2_m,
        trans2_freq_hz=m.translation_frequency2_hz,
        trans2_phase_rad=m.translation_phase2_rad,
    )


def simulate_imu(sc: Scenario, traj: SinusoidTrajectory, truth: Calibration, rng: np.random.Generator) -> ImuSamples:
    n = int(round(sc.duration_s * sc.imu.rate_hz)) + 1
    t = seconds_since(np.round(np.arange(n) * (1e9 / sc.imu.rate_hz)).astype(np.int64), 0)
    s = traj.state(t)
    imu = truth.imu
    gyro = gyro_measurement(s.omega_I, imu.gyroscope)
    accel = accel_measurement(s.R_W_I, s.a_W_I, imu.gravity_in_target, imu.accelerometer)
    dt = 1.0 / sc.imu.rate_hz
    gyro = gyro + rng.normal(0.0, discretise_density(sc.imu.gyro_noise_density, sc.imu.rate_hz), (n, 3))
    accel = accel + rng.normal(0.0, discretise_density(sc.imu.accel_noise_density, sc.imu.rate_hz), (n, 3))
    if sc.imu.gyro_random_walk > 0:
        gyro = gyro + np.cumsum(rng.normal(0.0, sc.imu.gyro_random_walk * np.sqrt(dt), (n, 3)), axis=0)
    if sc.imu.accel_random_walk > 0:
        accel = accel + np.cumsum(rng.normal(0.0, sc.imu.accel_random_walk * np.sqrt(dt), (n, 3)), axis=0)
    return ImuSamples(t, gyro, accel)


def frame_stamps(sc: Scenario, cam: CameraCalibration, rate_hz: float = 0.0) -> np.ndarray:
    """Camera-clock stamps on the ``k / rate`` grid (``rate_hz``, 0: the scenario's camera rate)
    whose every row lies inside the IMU range."""
    rate = rate_hz or sc.camera_rate_hz
    readout = cam.resolution[1] * cam.line_delay_s
    lo = _EDGE_MARGIN_S - cam.timeshift_cam_imu_s
    hi = sc.duration_s - _EDGE_MARGIN_S - cam.timeshift_cam_imu_s - readout
    k = np.arange(int(np.ceil(lo * rate)), int(np.floor(hi * rate)) + 1)
    return seconds_since(np.round(k * (1e9 / rate)).astype(np.int64), 0)


def simulate_corners(
    traj: SinusoidTrajectory,
    cam: CameraCalibration,
    t_cam_s: np.ndarray,
    ids: np.ndarray,
    p_W: np.ndarray,
    pixel_noise_px: float,
    rng: np.random.Generator,
) -> CornerObservations:
    """Rolling-shutter corner observations of every target point in every frame."""
    model = make_camera(cam.camera_model, cam.intrinsics, cam.distortion)
    F, N = t_cam_s.size, ids.size
    t_all = np.repeat(t_cam_s, N)
    p_all = np.tile(p_W, (F, 1))
    R_C_I, t_C_I = cam.R_C_I, cam.t_C_I

    def project_at(t):
        R_W_I, p_W_I = traj.pose_W_I(t)
        p_I = np.einsum("nji,nj->ni", R_W_I, p_all - p_W_I)
        p_C = p_I @ R_C_I.T + t_C_I
        uv, valid = model.project(p_C)
        return uv, valid

    w, h = cam.resolution
    rows, t_rows = solve_row_times(
        lambda t: project_at(t)[0][:, 1], t_all, cam.timeshift_cam_imu_s, cam.line_delay_s, image_rows=h
    )
    seen = np.isfinite(t_rows)
    t_rows = np.where(seen, t_rows, t_all)
    uv, valid = project_at(t_rows)
    valid &= seen
    inside = valid & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    noisy = uv + rng.normal(0.0, pixel_noise_px, uv.shape)
    frame = np.repeat(np.arange(F), N)
    keep = np.flatnonzero(inside)
    return CornerObservations.from_frame_index(F, frame[keep], np.tile(ids, F)[keep], noisy[keep], p_all[keep])


def simulate(
    sc: Scenario, seed: int = 0, stereo: bool = False, rig: tuple[StereoScenario, ...] | None = None
) -> tuple[Recording, Calibration]:
    """Simulate ``sc`` (with camera 1 for ``stereo``, or the cameras of ``rig`` after camera 0);
    returns the recording and its truth (seeded, reproducible)."""
    rng = np.random.default_rng(seed)
    specs = rig_of(sc, stereo, rig)
    truth = truth_from_scenario(sc, stereo, rig)
    truth = Calibration(truth.cameras, truth.imu, truth.noise, diagnostics={"scenario": sc.name, "seed": int(seed)})
    traj = trajectory_of(sc, truth)
    imu = simulate_imu(sc, traj, truth, rng)
    target = target_of(sc)
    ids, p_W = target.points_W()
    cameras = {}
    for k, (name, cam) in enumerate(truth.cameras.items()):
        spec = specs[k - 1] if k else None
        noise_px = spec.camera.pixel_noise_std_px if spec else sc.camera.pixel_noise_std_px
        t_cam = frame_stamps(sc, cam, spec.rate_hz if spec else 0.0)
        corners = simulate_corners(traj, cam, t_cam, ids, p_W, noise_px, rng)
        cameras[name] = CameraStream(name, t_cam, None, corners, cam.resolution, cam.camera_model)
    rec = Recording(t0_ns=SIM_T0_NS, imu=imu, cameras=cameras, target=target, source=f"simulated:{sc.name}:seed={seed}")
    return rec, truth


def render_recording(sc: Scenario, rec: Recording, truth: Calibration, seed: int = 0) -> Recording:
    """``rec`` with rendered rolling-shutter images for every camera and no corners (a
    detector must find them). Frames are rendered lazily, when read."""
    from graycal.sim.render import RenderedImages, RenderOptions, RollingShutterRenderer, camera_pose_fn
    from graycal.targets.texture import target_texture

    r = sc.render
    options = RenderOptions(**{f.name: getattr(r, f.name) for f in fields(RenderOptions) if hasattr(r, f.name)})
    texture = target_texture(rec.target, r.texture_m_per_px, r.corner_squares)
    traj = trajectory_of(sc, truth)
    cameras = {}
    for i, (name, stream) in enumerate(rec.cameras.items()):
        cam = truth.cameras[name]
        renderer = RollingShutterRenderer(
            make_camera(cam.camera_model, cam.intrinsics, cam.distortion), cam.resolution, texture, options
        )
        images = RenderedImages(
            renderer,
            camera_pose_fn(traj, cam.R_C_I, cam.t_C_I),
            stream.t_s,
            cam.timeshift_cam_imu_s,
            cam.line_delay_s,
            (seed, i),
        )
        cameras[name] = CameraStream(name, stream.t_s, images, None, stream.resolution, stream.camera_model)
    return Recording(rec.t0_ns, rec.imu, cameras, rec.target, rec.source + ":rendered")
