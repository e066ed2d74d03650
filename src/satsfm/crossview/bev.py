"""Bird's-eye views: inverse perspective mapping of a ground image onto the ground plane, and the
matching crop of an overhead image, on the same grid.

BEV frame: the camera's ground point at the origin, ``x`` to the camera's right, ``y`` forward along
its horizontal heading, metres. Grid rows run from far (row 0) to near, columns from left to right,
so a BEV image looks like the ortho rotated to put the camera's heading up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.io.wriva import WrivaIntrinsics


def read_bgr(path: str | Path) -> np.ndarray | None:
    """A ground image as stored, uint8 BGR ``(H, W, 3)``, its EXIF orientation ignored (as SfM and the
    image's intrinsics see it); None when it cannot be read."""
    return cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)


def undistorted(image: np.ndarray, intrinsics: WrivaIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """An image ``(H, W[, C])`` as its pinhole camera sees it (its distortion removed, the intrinsics scaled
    to its size first) and that pinhole's 3x3 K."""
    height, width = image.shape[:2]
    k = intrinsics.scaled_to(width, height)
    if k.has_distortion:
        image = cv2.undistort(image, k.camera_matrix, k.opencv_distortion())
    return image, k.camera_matrix


@dataclass(frozen=True)
class BevGrid:
    """The ground area a BEV covers, in metres ahead of and beside the camera."""

    half_width_m: float = 10.0
    near_m: float = 4.0
    far_m: float = 24.0
    resolution_m: float = 0.25

    @property
    def shape(self) -> tuple[int, int]:
        return (int(round((self.far_m - self.near_m) / self.resolution_m)),
                int(round(2 * self.half_width_m / self.resolution_m)))  # fmt: skip

    def cell_xy(self) -> np.ndarray:
        """Cell centres ``(rows, cols, 2)`` as (right, forward) metres."""
        rows, cols = self.shape
        x = -self.half_width_m + (np.arange(cols) + 0.5) * self.resolution_m
        y = self.far_m - (np.arange(rows) + 0.5) * self.resolution_m
        return np.stack(np.meshgrid(x, y), -1)


def ground_to_bev(
    image: np.ndarray,
    K: np.ndarray,
    pitch_deg: float,
    roll_deg: float,
    camera_height_m: float,
    grid: BevGrid,
    supersample: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Warp a ground image onto the ground plane (inverse perspective mapping).

    Shape: ``image`` (H, W[, C]); returns the BEV (rows, cols[, C]) float32 and a bool mask of cells
    that project inside the image. The image is sampled on a ``supersample`` times finer grid and
    area-reduced, so distant rows are not aliased.
    """
    fine = BevGrid(grid.half_width_m, grid.near_m, grid.far_m, grid.resolution_m / supersample)
    xy = fine.cell_xy()
    cam_from_level = cam_from_enu_from_heading_pitch_roll(0.0, pitch_deg, roll_deg)
    ground = np.stack([xy[..., 0], xy[..., 1], np.full(xy.shape[:2], -camera_height_m)], -1)
    cam = ground @ cam_from_level.T
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[..., 0] / z + K[0, 2]
        v = K[1, 1] * cam[..., 1] / z + K[1, 2]
    h, w = image.shape[:2]
    valid = (z > 0.1) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u, v = np.where(valid, u, -1.0).astype(np.float32), np.where(valid, v, -1.0).astype(np.float32)
    warped = cv2.remap(image.astype(np.float32), u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rows, cols = grid.shape
    bev = cv2.resize(warped, (cols, rows), interpolation=cv2.INTER_AREA)
    coverage = cv2.resize(valid.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA)
    return bev, coverage > 0.999


def overhead_to_bev(
    overhead: np.ndarray, px_from_xy: np.ndarray, camera_xy: tuple[float, float], heading_deg: float, grid: BevGrid
) -> np.ndarray:
    """The crop of an overhead image seen by a camera at ``camera_xy`` facing ``heading_deg``.

    ``px_from_xy`` is the 2x3 affine map from the overhead image's metric frame (x east, y north) to its
    pixel coordinates (pixel centres at integers); ``heading_deg`` is clockwise from that frame's north.
    """
    col, row = overhead_px_of_cells(px_from_xy, camera_xy, heading_deg, grid)
    return cv2.remap(overhead.astype(np.float32), col.astype(np.float32), row.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REFLECT)  # fmt: skip


def overhead_px_of_cells(px_from_xy: np.ndarray, camera_xy: tuple[float, float], heading_deg: float,
                         grid: BevGrid) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Overhead-image pixel coordinates ``(col, row)``, float (rows, cols) each, of the cells of a BEV
    placed as in ``overhead_to_bev``."""
    xy = grid.cell_xy()
    h = np.radians(heading_deg)
    right, forward = np.array([np.cos(h), -np.sin(h)]), np.array([np.sin(h), np.cos(h)])
    world = np.asarray(camera_xy) + xy[..., :1] * right + xy[..., 1:] * forward
    col = px_from_xy[0, 0] * world[..., 0] + px_from_xy[0, 1] * world[..., 1] + px_from_xy[0, 2]
    row = px_from_xy[1, 0] * world[..., 0] + px_from_xy[1, 1] * world[..., 1] + px_from_xy[1, 2]
    return col, row


def horizon_rows(K: np.ndarray, pitch_deg: float, roll_deg: float, width: int) -> np.ndarray:
    """Row (float, pixel centres at integers) of the horizon in each of ``width`` columns: where rays of
    a camera with this pitch and roll are level."""
    up_cam = cam_from_enu_from_heading_pitch_roll(0.0, pitch_deg, roll_deg) @ np.array([0.0, 0.0, 1.0])
    K_inv = np.linalg.inv(K)
    u = np.arange(width, dtype=np.float64)
    # ray(u, v) = K^-1 (u, 0, 1) + v K^-1 (0, 1, 0); level where up . ray = 0
    base = up_cam @ (K_inv @ np.stack([u, np.zeros_like(u), np.ones_like(u)]))
    return -base / (up_cam @ K_inv[:, 1])


def texture_anisotropy(image_bgr: np.ndarray, horizon_slope: float, size: tuple[int, int], sigma_px: float = 4.0,
                       floor: float = 20.0) -> np.ndarray:  # fmt: skip
    """``log(E_across / E_along)`` (float32, ``size`` = (width, height)): the image's gradient energy across
    the horizon (rows per column ``horizon_slope``) against along it, each summed under a Gaussian of
    ``sigma_px`` on a copy twice ``size`` (``floor``, in squared Sobel units, keeps textureless sky and
    walls near 0).

    Ground seen from 1.6 m is foreshortened across the horizon, more the farther it lies, so its
    texture's gradients point across it: the measure is clearly positive there (median 1.4-1.5 on four
    synthetic campus views, 10th percentile 0.6-0.8); a facade faces the camera, foreshortened if at
    all along the horizon, and measures near 0 or below (median -0.5 to 0.2 below the horizon).
    """
    work = (2 * size[0], 2 * size[1])
    gray = cv2.resize(cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY), work, interpolation=cv2.INTER_AREA)
    gray = gray.astype(np.float32)
    gx, gy = cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1)
    c, s = np.array([1.0, horizon_slope]) / np.hypot(1.0, horizon_slope)  # the horizon's direction
    along, across = c * gx + s * gy, c * gy - s * gx
    e_along = cv2.GaussianBlur(along * along, (0, 0), sigma_px)
    e_across = cv2.GaussianBlur(across * across, (0, 0), sigma_px)
    return cv2.resize(np.log((e_across + floor) / (e_along + floor)), size, interpolation=cv2.INTER_AREA)


