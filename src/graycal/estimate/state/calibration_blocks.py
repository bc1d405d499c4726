"""The calibration filter's state: which blocks, their values from/to a :class:`Calibration`,
and the prior 1-sigma of a starting guess.

Blocks (tangent sizes): motion ``p_W_I, v_W_I, a_W_I, j_W_I`` 3 each (the IMU origin's
position and its first three derivatives in W), ``R_W_I`` 3, ``omega_I, alpha_I, zeta_I`` 3
each (body rate and its first two derivatives); calibration ``R_C_I`` 3,
``t_C_I`` 3, ``timeshift_cam_imu_s`` 1, ``focal`` 1 or 2, ``principal_point`` 2,
``distortion`` D, ``line_delay_s`` 1, ``gyro_scale`` / ``gyro_misalignment`` / ``gyro_bias``
3 each, the same for ``accel_``, and ``gravity_dir`` 2 (gravity is ``|g| R_g e_z``). Any
calibration block can be held fixed by name.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.errors import InputError
from graycal.estimate.state.layout import Block, StateLayout, dir_from_vector
from graycal.models.camera import camera_model_class
from graycal.models.imu import TriadIntrinsics
from graycal.models.params import Calibration, CameraCalibration, CameraStd, ImuCalibration, ImuStd, TriadStd

MOTION_BLOCKS = ("p_W_I", "v_W_I", "a_W_I", "j_W_I", "R_W_I", "omega_I", "alpha_I", "zeta_I")
MOTION_PRIORS = (
    "position_m",
    "velocity_m_s",
    "acceleration_m_s2",
    "jerk_m_s3",
    "attitude_rad",
    "rate_rad_s",
    "angular_accel_rad_s2",
    "angular_jerk_rad_s3",
)
TRIAD_PARTS = ("scale", "misalignment", "bias")


@dataclass(frozen=True)
class CalibrationBlock:
    """One row of the calibration-block table.

    ``size``: tangent size, an int or ``"focal"`` / ``"distortion"`` (from the camera model);
    ``prior``: the :class:`PriorSigmas` field of its starting 1-sigma (times ``|value|`` when
    ``relative``); ``read_by``: the measurement model that reads it (``"camera"`` or ``"imu"``);
    ``per_camera``: one per camera (the others are the IMU's and the target's);
    ``moves_row_time``: it shifts the time a corner is seen at (``t_cam + Δt + v·ℓ``);
    ``lens``: a parameter of the camera model itself (its intrinsics and distortion, in the
    model's parameter order), what a cameras-only calibration estimates besides the rig (and
    all it can hold fixed);
    ``held_in_initialisation``: a hold the user asks for (``fixed``) applies to the
    initialisation's own guess too (the line delay: a camera said to be global-shutter gets
    no rolling-shutter guess from the data);
    ``fixed_for``: camera models that hold it fixed by default."""

    name: str
    kind: str  # "vec", "rot" (SO(3), 3-D tangent) or "dir" (S², 2-D tangent)
    size: int | str
    prior: str
    read_by: str
    per_camera: bool
    relative: bool = False
    moves_row_time: bool = False
    fixed_for: tuple[str, ...] = ()
    lens: bool = False
    held_in_initialisation: bool = False


def _triad_rows(sensor: str, bias_prior: str) -> tuple[CalibrationBlock, ...]:
    return tuple(
        CalibrationBlock(f"{sensor}_{p}", "vec", 3, prior, "imu", False)
        for p, prior in zip(TRIAD_PARTS, (f"{sensor}_scale", f"{sensor}_misalignment", bias_prior))
    )


# The table: the state layout, the priors, the measurement read lists, the ``fixed`` check,
# the refinement's camera/time columns and the kernels' argument order all derive from it.
BLOCK_TABLE: tuple[CalibrationBlock, ...] = (
    CalibrationBlock("R_C_I", "rot", 3, "rotation_rad", "camera", True),
    CalibrationBlock("t_C_I", "vec", 3, "translation_m", "camera", True),
    CalibrationBlock("timeshift_cam_imu_s", "vec", 1, "timeshift_s", "camera", True, moves_row_time=True),
    CalibrationBlock("focal", "vec", "focal", "focal_rel", "camera", True, relative=True, lens=True),
    CalibrationBlock(
        "principal_point", "vec", 2, "principal_point_px", "camera", True, fixed_for=("pinhole-radial",), lens=True
    ),
    CalibrationBlock("distortion", "vec", "distortion", "distortion", "camera", True, lens=True),
    CalibrationBlock(
        "line_delay_s", "vec", 1, "line_delay_s", "camera", True, moves_row_time=True, held_in_initialisation=True
    ),
    *_triad_rows("gyro", "gyro_bias_rad_s"),
    *_triad_rows("accel", "accel_bias_m_s2"),
    CalibrationBlock("gravity_dir", "dir", 2, "gravity_rad", "imu", False),
)
BLOCKS_BY_NAME = {b.name: b for b in BLOCK_TABLE}
CALIBRATION_BLOCKS = tuple(b.name for b in BLOCK_TABLE)
CAMERA_BLOCKS = tuple(b.name for b in BLOCK_TABLE if b.per_camera)
TIME_BLOCKS = tuple(b.name for b in BLOCK_TABLE if b.moves_row_time)
LENS_BLOCKS = tuple(b.name for b in BLOCK_TABLE if b.lens)
INITIALISATION_HOLDS = tuple(b.name for b in BLOCK_TABLE if b.held_in_initialisation)
DEFAULT_FIXED = {
    m: tuple(b.name for b in BLOCK_TABLE if m in b.fixed_for) for m in {m for b in BLOCK_TABLE for m in b.fixed_for}
}
# What each measurement model reads, in the argument order of the compiled kernels
# (``kernels.imu_step``, ``kernels.camera_predict``); checked against the table at import, so
# a new block read by a measurement fails here until the kernel takes it too.
IMU_READS = ("R_W_I", "omega_I", "a_W_I", "gravity_dir", *(f"{s}_{p}" for s in ("gyro", "accel") for p in TRIAD_PARTS))
CAMERA_READS = MOTION_BLOCKS + (
    "R_C_I",
    "t_C_I",
    "timeshift_cam_imu_s",
    "line_delay_s",
    "focal",
    "principal_point",
    "distortion",
)
for _reads, _who in ((IMU_READS, "imu"), (CAMERA_READS, "camera")):
    if set(_reads) - set(MOTION_BLOCKS) != {b.name for b in BLOCK_TABLE if b.read_by == _who}:
        raise AssertionError(f"{_who} read list out of step with BLOCK_TABLE")


def check_fixed_names(fixed: tuple[str, ...]) -> None:
    """Every name a calibration block (:class:`InputError` naming ``fixed`` otherwise)."""
    unknown = sorted(set(fixed) - set(CALIBRATION_BLOCKS))
    if unknown:
        raise InputError("fixed", f"unknown parameter(s) {', '.join(unknown)}; known: {', '.join(CALIBRATION_BLOCKS)}")


def block_size(block: CalibrationBlock, camera_model: str) -> int:
    """Tangent size of ``block`` for ``camera_model``."""
    if isinstance(block.size, int):
        return block.size
    cls = camera_model_class(camera_model)
    return len(cls.intrinsic_names) - 2 if block.size == "focal" else len(cls.distortion_names)


def lens_parameter_blocks(camera_model: str) -> list[str]:
    """The block of each of ``camera_model``'s parameters (intrinsics, then distortion: the
    model's own order), from the table's lens rows."""
    return [b.name for b in BLOCK_TABLE if b.lens for _ in range(block_size(b, camera_model))]


DEG = np.pi / 180.0


@dataclass(frozen=True)
class PriorSigmas:
    """1-sigma of a starting guess (``--initial``): wide enough for datasheet or CAD values."""

    rotation_rad: float = 5.0 * DEG
    translation_m: float = 0.04
    timeshift_s: float = 0.02
    focal_rel: float = 0.05
    principal_point_px: float = 10.0
    distortion: float = 0.05
    line_delay_s: float = 40e-6
    gyro_scale: float = 0.1
    gyro_misalignment: float = 0.05
    gyro_bias_rad_s: float = 0.15
    accel_scale: float = 0.1
    accel_misalignment: float = 0.05
    accel_bias_m_s2: float = 0.3
    gravity_rad: float = 5.0 * DEG
    # motion at the first frame, beyond what the extrinsic and time-delay errors explain
    position_m: float = 0.01
    velocity_m_s: float = 0.1
    acceleration_m_s2: float = 2.0
    attitude_rad: float = 1.0 * DEG
    jerk_m_s3: float = 10.0
    rate_rad_s: float = 0.3
    angular_accel_rad_s2: float = 3.0
    angular_jerk_rad_s3: float = 10.0


def widened_sigma(a, floor: float, factor: float = 3.0) -> float:
    """A prior 1-sigma around an estimate: ``factor`` times the largest finite entry of its
    1-sigma ``a`` (NaN: held fixed), at least ``floor``; ``floor`` when none is finite."""
    a = np.asarray(a if a is not None else [], dtype=float).reshape(-1)
    a = a[np.isfinite(a)]
    return float(max(factor * a.max(), floor)) if a.size else float(floor)


def build_layout(camera_model: str, values: dict, fixed: tuple[str, ...] = ()) -> StateLayout:
    """Layout of the calibration filter for ``camera_model``; ``fixed`` names held blocks."""
    check_fixed_names(tuple(fixed))
    sizes = {n: ("rot" if n == "R_W_I" else "vec", 3) for n in MOTION_BLOCKS}
    sizes |= {b.name: (b.kind, block_size(b, camera_model)) for b in BLOCK_TABLE}
    blocks = tuple(Block(n, *sizes[n]) for n in MOTION_BLOCKS + CALIBRATION_BLOCKS if n not in fixed)
    return StateLayout(blocks, {n: np.asarray(values[n], dtype=float) for n in fixed})


def values_from_calibration(cam: CameraCalibration, imu: ImuCalibration) -> dict:
    """Calibration block values (no motion) from records."""
    k = len(cam.intrinsics) - 2
    v = {
        "R_C_I": cam.R_C_I,
        "t_C_I": cam.t_C_I,
        "timeshift_cam_imu_s": np.array([cam.timeshift_cam_imu_s]),
        "focal": cam.intrinsics[:k],
        "principal_point": cam.intrinsics[k:],
        "distortion": cam.distortion,
        "line_delay_s": np.array([cam.line_delay_s]),
        "gravity_dir": dir_from_vector(imu.gravity_in_target),
    }
    for sensor, t in (("gyro", imu.gyroscope), ("accel", imu.accelerometer)):
        for p in TRIAD_PARTS:
            v[f"{sensor}_{p}"] = getattr(t, p)
    return v


def prior_sigma_vector(layout: StateLayout, values: dict, s: PriorSigmas) -> np.ndarray:
    """Tangent-space 1-sigma of the starting guess (motion entries: PnP noise only)."""
    per = {n: getattr(s, f) for n, f in zip(MOTION_BLOCKS, MOTION_PRIORS)}
    per |= {b.name: getattr(s, b.prior) * (np.abs(values[b.name]) if b.relative else 1.0) for b in BLOCK_TABLE}
    out = np.zeros(layout.tangent_size)
    for b in layout.blocks:
        out[layout.tangent_slice(b.key)] = per[b.name]
    return out


def _std(layout: StateLayout, sigma: np.ndarray, name: str, size: int) -> np.ndarray:
    if name in layout:
        return sigma[layout.tangent_slice(name)]
    return np.full(size, np.nan)


def calibration_from_state(
    layout: StateLayout,
    x: np.ndarray,
    P: np.ndarray,
    template: CameraCalibration,
    gravity_m_s2: float,
    cam_name: str = "cam0",
) -> Calibration:
    """Records (with 1-sigma; NaN, written as null, for fixed entries) from a filter state."""
    v = layout.unpack(x)
    sigma = np.sqrt(np.maximum(np.diag(P), 0.0))
    T = np.eye(4)
    T[:3, :3] = v["R_C_I"]
    T[:3, 3] = v["t_C_I"]
    cam = CameraCalibration(
        camera_model=template.camera_model,
        resolution=template.resolution,
        intrinsics=np.concatenate([v["focal"], v["principal_point"]]),
        distortion=v["distortion"],
        T_C_I=T,
        timeshift_cam_imu_s=float(v["timeshift_cam_imu_s"][0]),
        line_delay_s=float(v["line_delay_s"][0]),
    )
    nf = v["focal"].size
    scalar = lambda name: float(_std(layout, sigma, name, 1)[0])  # noqa: E731
    cam_std = CameraStd(
        intrinsics=np.concatenate([_std(layout, sigma, "focal", nf), _std(layout, sigma, "principal_point", 2)]),
        distortion=_std(layout, sigma, "distortion", v["distortion"].size),
        line_delay_s=scalar("line_delay_s"),
        rotation_rad=_std(layout, sigma, "R_C_I", 3),
        translation_m=_std(layout, sigma, "t_C_I", 3),
        timeshift_cam_imu_s=scalar("timeshift_cam_imu_s"),
    )
    R_g = v["gravity_dir"]
    g = gravity_m_s2 * R_g[:, 2]
    g_std = np.full(3, np.nan)
    if "gravity_dir" in layout:
        J = gravity_m_s2 * np.column_stack([-R_g[:, 1], R_g[:, 0]])
        s = layout.tangent_slice("gravity_dir")
        g_std = np.sqrt(np.maximum(np.diag(J @ P[s, s] @ J.T), 0.0))
    triads, triad_stds = {}, {}
    for sensor in ("gyro", "accel"):
        triads[sensor] = TriadIntrinsics(*(v[f"{sensor}_{p}"] for p in TRIAD_PARTS))
        triad_stds[sensor] = TriadStd(*(_std(layout, sigma, f"{sensor}_{p}", 3) for p in TRIAD_PARTS))
    imu = ImuCalibration(triads["accel"], triads["gyro"], g)
    imu_std = ImuStd(triad_stds["accel"], triad_stds["gyro"], g_std)
    return Calibration(cameras={cam_name: cam}, imu=imu, camera_std={cam_name: cam_std}, imu_std=imu_std)
