"""Rendered rolling-shutter images of the target, as the simulated camera sees them.

Every sample of the image is traced back to the target plane at the time of its own row:

- a sub-pixel sample at pixel coordinates ``(u, v)`` (pixel centres at integers; ``s x s``
  samples per pixel at offsets ``(k + 1/2) / s - 1/2``) has the unit ray ``r_C = unproject(u, v)``
  of the lens model (distortion included), computed once per camera;
- its row is read at the IMU-clock time ``t = t_cam + timeshift + v * line_delay`` (docs/conventions.md
  §2; ``v`` is the sample's own continuous row), where the camera has orientation ``R_W_C(t)``
  and centre ``c_W(t)``;
- the ray meets the plane ``z_W = 0`` at ``x_W = c_W + λ R_W_C r_C`` with
  ``λ = -c_z / (R_W_C r_C)_z`` (only ``λ > 0`` counts), whose intensity is read bilinearly from
  the :class:`~graycal.targets.texture.Texture`; samples off the page see a grey background.

The imaging chain, each effect switchable (off by default unless stated):

1. the samples of a pixel are averaged (anti-aliasing), and motion blur (``exposure_s``: the row
   integrates ``exposure_samples`` instants spread evenly over an exposure centred on its
   read-out time) is the mean over those instants;
2. defocus: a Gaussian blur of ``blur_sigma_px``;
3. vignetting: the scene intensity ``I`` is multiplied by ``1 - vignetting ρ²``, ``ρ`` the
   distance from the image centre over the half-diagonal;
4. the sensor's linear signal ``L = black_dn + (white_dn - black_dn) I`` [DN] gets Gaussian
   read noise (``noise_std_dn``, default 2 DN) plus shot noise of variance
   ``shot_noise_dn * L`` (photon noise in DN units, 0: off);
5. the camera's response curve (``gamma``): ``D = 255 (L / 255)^(1 / gamma)``, then 8-bit
   quantisation;
6. JPEG compression at ``jpeg_quality`` (1-100, 0: none), decoded again as a reader would.

Every effect above is point-symmetric about a corner except the response curve's and the
lens's curvature (for a blurred edge ``gamma`` moves the steepest point toward the dark or
bright side): that is what makes it a test of a corner refinement. The corners the simulator
reports are exactly where these images put them: both use the same row-time model.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from graycal._numba import HAVE_NUMBA, njit
from graycal.data.images import ImageSource
from graycal.models.camera.base import CameraModel
from graycal.models.rolling_shutter import row_time_s
from graycal.targets.texture import Texture


@dataclass(frozen=True)
class RenderOptions:
    supersample: int = 3
    black_dn: float = 25.0
    white_dn: float = 225.0
    background: float = 0.55  # intensity of what lies off the page, in [0, 1]
    noise_std_dn: float = 2.0
    blur_sigma_px: float = 0.0
    exposure_s: float = 0.0
    exposure_samples: int = 3
    vignetting: float = 0.0  # fractional intensity lost at the image corner
    shot_noise_dn: float = 0.0  # shot-noise variance per DN of signal
    gamma: float = 1.0  # response curve D = 255 (L / 255)^(1 / gamma)
    jpeg_quality: int = 0  # 0: no compression


@njit(cache=True)
def _plane_hits_numba(R_W_C, c_W, rays_C, x0, y0, m, out_col, out_row):  # pragma: no cover - numba
    hs, ws = rays_C.shape[0], rays_C.shape[1]
    for i in range(hs):
        R = R_W_C[i]
        cx, cy, cz = c_W[i, 0], c_W[i, 1], c_W[i, 2]
        for j in range(ws):
            rx, ry, rz = rays_C[i, j, 0], rays_C[i, j, 1], rays_C[i, j, 2]
            dz = R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
            lam = -cz / dz if dz != 0.0 else -1.0
            if lam > 0.0:
                dx = R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz
                dy = R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz
                out_col[i, j] = (cx + lam * dx - x0) / m + 0.5
                out_row[i, j] = (cy + lam * dy - y0) / m + 0.5
            else:
                out_col[i, j] = -10.0
                out_row[i, j] = -10.0


def plane_hits(
    R_W_C: np.ndarray, c_W: np.ndarray, rays_C: np.ndarray, texture: Texture
) -> tuple[np.ndarray, np.ndarray]:
    """Padded-texture coordinates (column, row; float32) where each sample's ray meets ``z = 0``
    (one pose per sample row; ``-10`` off the plane's visible side; NaN rays give NaN). The
    numba kernel and this numpy twin agree (tests)."""
    d = np.einsum("ikl,ijl->ijk", R_W_C, rays_C.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = -c_W[:, None, 2] / d[..., 2]
    ok = np.isfinite(lam) & (lam > 0)
    col, row = texture.plane_to_pixel(c_W[:, None, 0] + lam * d[..., 0], c_W[:, None, 1] + lam * d[..., 1])
    # +1: the 1-pixel pad of the sampled page
    return np.where(ok, col + 1.0, -10.0).astype(np.float32), np.where(ok, row + 1.0, -10.0).astype(np.float32)


PoseFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # IMU times -> R_W_C (N,3,3), c_W (N,3)


def sample_rays(model: CameraModel, u: np.ndarray, v: np.ndarray, step: int = 8) -> np.ndarray:
    """Unit rays ``(len(v), len(u), 3)`` (float32) of the pixel grid ``u x v``; NaN where invalid.

    The undistorted normalised coordinates ``(x/z, y/z)`` are smooth in the pixel, so they are
    computed exactly on every ``step``-th grid point and interpolated by bicubic splines
    (their error after reprojection is far below the corners' noise); when the grid reaches outside the model's
    valid domain every point is unprojected exactly instead.
    """
    from scipy.interpolate import RectBivariateSpline

    def exact(uu, vv):
        U, V = np.meshgrid(uu, vv)
        rays, valid = model.unproject(np.stack([U.ravel(), V.ravel()], -1))
        return rays.reshape(V.shape + (3,)), valid.reshape(V.shape)

    cu = np.unique(np.r_[u[::step], u[-1]])
    cv = np.unique(np.r_[v[::step], v[-1]])
    rays, valid = exact(cu, cv)
    if valid.all() and np.all(rays[..., 2] > 1e-3) and cu.size >= 4 and cv.size >= 4:
        mx = RectBivariateSpline(cv, cu, rays[..., 0] / rays[..., 2])(v, u)
        my = RectBivariateSpline(cv, cu, rays[..., 1] / rays[..., 2])(v, u)
        r = np.stack([mx, my, np.ones_like(mx)], -1)
        r /= np.linalg.norm(r, axis=-1, keepdims=True)
    else:
        r, ok = exact(u, v)
        r = np.where(ok[..., None], r, np.nan)
    return r.astype(np.float32)


class RollingShutterRenderer:
    """Renders frames of one camera; the per-sample rays are computed once at construction."""

    def __init__(
        self,
        model: CameraModel,
        resolution: tuple[int, int],
        texture: Texture,
        options: RenderOptions = RenderOptions(),
    ):
        self.model, self.texture, self.options = model, texture, options
        self.width, self.height = int(resolution[0]), int(resolution[1])
        s = int(options.supersample)
        if s < 1:
            raise ValueError("supersample must be >= 1")
        self.u_s = (np.arange(self.width * s) + 0.5) / s - 0.5
        self.v_s = (np.arange(self.height * s) + 0.5) / s - 0.5
        self.rays_C = sample_rays(model, self.u_s, self.v_s)
        self._page = np.pad(texture.image, 1, constant_values=options.background).astype(np.float32)

    def _sample(self, R_W_C: np.ndarray, c_W: np.ndarray) -> np.ndarray:
        """Texture intensity of every sample, one pose per sample row: ``(Hs, Ws)`` float32."""
        if HAVE_NUMBA:
            col = np.empty(self.rays_C.shape[:2], np.float32)
            row = np.empty_like(col)
            tx = self.texture
            _plane_hits_numba(
                np.ascontiguousarray(R_W_C),
                np.ascontiguousarray(c_W),
                self.rays_C,
                tx.x0_m,
                tx.y0_m,
                tx.m_per_px,
                col,
                row,
            )
        else:
            col, row = plane_hits(R_W_C, c_W, self.rays_C, self.texture)
        return cv2.remap(
            self._page,
            col,
            row,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=float(self.options.background),
        )

    def render(
        self, pose_W_C: PoseFn, t_cam_s: float, timeshift_s: float, line_delay_s: float, rng: np.random.Generator
    ) -> np.ndarray:
        """One 8-bit frame stamped ``t_cam_s`` (camera clock, row 0)."""
        o, s = self.options, int(self.options.supersample)
        t_rows = row_time_s(t_cam_s, self.v_s, timeshift_s, line_delay_s)
        n_exp = int(o.exposure_samples) if o.exposure_s > 0 else 1
        acc = np.zeros(self.rays_C.shape[:2], np.float32)
        for k in range(n_exp):
            shift = ((k + 0.5) / n_exp - 0.5) * o.exposure_s
            R_W_C, c_W = pose_W_C(t_rows + shift)
            acc += self._sample(R_W_C, c_W)
        img = (acc / n_exp).reshape(self.height, s, self.width, s).mean(axis=(1, 3))
        return sensor_image(img, o, rng)


def sensor_image(img: np.ndarray, o: RenderOptions, rng: np.random.Generator) -> np.ndarray:
    """Steps 2-6 of the module docstring: the 8-bit frame a camera makes of the scene intensity
    ``img`` (float, in [0, 1], one value per pixel)."""
    h, w = img.shape
    if o.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), o.blur_sigma_px)
    if o.vignetting > 0:
        y, x = np.ogrid[:h, :w]
        rho2 = ((x - 0.5 * (w - 1)) ** 2 + (y - 0.5 * (h - 1)) ** 2) / (0.25 * (w * w + h * h))
        img = img * (1.0 - o.vignetting * rho2).astype(np.float32)
    dn = o.black_dn + (o.white_dn - o.black_dn) * img
    if o.noise_std_dn > 0 or o.shot_noise_dn > 0:
        std = np.sqrt(o.noise_std_dn**2 + o.shot_noise_dn * np.maximum(dn, 0.0))
        dn = dn + rng.normal(0.0, 1.0, dn.shape) * std
    if o.gamma != 1.0:
        dn = 255.0 * (np.clip(dn, 0.0, 255.0) / 255.0) ** (1.0 / o.gamma)
    out = np.clip(np.round(dn), 0, 255).astype(np.uint8)
    if o.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(o.jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out


class RenderedImages(ImageSource):
    """A simulated camera's frames, rendered when read (deterministic per frame and seed)."""

    def __init__(
        self,
        renderer: RollingShutterRenderer,
        pose_W_C: PoseFn,
        t_cam_s: np.ndarray,
        timeshift_s: float,
        line_delay_s: float,
        seed_key: tuple[int, ...],
    ):
        self.renderer, self.pose_W_C = renderer, pose_W_C
        self.t_cam_s = np.asarray(t_cam_s, dtype=float)
        self.timeshift_s, self.line_delay_s, self.seed_key = (
            float(timeshift_s),
            float(line_delay_s),
            tuple(int(x) for x in seed_key),
        )

    def __len__(self) -> int:
        return int(self.t_cam_s.size)

    def read(self, k: int) -> np.ndarray:
        rng = np.random.default_rng((*self.seed_key, int(k)))
        return self.renderer.render(self.pose_W_C, float(self.t_cam_s[k]), self.timeshift_s, self.line_delay_s, rng)

    def name(self, k: int) -> str:
        return f"rendered frame {k}"

    def fingerprint(self) -> str:
        return hashlib.sha1(repr(self.seed_key).encode() + self.t_cam_s.tobytes()).hexdigest()


def camera_pose_fn(traj, R_C_I: np.ndarray, t_C_I: np.ndarray) -> PoseFn:
    """``t -> (R_W_C, c_W)`` of a camera rigidly mounted at ``T_C_I`` on the trajectory's IMU:
    ``R_W_C = R_W_I R_C_I^T`` and ``c_W = p_W_I - R_W_C t_C_I`` (the camera centre)."""

    def pose(t: np.ndarray):
        R_W_I, p_W_I = traj.pose_W_I(np.asarray(t, dtype=float))
        R_W_C = R_W_I @ R_C_I.T
        return R_W_C, p_W_I - np.einsum("nij,j->ni", R_W_C, t_C_I)

    return pose