def _work_size(image: np.ndarray, work_width: int) -> tuple[int, int]:
    """(width, height) of the reduced copy ``ground_mask`` works on."""
    h, w = image.shape[:2]
    return work_width, max(8, round(h * work_width / w))


def ground_texture(image_bgr: np.ndarray, K: np.ndarray, roll_deg: float, work_width: int = 160) -> np.ndarray:
    """``texture_anisotropy`` of an image on ``ground_mask``'s reduced copy. The horizon's slope depends on
    the roll alone, so a view tried at several pitches takes this once (``ground_mask``'s ``texture``)."""
    size = _work_size(image_bgr, work_width)
    horizon = horizon_rows(np.diag([size[0] / image_bgr.shape[1]] * 2 + [1.0]) @ K, 0.0, roll_deg, size[0])
    return texture_anisotropy(image_bgr, float(horizon[-1] - horizon[0]) / max(size[0] - 1, 1), size)


def ground_mask(image_bgr: np.ndarray, K: np.ndarray, pitch_deg: float, roll_deg: float, *,
                seed_fraction: float = 0.15, bins: int = 32, ground_bias: float = 1.0, texture_weight: float = 1.0,
                texture_threshold: float = 0.6, texture: np.ndarray | None = None,
                work_width: int = 160) -> np.ndarray:  # fmt: skip
    """Training-free guess of which pixels see the ground, for an upright camera of known pitch and roll.

    Everything above the horizon is not ground, and anything standing taller than the camera reaches
    above it, so the colours there (facades, sky) are the "not ground" model; the colours of the bottom
    ``seed_fraction`` of the rows (the ground at the camera's feet) are the "ground" model. On a reduced
    copy, each pixel below the horizon scores ``log((p_ground + e) / (p_above + e))`` under ``bins``^3 Lab
    histograms, plus ``texture_weight * clip(a - texture_threshold, -1, 1)`` of its texture's
    anisotropy ``a`` (``texture_anisotropy``: ground is foreshortened, facades are not), plus
    ``ground_bias`` (colours in neither model lean to ground); each column is ground from the bottom edge
    up to the row that maximises the score summed below it (a free-space boundary: ground never lies
    above a facade in a column). ``texture``: ``ground_texture`` of the image, when the caller has it.
    Returns bool (H, W).

    Measurements: docs/experiments.md.
    """
    h, w = image_bgr.shape[:2]
    scale = work_width / w
    work_height = _work_size(image_bgr, work_width)[1]
    small = cv2.resize(image_bgr, (work_width, work_height), interpolation=cv2.INTER_AREA)
    horizon = horizon_rows(np.diag([scale, scale, 1.0]) @ K, pitch_deg, roll_deg, work_width)
    rows = np.arange(work_height)[:, None]
    above = rows < horizon[None, :]
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2LAB).astype(np.int64)
    index = (lab * bins) // 256
    flat = (index[..., 0] * bins + index[..., 1]) * bins + index[..., 2]
    seed = (rows >= int(work_height * (1.0 - seed_fraction))) & ~above
    if not seed.any():
        return np.zeros((h, w), bool)
    p_ground = np.bincount(flat[seed], minlength=bins**3) / seed.sum()
    p_above = np.bincount(flat[above], minlength=bins**3) / max(above.sum(), 1)
    score = np.log((p_ground[flat] + 1e-3) / (p_above[flat] + 1e-3)) + ground_bias
    if texture_weight:
        anisotropy = ground_texture(image_bgr, K, roll_deg, work_width) if texture is None else texture
        score += texture_weight * np.clip(anisotropy - texture_threshold, -1.0, 1.0)
    below = np.cumsum(np.where(above, 0.0, score)[::-1], axis=0)[::-1]  # score summed from each row down
    below[above] = -np.inf
    top = np.argmax(below, axis=0)
    top = np.where(below[top, np.arange(work_width)] > 0, top, work_height)
    mask = cv2.morphologyEx((rows >= top[None, :]).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    return np.asarray(cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST) > 0)


