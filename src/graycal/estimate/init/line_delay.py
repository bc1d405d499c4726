"""A starting rolling-shutter line delay from the fastest frames' own image motion.

Corner ``j`` of a frame, seen at row ``v_j``, was exposed ``δ_j = (v_j - v_m) ℓ`` after the
frame's middle row ``v_m`` (``ℓ``: the line delay, docs/conventions.md). In that time it moved
across the image with its own velocity ``u̇_j`` (px/s), so at the middle row's time it was at

    u_j' = u_j - u̇_j δ_j

and with the right ``ℓ`` the corrected corners of one frame are a rigid view of the board: PnP
fits them to the corner noise, where with ``ℓ = 0`` (the static view the initial intrinsics
and poses assume) a fast frame is skewed by ``|u̇| ℓ · height`` and PnP leaves pixels. ``u̇_j``
is the corner's central difference between the frames before and after (the same target
point, at most 1.5 frame periods away; one-sided where only one neighbour has it): the image
motion itself, whatever rotation and translation made it (a camera that follows the board
turns much more than its image of the board moves, so a rate from the gyro alone would
overstate the skew).

``ℓ`` is the minimum of the summed squared PnP residuals over the ``n_frames`` frames whose
corners move most, on a grid from 0 to a read-out of one frame period, refined by a parabola.
It is kept only if it lowers those frames' residuals by at least ``min_gain`` (a global
shutter, or motion too slow to show the shutter, keeps 0, the filter's default start).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graycal.estimate.filter.motion_init import pnp_from_rays
from graycal.models.camera import CameraModel

MIN_CORNERS = 20  # a frame used for the search sees at least this many corners
GRID = 24  # line delays tried between 0 and one frame period's read-out


@dataclass(frozen=True)
class LineDelayGuess:
    line_delay_s: float  # the start given to the filter (0 where the search did not pay)
    searched_s: float  # the search's minimum
    rms_static_px: float  # the fast frames' PnP rms at a line delay of 0
    rms_px: float  # ... and at the search's minimum
    frames: int


def _by_point(obj: np.ndarray, img: np.ndarray) -> dict:
    """A frame's corners keyed by their target point (so that frames can be matched)."""
    return {tuple(np.round(q, 6)): u for q, u in zip(obj, img)}


def image_speed(obj: list, img: list) -> np.ndarray:
    """Per frame, the median image displacement [px] of the corners it shares with the frame
    before it in the list (the next one for the first; 0 when none are shared)."""
    keyed = [_by_point(o, i) for o, i in zip(obj, img)]
    out = np.zeros(len(img))
    for k in range(len(img)):
        j = k - 1 if k > 0 else min(1, len(img) - 1)
        common = keyed[k].keys() & keyed[j].keys()
        if common and j != k:
            out[k] = float(np.median([np.linalg.norm(keyed[k][c] - keyed[j][c]) for c in common]))
    return out


def corner_velocities(t_s: np.ndarray, obj: list, img: list, k: int, max_gap: float) -> np.ndarray:
    """Image velocity [px/s] of each corner of listed frame ``k``: the central difference over
    the neighbouring listed frames within ``max_gap`` s that see the same target point, one-sided
    where only one does; NaN where neither does."""
    here = _by_point(obj[k], np.arange(len(obj[k])))
    nbrs = {
        j: _by_point(obj[j], img[j]) for j in (k - 1, k + 1) if 0 <= j < len(img) and abs(t_s[j] - t_s[k]) <= max_gap
    }
    vel = np.full((len(img[k]), 2), np.nan)
    for key, n in here.items():
        have = [j for j in nbrs if key in nbrs[j]]
        if len(have) == 2:
            a, b = have
            vel[n] = (nbrs[b][key] - nbrs[a][key]) / (t_s[b] - t_s[a])
        elif len(have) == 1:
            j = have[0]
            vel[n] = (nbrs[j][key] - img[k][n]) / (t_s[j] - t_s[k])
    return vel


def _frame_cost(
    camera: CameraModel, p_W: np.ndarray, uv: np.ndarray, vel: np.ndarray, v_mid: float, ell: float
) -> tuple[float, int] | None:
    """Summed squared PnP residual [normalised-plane units²] of one frame whose corners are moved
    to the middle row's time for line delay ``ell`` (module docstring), and the corners in it;
    None if PnP fails."""
    ok = np.all(np.isfinite(vel), axis=1)
    uv_mid = uv[ok] - vel[ok] * ((uv[ok, 1] - v_mid) * ell)[:, None]
    rays, good = camera.unproject(uv_mid)
    res = pnp_from_rays(p_W[ok], rays, good)
    if res is None:
        return None
    R, t = res
    p_C = p_W[ok] @ R.T + t
    good = good & (rays[:, 2] > 1e-3) & (p_C[:, 2] > 1e-6)
    e = p_C[good, :2] / p_C[good, 2:3] - rays[good, :2] / rays[good, 2:3]
    return float(np.sum(e**2)), int(np.count_nonzero(good))


def line_delay_from_corners(
    camera: CameraModel,
    focal_px: float,
    t_cam_s: np.ndarray,
    obj: list,
    img: list,
    height_px: int,
    held: bool = False,
    n_frames: int = 30,
    min_gain: float = 0.2,
) -> LineDelayGuess:
    """The starting line delay (module docstring); 0 without a search where it is ``held``.
    ``t_cam_s``, ``obj`` and ``img`` are per listed frame."""
    t_cam_s = np.asarray(t_cam_s, dtype=float)
    usable = np.flatnonzero(np.array([len(u) >= MIN_CORNERS for u in img]))
    pick = usable[np.argsort(image_speed(obj, img)[usable])[::-1][:n_frames]]
    if held or pick.size < 3:
        return LineDelayGuess(0.0, 0.0, float("nan"), float("nan"), int(pick.size))
    period = float(np.median(np.diff(t_cam_s))) if len(t_cam_s) > 1 else 0.05
    v_mid = 0.5 * (height_px - 1)
    vels = [corner_velocities(t_cam_s, obj, img, k, 1.5 * period) for k in pick]

    def total(ell: float) -> tuple[float, int]:
        s = n = 0
        for k, vel in zip(pick, vels):
            c = _frame_cost(camera, obj[k], img[k], vel, v_mid, ell)
            if c is not None:
                s, n = s + c[0], n + c[1]
        return s, n

    grid = np.linspace(0.0, period / height_px, GRID + 1)
    costs = np.array([total(ell)[0] for ell in grid])
    i = int(np.argmin(costs))
    best = float(grid[i])
    if 0 < i < grid.size - 1:  # the parabola through the minimum and its neighbours
        c0, c1, c2 = costs[i - 1 : i + 2]
        den = c0 - 2 * c1 + c2
        if den > 0:
            best = float(grid[i] + 0.5 * (c0 - c2) / den * (grid[1] - grid[0]))
    (s0, n0), (s1, n1) = total(0.0), total(best)
    rms0 = focal_px * float(np.sqrt(s0 / max(n0, 1)))
    rms1 = focal_px * float(np.sqrt(s1 / max(n1, 1)))
    keep = rms1 < (1.0 - min_gain) * rms0
    return LineDelayGuess(best if keep else 0.0, best, rms0, rms1, int(pick.size))
