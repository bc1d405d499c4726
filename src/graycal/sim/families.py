"""Scenario families: random recordings unlike the reference one, one per seed.

The reference scenario is one motion, one camera, one IMU; tuning to it is a trap. A family
draws, per seed, every setting a user's rig may differ in (docs/scenario.md, "Families"):

- ``gentle``: hand-held motion of small amplitude - per camera axis a sum of two sinusoids of
  ±8° and ±5° at 0.2-0.7 Hz, translation ±5-12 cm (plus a second sinusoid of half that);
- ``vigorous``: the same shape at ±20° and ±12.5°, translation ±10-15 cm;
- ``reference``: the reference scenario with only ``R_C_I`` and the delay drawn;
- ``short``: 10-30 s, the motion of ``gentle`` or ``vigorous`` (one of the two per seed);
- ``wild``: hand-held motion 2.5-4x ``gentle``'s (±20-32° and ±12.5-20°, translation ±15-30 cm
  at 0.3-1 Hz), a 100-Hz IMU, a 6 x 6 Kalibr AprilGrid (144 corners, 88-mm tags) and a camera
  that follows it loosely (tracking gain 0.3-0.5 instead of 0.85), so the target is often
  partly or wholly out of view; 15-60 s.

Common to ``gentle`` and ``vigorous``: ``R_C_I`` uniform over SO(3) (so ~180° rolls occur),
a lever arm of up to 8 cm per axis, a delay uniform in ±300 ms, a 100- or 200-Hz IMU with
near-unit intrinsics and MEMS-level noise (log-uniform densities), a 20-30-Hz camera, a rolling
or global shutter, ``pinhole-radial`` or ``pinhole-radtan`` at one of three resolutions,
corner noise 0.3-1 px, gravity along the board's ±y (upright board) or -z (board on a table),
40-60 s (``short`` and ``wild`` as above).
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from graycal.sim.scenario import (
    REFERENCE,
    CameraScenario,
    ExtrinsicsScenario,
    ImuScenario,
    MotionScenario,
    Scenario,
    TargetScenario,
    TriadScenario,
)

FAMILIES = ("reference", "gentle", "vigorous", "short", "wild")
_RESOLUTIONS = ((640, 480), (752, 480), (1280, 720))
_WILD_TARGET = TargetScenario("aprilgrid", 6, 6, 0.088, 0.3)
_DURATIONS_S = {"short": (10.0, 30.0), "wild": (15.0, 60.0)}
_AMPLITUDES = {"gentle": ((8.0, 5.0), (0.05, 0.12)), "vigorous": ((20.0, 12.5), (0.10, 0.15))}


def _rng(family: str, seed: int) -> np.random.Generator:
    return np.random.default_rng((7919, FAMILIES.index(family), seed))


def _random_rotation_euler_deg(rng: np.random.Generator) -> tuple[float, float, float]:
    from scipy.spatial.transform import Rotation

    return tuple(float(a) for a in Rotation.random(random_state=rng).as_euler("xyz", degrees=True))


def _camera(rng: np.random.Generator) -> CameraScenario:
    w, h = _RESOLUTIONS[rng.integers(len(_RESOLUTIONS))]
    f = float(rng.uniform(0.65, 1.0) * w)
    rolling = bool(rng.integers(2))
    line_delay = float(rng.uniform(0.015, 0.03) / h) if rolling else 0.0
    noise = float(rng.uniform(0.3, 1.0))
    if rng.integers(2):
        return CameraScenario(
            "pinhole-radial", (w, h), (f, w / 2.0, h / 2.0), tuple(rng.uniform(-0.15, 0.15, 2)), line_delay, noise
        )
    intr = (
        f,
        f * float(rng.uniform(0.995, 1.005)),
        w / 2.0 + float(rng.normal(0, 5)),
        h / 2.0 + float(rng.normal(0, 5)),
    )
    dist = (
        float(rng.uniform(-0.3, 0.1)),
        float(rng.uniform(-0.05, 0.1)),
        float(rng.normal(0, 5e-4)),
        float(rng.normal(0, 5e-4)),
    )
    return CameraScenario("pinhole-radtan", (w, h), intr, dist, line_delay, noise)


def _triad(rng: np.random.Generator, bias: float) -> TriadScenario:
    return TriadScenario(
        tuple(1.0 + rng.uniform(-0.03, 0.03, 3)), tuple(rng.uniform(-0.01, 0.01, 3)), tuple(rng.uniform(-bias, bias, 3))
    )


def _motion(rng: np.random.Generator, family: str) -> MotionScenario:
    if family == "short":
        family = ("gentle", "vigorous")[rng.integers(2)]
    if family == "wild":
        scale = float(rng.uniform(2.5, 4.0))
        (a1, a2), (t_lo, t_hi) = (8.0 * scale, 5.0 * scale), (0.15, 0.30)
        f_lo, f_hi, gain = 0.3, 1.0, float(rng.uniform(0.3, 0.5))
    else:
        (a1, a2), (t_lo, t_hi) = _AMPLITUDES[family]
        f_lo, f_hi, gain = 0.2, 0.7, 0.85
    sign = lambda n: rng.choice([-1.0, 1.0], n)  # noqa: E731
    return MotionScenario(
        distance_m=float(rng.uniform(0.7, 1.0)),
        tracking_gain=gain,
        rotation_amplitude_deg=tuple(a1 * sign(3)),
        rotation_frequency_hz=tuple(rng.uniform(f_lo, f_hi, 3)),
        rotation_phase_rad=tuple(rng.uniform(0, 2 * math.pi, 3)),
        translation_amplitude_m=tuple(rng.uniform(t_lo, t_hi, 3)),
        translation_frequency_hz=tuple(rng.uniform(f_lo, f_hi, 3)),
        translation_phase_rad=tuple(rng.uniform(0, 2 * math.pi, 3)),
        rotation_amplitude2_deg=tuple(a2 * sign(3)),
        rotation_frequency2_hz=tuple(rng.uniform(f_lo, f_hi, 3)),
        rotation_phase2_rad=tuple(rng.uniform(0, 2 * math.pi, 3)),
        translation_amplitude2_m=tuple(0.5 * rng.uniform(t_lo, t_hi, 3)),
        translation_frequency2_hz=tuple(rng.uniform(f_lo, f_hi, 3)),
        translation_phase2_rad=tuple(rng.uniform(0, 2 * math.pi, 3)),
    )


def draw_scenario(family: str, seed: int) -> Scenario:
    """The family's scenario for ``seed`` (deterministic)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown scenario family {family!r} ({', '.join(FAMILIES)})")
    rng = _rng(family, seed)
    if family == "reference":
        ext = dc.replace(
            REFERENCE.extrinsics,
            rotation_euler_xyz_deg=_random_rotation_euler_deg(rng),
            timeshift_cam_imu_s=float(rng.uniform(-0.3, 0.3)),
        )
        return dc.replace(REFERENCE, name=f"reference-{seed}", extrinsics=ext)
    ext = ExtrinsicsScenario(
        _random_rotation_euler_deg(rng), tuple(rng.uniform(-0.08, 0.08, 3)), float(rng.uniform(-0.3, 0.3))
    )
    gravity = [(0.0, 9.80665, 0.0), (0.0, -9.80665, 0.0), (0.0, 0.0, -9.80665)][rng.integers(3)]
    rate_hz = float(rng.choice([100.0, 200.0]))
    imu = ImuScenario(
        rate_hz=100.0 if family == "wild" else rate_hz,
        accel_noise_density=float(np.exp(rng.uniform(np.log(0.01), np.log(0.1)))),
        gyro_noise_density=float(np.exp(rng.uniform(np.log(2e-4), np.log(2e-3)))),
        accelerometer=_triad(rng, 0.2),
        gyroscope=_triad(rng, 0.02),
        gravity_in_target=gravity,
    )
    return Scenario(
        name=f"{family}-{seed}",
        duration_s=float(rng.uniform(*_DURATIONS_S.get(family, (40.0, 60.0)))),
        camera_rate_hz=float(rng.choice([20.0, 25.0, 30.0])),
        camera=_camera(rng),
        extrinsics=ext,
        imu=imu,
        motion=_motion(rng, family),
        target=_WILD_TARGET if family == "wild" else TargetScenario(),
    )


def describe(sc: Scenario) -> str:
    """One line: IMU / camera rates, model, shutter, delay, motion amplitude, duration."""
    shutter = "RS" if sc.camera.line_delay_s > 0 else "GS"
    return (
        f"{sc.imu.rate_hz:.0f}/{sc.camera_rate_hz:.0f} Hz, {sc.camera.camera_model} {sc.camera.resolution[0]}x{sc.camera.resolution[1]}, {shutter}, "
        f"delay {sc.extrinsics.timeshift_cam_imu_s * 1e3:+.0f} ms, rotation +-{max(abs(a) for a in sc.motion.rotation_amplitude_deg):.0f} deg, {sc.duration_s:.0f} s"
    )