def with_ground_rows(mask: np.ndarray, ground_rows: np.ndarray, K: np.ndarray, pitch_deg: float,
                     roll_deg: float) -> np.ndarray:  # fmt: skip
    """``mask`` (bool (H, W)) with each column that has a finite ``ground_rows`` entry replaced by the
    rows below it and below the horizon: where SfM saw facades meet the ground (``satsfm.sfm.ground``),
    geometry decides, and colour only in the other columns."""
    h, w = mask.shape
    known = np.isfinite(ground_rows)
    bound = np.maximum(np.where(known, ground_rows, -1.0), horizon_rows(K, pitch_deg, roll_deg, w))
    return np.where(known[None, :], np.arange(h)[:, None] > bound[None, :], mask)


def behind_facades(ground: np.ndarray, K: np.ndarray, pitch_deg: float, roll_deg: float, camera_height_m: float,
                   depth_m: float) -> np.ndarray:  # fmt: skip
    """Pixels whose ray would meet the ground within ``depth_m`` beyond where a facade cuts the ground off.

    ``ground`` (bool (H, W)) is ground from the bottom edge up to each column's free-space boundary
    (``ground_mask``). In a column whose boundary lies below the horizon, something stands there, and the
    first ``depth_m`` of ground behind it is taken as that building's footprint: the pixels above the
    boundary whose ground point (the ray's, were it not blocked) lies that far beyond the boundary's.
    A column without ground has its facade at the bottom row's range. Returns bool (H, W).
    """
    h, w = ground.shape
    # ray(u, v) = M (u, v, 1) in the levelled frame: a column term plus a row term per axis
    level = cam_from_enu_from_heading_pitch_roll(0.0, pitch_deg, roll_deg).T @ np.linalg.inv(K)
    u, v = np.arange(w, dtype=np.float64)[None, :], np.arange(h, dtype=np.float64)[:, None]
    x, y, z = ((level[i, 0] * u + level[i, 2]) + level[i, 1] * v for i in range(3))
    down = z < -1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        range_m = np.where(down, camera_height_m * np.hypot(x, y) / -z, np.inf)
    top = np.where(ground.any(axis=0), np.argmax(ground, axis=0), h - 1)  # each column's highest ground row
    boundary_m = range_m[top, np.arange(w)]
    facade = top > horizon_rows(K, pitch_deg, roll_deg, w) + 2.0
    with np.errstate(invalid="ignore"):  # inf - inf where a column's boundary is above the horizon (no facade)
        beyond = range_m - boundary_m[None, :]
    return ~ground & down & facade[None, :] & (beyond > 0) & (beyond <= depth_m)


def excess_green(image_rgb: np.ndarray) -> np.ndarray:
    """The excess-green index ``(2G - R - B) / (R + G + B)`` of an RGB image (float32, (H, W)): vegetation
    against built surfaces, independent of brightness, so it survives the sun and exposure changes between
    a ground photo and an ortho that raw gray levels do not."""
    rgb = image_rgb.astype(np.float32)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (2.0 * g - r - b) / (r + g + b + 1.0)


def highpass(image: np.ndarray, sigma_px: float, mask: np.ndarray | None = None) -> np.ndarray:
    """``image`` (float, (H, W)) less its Gaussian blur of ``sigma_px``: the texture without the layout.
    With a bool ``mask``, the blur is normalised over the cells where it holds (cells outside give 0)."""
    image = image.astype(np.float32)
    if mask is None:
        return image - cv2.GaussianBlur(image, (0, 0), sigma_px)
    m = mask.astype(np.float32)
    blurred = cv2.GaussianBlur(image * m, (0, 0), sigma_px) / np.maximum(cv2.GaussianBlur(m, (0, 0), sigma_px), 1e-3)
    return np.where(mask, image - blurred, 0.0).astype(np.float32)


def masked_ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Normalized cross-correlation of two equally shaped gray images over the cells where ``mask`` holds."""
    x, y = a[mask].astype(np.float64), b[mask].astype(np.float64)
    if x.size < 2:
        return float("nan")
    x, y = x - x.mean(), y - y.mean()
    denom = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / denom) if denom > 0 else float("nan")
